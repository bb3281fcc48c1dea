"""Multi-resolution texture updates: Adam on a Laplacian pyramid whose levels sum to the texture.

Why: one render touches a sparse, random subset of a large texture's texels (a pixel covers
m × m texels, m ≈ 2–5 at the presets), and Adam divides each texel's step by the running RMS of
*its own* gradient, so rarely and weakly touched texels take full-size steps in random
directions: salt-and-pepper speckle. Optimizing ``T = Σ_l up_l(L_l)`` instead (levels at
1, 1/2, 1/4 … of the resolution, bilinear upsampling, the parameterisation of differentiable
texture work such as nvdiffrec's and Large Steps' spirit) gives the coarse levels dense, averaged
gradients, so most of the change lands on them.

:class:`PyramidAdam` is a drop-in optimizer (:class:`~.adam.Adam`'s interface) over the texture
tensor itself: on ``step()`` it pulls ``tex.grad`` back to the levels (the adjoint of the
reconstruction, by autograd), takes an Adam step per level (level l's learning rate
``lr · level_lr[l]``), and writes the reconstruction back into ``tex``. Changes made to ``tex``
outside the optimizer (clamping, a restored state) are absorbed into the finest level before
each step, so ``tex`` is always the truth.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from scipy.ndimage import gaussian_filter

from .adam import Adam, zero_grads


def _down(x: torch.Tensor) -> torch.Tensor:
    """(1, C, H, W) → 2×2 average (odd edges: area resize)."""
    h, w = x.shape[-2:]
    return F.interpolate(x, size=(max(1, (h + 1) // 2), max(1, (w + 1) // 2)), mode="area")


def _up(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False)


def decompose(tex: torch.Tensor, levels: int) -> list[torch.Tensor]:
    """(H, W, C) texture → ``levels`` tensors (1, C, h_l, w_l), finest first, that
    :func:`reconstruct` sums back to ``tex`` exactly (up to float rounding)."""
    g = tex.permute(2, 0, 1)[None].float()
    gauss = [g]
    for _ in range(levels - 1):
        gauss.append(_down(gauss[-1]))
    out = []
    for i in range(levels - 1):
        out.append(gauss[i] - _up(gauss[i + 1], tuple(gauss[i].shape[-2:])))
    out.append(gauss[-1])
    return out


def reconstruct(levels: list[torch.Tensor]) -> torch.Tensor:
    """Levels (finest first) → (H, W, C) texture: coarse to fine, upsample and add."""
    t = levels[-1]
    for lev in reversed(levels[:-1]):
        t = _up(t, tuple(lev.shape[-2:])) + lev
    return t[0].permute(1, 2, 0)


def default_levels(shape: tuple[int, int], coarsest: int = 16) -> int:
    """Levels so that the coarsest is about ``coarsest`` texels on its long side (≥ 1)."""
    n, s = 1, max(shape)
    while s > coarsest:
        s = (s + 1) // 2
        n += 1
    return n


class PyramidAdam:
    """Adam on the Laplacian pyramid of one texture tensor ``(H, W, C)``; see the module
    docstring. ``level_lr``: per-level multipliers of ``lr``, finest first (default 1 for all:
    a change of the coarsest level moves its whole block)."""

    def __init__(self, params, lr: float = 0.01, levels: int | None = None,
                 level_lr: list[float] | None = None, betas=(0.9, 0.999), eps: float = 1e-8):
        params = list(params)
        if len(params) != 1:
            raise ValueError("PyramidAdam optimizes exactly one texture tensor")
        tex = params[0]
        n = levels or default_levels(tuple(tex.shape[:2]))
        self.param_groups = [{"params": [tex], "lr": lr}]
        self.levels = [x.detach().clone().requires_grad_(True)
                       for x in decompose(tex.detach(), n)]
        mult = level_lr or [1.0] * n
        if len(mult) != n:
            raise ValueError(f"level_lr has {len(mult)} entries, expected {n}")
        self.level_lr = list(mult)
        self.inner = Adam(
            [{"params": [lev], "lr": lr * m} for lev, m in zip(self.levels, mult, strict=True)],
            lr=lr, betas=betas, eps=eps)

    @torch.no_grad()
    def step(self, closure=None):
        tex = self.param_groups[0]["params"][0]
        if tex.grad is None:
            return None
        # absorb outside changes (clamping, restores) into the finest level
        self.levels[0].add_(tex.detach().permute(2, 0, 1)[None] - self._recon().detach()
                            .permute(2, 0, 1)[None])
        with torch.enable_grad():
            for lev in self.levels:
                lev.grad = None
            rec = self._recon()
            rec.backward(tex.grad.to(rec.dtype))
        self.inner.step()
        tex.copy_(self._recon().to(tex.dtype))
        return None

    def _recon(self) -> torch.Tensor:
        return reconstruct(self.levels)

    def zero_grad(self, set_to_none: bool = True):
        zero_grads(self.param_groups[0]["params"], set_to_none)
        self.inner.zero_grad(set_to_none)

    def state_dict(self):
        return {"inner": self.inner.state_dict(),
                "levels": [lev.detach().clone() for lev in self.levels]}

    def load_state_dict(self, state):
        with torch.no_grad():
            for lev, saved in zip(self.levels, state["levels"], strict=True):
                lev.copy_(saved)
        self.inner.load_state_dict(state["inner"])


def _radius(sigma: float) -> int:
    """The radius in texels of :func:`smooth_gradient`'s kernel at ``sigma`` (0 for none)."""
    return max(1, math.ceil(2 * sigma)) if sigma > 0 else 0


def smooth_gradient(grad: torch.Tensor, sigma: float) -> torch.Tensor:
    """(H, W, C) texture gradient blurred by a separable Gaussian of ``sigma`` texels (radius
    ⌈2σ⌉, edges replicated); ``sigma = 0`` returns it unchanged.

    Blurs a gradient (``grad_sigma``) or an Adam step (``step_sigma``) alike.

    Why (docs/DESIGN.md §7 optim): bilinear renders barely see texel-scale
    (Nyquist) patterns, so the loss hardly constrains them and Adam's per-texel normalisation
    lets them random-walk into speckle; a blurred gradient (a preconditioner) leaves them
    alone while the strokes, several texels wide, still get their full gradient.
    """
    if sigma <= 0:
        return grad
    r = _radius(sigma)
    x = torch.arange(-r, r + 1, dtype=torch.float64)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    k = (k / k.sum()).to(grad.dtype).tolist()
    # Weighted sums of shifted slices, not F.conv2d: oneDNN runs a one-channel convolution
    # slowly above a few hundred texels a side (a paper scale-2 step's blurs: 412 ms against
    # 27 ms, docs/PERFORMANCE.md "make demo").
    g = grad.permute(2, 0, 1)  # (C, H, W)
    g = _taps(F.pad(g[None], (r, r, 0, 0), mode="replicate")[0], k, 2)  # along rows
    g = _taps(F.pad(g[None], (0, 0, r, r), mode="replicate")[0], k, 1)  # along columns
    return g.permute(1, 2, 0)


def _taps(padded: torch.Tensor, k: list[float], dim: int) -> torch.Tensor:
    """Σ_i k[i] · ``padded`` shifted by i along ``dim``: ``padded`` is 2r texels longer there
    than the result (len(k) = 2r + 1)."""
    n = padded.shape[dim] - len(k) + 1
    out = padded.narrow(dim, 0, n) * k[0]
    for i in range(1, len(k)):
        out.add_(padded.narrow(dim, i, n), alpha=k[i])
    return out


#: The wide blur (texels) of the step a texel takes where few views reach it (``blur_step``).
WIDE_SIGMA = 2.0
#: The neighbourhood (Gaussian σ, texels) over which a texel's view count is averaged.
VISIBILITY_SMOOTH = 3.0


def step_confidence(counts: np.ndarray, views: float) -> np.ndarray:
    """(H, W) float32 in [0, 1]: how far a texel's step can be its own, min(1, n̄ / ``views``),
    n̄ = the texel's view count (``Fragments.view_counts``, (H, W) int) averaged by a Gaussian
    of :data:`VISIBILITY_SMOOTH` texels. ``views`` > 0 (``Config.confident_views``).

    Why (docs/DESIGN.md §7 optim): a texel that few views reach gets a gradient in
    a few steps only, and Adam's per-texel normalisation turns each of them into a full-size
    step; where a view's pixel centres reach every third texel or fewer (bob's head chart
    under the chin), the texture became a stipple of such steps.
    """
    if not views > 0:
        raise ValueError(f"views must be > 0, got {views}")
    n = gaussian_filter(np.asarray(counts, np.float32), VISIBILITY_SMOOTH, mode="nearest")
    return np.clip(n / views, 0.0, 1.0).astype(np.float32)


#: The widest per-texel step blur (texels) of :class:`VaryingBlur`.
MAX_VARYING_SIGMA = 4.0


class VaryingBlur:
    """A Gaussian blur of (H, W, C) tensors whose σ varies per texel, planned once for a σ map
    ``sigma`` (H, W, 1) float tensor (capped at :data:`MAX_VARYING_SIGMA`).

    Levels σ_0 = min σ, then doubling up to max σ; level k is level k − 1 blurred by
    √(σ_k² − σ_{k−1}²) (Gaussians compose), so the wide levels cost little; a texel takes the
    two levels around its σ mixed linearly in log σ (the weights are fixed at planning).
    """

    def __init__(self, sigma: torch.Tensor):
        sigma = sigma.clamp(max=MAX_VARYING_SIGMA)
        lo, hi = float(sigma.min()), float(sigma.max())
        self.levels = [lo]
        while self.levels[-1] * 2 < hi - 1e-6 and self.levels[-1] > 0:
            self.levels.append(self.levels[-1] * 2)
        if hi > self.levels[-1] + 1e-6:
            self.levels.append(hi)
        if len(self.levels) == 1:
            self.weights = [torch.ones_like(sigma)]
            return
        lv = torch.tensor(self.levels, dtype=torch.float64)
        ls = torch.log(sigma.double().clamp_min(max(lo, 1e-3)))
        ll = torch.log(lv.clamp_min(max(lo, 1e-3)))
        self.weights = []
        for k in range(len(self.levels)):
            w = torch.zeros_like(ls)
            if k > 0:  # rising from level k − 1 to k
                up = (ls - ll[k - 1]) / (ll[k] - ll[k - 1])
                w = torch.where((ls > ll[k - 1]) & (ls <= ll[k]), up, w)
            if k < len(self.levels) - 1:  # falling from level k to k + 1
                down = (ll[k + 1] - ls) / (ll[k + 1] - ll[k])
                w = torch.where((ls >= ll[k]) & (ls < ll[k + 1]), down, w)
            else:
                w = torch.where(ls >= ll[k], torch.ones_like(w), w)
            if k == 0:
                w = torch.where(ls <= ll[0], torch.ones_like(w), w)
            self.weights.append(w.to(sigma.dtype))

    def crop(self, box: tuple[slice, slice]) -> VaryingBlur:
        """The same blur of the texels in ``box`` (rows, cols) of the planned map, for tensors
        cut to it (the levels stay those of the whole map: the same weights, the same result
        wherever the box holds every texel within the widest level's reach)."""
        out = object.__new__(VaryingBlur)
        out.levels = list(self.levels)
        out.weights = [w[box] for w in self.weights]
        return out

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        b = smooth_gradient(x, self.levels[0])
        out = self.weights[0].to(x.dtype) * b
        for k in range(1, len(self.levels)):
            b = smooth_gradient(b, math.sqrt(self.levels[k] ** 2 - self.levels[k - 1] ** 2))
            out = out + self.weights[k].to(x.dtype) * b
        return out


def blur_step(tex: torch.Tensor, before: torch.Tensor, sigma: float | VaryingBlur,
              mask: torch.Tensor, confidence: torch.Tensor | None = None,
              gain: torch.Tensor | None = None) -> None:
    """Replace the step ``tex − before`` just taken on the (H, W, C) texture ``tex`` by that step
    blurred (:func:`smooth_gradient`, σ texels) and multiplied by ``mask`` (H, W, 1) float, in
    place: the texels off the mask keep ``before`` (``step_sigma``; docs/DESIGN.md); a
    :class:`VaryingBlur` blurs each texel by its own σ. With a
    ``confidence`` c (H, W, 1) float in [0, 1] (:func:`step_confidence`), the step is
    c·blur_σ(step) + (1 − c)·blur_WIDE(step): a rarely seen texel takes its neighbourhood's
    mean step, a sparse one's small mean, instead of its own. ``gain`` (H, W, 1) float ≥ 1
    (``Config.footprint_gain``) multiplies each texel's step before the blur."""
    with torch.no_grad():
        d = tex - before
        if gain is not None:
            d = d * gain
        s = sigma(d) if isinstance(sigma, VaryingBlur) else smooth_gradient(d, sigma)
        if confidence is not None:
            s = confidence * s + (1 - confidence) * smooth_gradient(d, WIDE_SIGMA)
        tex.copy_(before + s * mask)


class StepBlur:
    """The blur of each Adam step of a scale (:func:`blur_step`), its tensors made once.

    ``StepBlur.plan(...)`` returns None when nothing blurs or scales (σ = 0, no σ map, no
    confidence, no gain).
    """

    def __init__(self, sigma, mask: torch.Tensor, confidence: torch.Tensor | None,
                 box: tuple[slice, slice] | None = None, gain: torch.Tensor | None = None):
        self.sigma, self.mask, self.confidence, self.gain = sigma, mask, confidence, gain
        self.box = box  # (rows, cols): only these texels are blurred (see crop)

    def reach(self) -> int:
        """Texels the blur reads on either side of a texel: the radii (:func:`_radius`) of
        its Gaussians, a :class:`VaryingBlur`'s levels composed, or :data:`WIDE_SIGMA`'s."""
        if isinstance(self.sigma, VaryingBlur):
            lv = self.sigma.levels
            r = _radius(lv[0]) + sum(_radius(math.sqrt(b * b - a * a))
                                     for a, b in zip(lv, lv[1:], strict=False))
        else:
            r = _radius(self.sigma)
        return max(r, _radius(WIDE_SIGMA) if self.confidence is not None else 0)

    def crop(self, box: tuple[slice, slice]) -> StepBlur:
        """This blur of the steps in ``box`` (rows, cols) of the texture only; the others are
        left as Adam took them. The blurred texels that lie at least the blur's reach
        (:meth:`reach`) inside the box take the same values as with the whole texture
        blurred: a touch-up, whose texels outside its region are put back after each step
        anyway, blurs its region's box only."""
        sigma = self.sigma.crop(box) if isinstance(self.sigma, VaryingBlur) else self.sigma
        conf = None if self.confidence is None else self.confidence[box]
        gain = None if self.gain is None else self.gain[box]
        return StepBlur(sigma, self.mask[box], conf, box, gain)

    @classmethod
    def plan(cls, sigma: float, used: np.ndarray, device, *, step_mask: np.ndarray | None = None,
             sigma_map: np.ndarray | None = None, confidence: np.ndarray | None = None,
             gain: np.ndarray | None = None) -> StepBlur | None:
        """σ texels everywhere, or per texel ``sigma_map`` (H, W) float32; the texels that may
        move: ``step_mask`` (H, W) bool, default ``used`` (H, W) bool; ``confidence`` (H, W)
        float32 in [0, 1] or None (:func:`step_confidence`); ``gain`` (H, W) float32 ≥ 1 or
        None: each texel's factor of its step."""
        if not (sigma > 0 or sigma_map is not None or confidence is not None
                or gain is not None):
            return None

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.asarray(a, np.float32)[..., None]).to(device)

        s = VaryingBlur(t(sigma_map)) if sigma_map is not None else sigma
        return cls(s, t(used if step_mask is None else step_mask),
                   None if confidence is None else t(confidence),
                   gain=None if gain is None else t(gain))

    def __call__(self, tex: torch.Tensor, before: torch.Tensor) -> None:
        if self.box is None:
            blur_step(tex, before, self.sigma, self.mask, self.confidence, self.gain)
            return
        with torch.no_grad():
            part = tex[self.box]  # a view: blur_step writes into tex
            blur_step(part, before[self.box], self.sigma, self.mask, self.confidence,
                      self.gain)


#: Texel noise (``texture_metrics.texel_noise``) of the speckle the optimizer leaves with
#: unblurred steps, in units of the style image's own pixels: the product of the result's noise
#: ratio and the painting's texel noise at ``style_size`` was 0.039, 0.036 and 0.038 for The
#: Starry Night, The Great Wave and The Scream on spot (``--preset preview``, Mitsuba render in
#: the loop, AMD EPYC AVX2; docs/DESIGN.md §7 optim).
SPECKLE_NOISE = 0.038
#: How a blurred step damps that speckle's texel noise: × exp(−STEP_DAMPING·σ²), fitted to
#: The Scream on spot under the same set-up at σ = 0.9 (noise ratio 4.33 unblurred, 2.69 at
#: σ = 0.5, 1.47 at 0.7, 1.00 at 0.9: locally 1.9, 2.2, 1.8).
STEP_DAMPING = 1.8


#: The least step blur (texels) per unit of a style image's enlargement: a painting enlarged
#: u× above its own size (``style_upscale``) has no detail finer than about u of its pixels,
#: while its texel noise, low from the bilinear ramps, asks for too little blur (The Starry
#: Night at 912 px from 512: 0.72 texels, texel noise 1.67× the painting's, against 0.88× at
#: 1.1). Fitted so that ``detail``'s 512 px paintings, enlarged 912/512×, keep the 1.1 texels
#: measured for it (docs/notes/2026-12-24-detail-preset.md); a painting given at 912 px or more
#: is not enlarged and takes the rule alone (docs/notes/2026-12-25-hires-painting.md).
ENLARGED_STEP = 1.1 * 512 / 912


def auto_step_sigma(style_noise: float, target: float = 1.0, enlarged: float = 1.0) -> float:
    """The step blur σ (texels, ≥ 0) that brings the optimizer's speckle down to ``target`` ×
    the style image's own texel noise ``style_noise`` (mean |I − median3×3 I| of the image at
    the scale's style size, RGB in [0, 1]): √(ln(SPECKLE_NOISE / (target·noise)) /
    STEP_DAMPING), 0 when the painting is already as noisy as the speckle; at least
    ``ENLARGED_STEP · enlarged`` when the image was ``enlarged`` (> 1: its size at the scale over
    its own) above its own size.

    A calibrated rule, not a law: the constants were measured at ``--preset preview``;
    longer runs walk further, so the ratio there may stay above ``target``.
    """
    if not style_noise > 0:
        raise ValueError(f"style_noise must be > 0, got {style_noise!r}")
    r = SPECKLE_NOISE / (target * style_noise)
    sigma = math.sqrt(max(0.0, math.log(r)) / STEP_DAMPING)
    return max(sigma, ENLARGED_STEP * enlarged) if enlarged > 1 else sigma


def cosine_lr(lr: float, lr_end: float, it: int, iterations: int) -> float:
    """Learning rate of step ``it`` (0-based) of ``iterations``: cosine from ``lr`` at the first
    step to ``lr · lr_end`` at the last; ``lr_end = 1`` is a constant ``lr``.

    Why (docs/DESIGN.md §7 optim): texels whose gradient changes sign from view to
    view random-walk under Adam (each step is about ``lr`` whatever the gradient's size), so
    the speckle grows like ``lr·√steps``; decaying the rate stops the walk once the strokes have
    formed. A pure function of the step, so a resumed run takes the same steps.
    """
    if lr_end == 1.0 or iterations <= 1:
        return lr
    t = it / (iterations - 1)
    return lr * (lr_end + (1.0 - lr_end) * 0.5 * (1.0 + math.cos(math.pi * t)))


def set_lr(opt: Adam | PyramidAdam, lr: float) -> None:
    """Set the learning rate of an optimizer from :func:`make_optimizer` (a
    :class:`PyramidAdam` keeps its per-level multipliers)."""
    if isinstance(opt, PyramidAdam):
        for g, m in zip(opt.inner.param_groups, opt.level_lr, strict=True):
            g["lr"] = lr * m
    for g in opt.param_groups:
        g["lr"] = lr


def make_optimizer(name: str, tex: torch.Tensor, lr: float) -> Adam | PyramidAdam:
    """``adam`` (on the texels) or ``pyramid`` (:class:`PyramidAdam`) over ``tex``."""
    if name == "pyramid":
        return PyramidAdam([tex], lr=lr)
    if name == "adam":
        return Adam([tex], lr=lr)
    raise ValueError(f"unknown optimizer {name!r}")
