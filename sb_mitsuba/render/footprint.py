"""Pixel footprints on the texture, from the fragments alone: texel density, how squarely a pixel
sees the surface (angle-aware view weighting, StyleMesh, Höllein et al. 2022), and guide lines
widened to the footprint.

**Texel density** (:func:`texels_per_pixel`): texels per rendered pixel side, √|det J| with
``J = ∂(texel col, row)/∂(pixel x, y)``.

**Guide lines at the footprint** (:func:`widen_lines`): the guidance is rendered with one
bilinear tap per pixel; a painted line narrower than the pixel footprint (m texels) is then
missed by most pixels and aliases into dashes and moiré, and the screen-space contour field
(ETF of the distance to the line pixels) follows the dashes. On the UV plane with 2-texel lines
at 30° (16 views at 128², 256² guide, m ≈ 3.6) the contour field is 12.9° off the lines'
analytic projection on average over the non-grazing views (3.8° median); with the lines widened
by a grey erosion of width ⌈m⌉ texels, 5.9° (2.5° median; τ = 10° quantisation alone is 2.5°).

**View weighting**:

A view that sees a surface at a grazing angle θ from the normal stretches whatever the loss asks
for along the foreshortened axis of the texture by 1/cos θ. We measure that stretch directly: the
Jacobian ``J = ∂(texel col, row)/∂(pixel x, y)`` of the fragments' UVs (finite differences
between covered neighbours) has singular values σ_max ≥ σ_min with σ_min/σ_max = cos θ times the
UV map's own anisotropy (1 for a conformal unwrap, e.g. the UV plane). So

    cos̃ = σ_min/σ_max,   weight = cos̃ if cos̃ ≥ cos_min, else 0.

Departure from StyleMesh (which uses the angle between the view ray and the mesh normal): the
fragments hold no normals, and the footprint anisotropy is the quantity that stretches strokes
(it also down-weights pixels where the unwrap itself is strongly anisotropic). Pixels whose
Jacobian cannot be measured (a neighbour off the mesh or across a UV seam) get the weight of
the nearest measured pixel.

The weight enters the optimization as a per-pixel scale of the gradient that flows from the
render to the texture (:func:`scale_gradient`): the loss and the nearest-neighbour matching are
unchanged, grazing pixels simply do not move the texture.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt, gaussian_filter, grey_erosion

from ..scene.imageio import scaled_size

#: Pixels seen more obliquely than this (cos̃ below it, ≈ 73° from the normal) get no gradient.
COS_MIN = 0.3
#: A UV step over this many times the view's median texel density is a seam, not a derivative.
SEAM_FACTOR = 8.0


def _measured(mask: np.ndarray) -> np.ndarray:
    """(R−1, R−1) bool: the pixels of an (R, R) coverage mask whose right and lower neighbours
    are covered too, the ones :func:`pixel_texel_density` measures (in that order)."""
    return mask[:-1, :-1] & mask[:-1, 1:] & mask[1:, :-1]


def pixel_texel_density(uv: torch.Tensor | np.ndarray, mask: torch.Tensor | np.ndarray,
                        tex_shape: tuple[int, int]) -> np.ndarray:
    """Texels per pixel side, √|det ∂(col, row)/∂(x, y)|, of each pixel whose right and lower
    neighbours are also covered: 1-D float64 array (pixels in row-major order).

    uv (R, R, 2) float UVs of the pixel centres; mask (R, R) bool; tex_shape (H, W).
    """
    uv = np.asarray(uv, np.float64)
    m = np.asarray(mask, bool)
    h, w = tex_shape
    ok = _measured(m)
    dx = uv[:-1, 1:] - uv[:-1, :-1]
    dy = uv[1:, :-1] - uv[:-1, :-1]
    det = np.abs(dx[..., 0] * dy[..., 1] - dx[..., 1] * dy[..., 0]) * (w * h)
    return np.sqrt(det[ok])


def best_footprint(frags, tex_shape: tuple[int, int], smooth: float = 3.0) -> np.ndarray:
    """(H, W) float32 texels per pixel side at which the view that sees a texel best resolves
    it: per view, each measured pixel's :func:`pixel_texel_density` goes to the texel under its
    centre (UV seams, over :data:`SEAM_FACTOR` × the view's median, left out); the minimum over
    views, then filled between the texels so reached and smoothed by a normalised Gaussian of
    ``smooth`` texels; 1.0 where no view reaches.

    Why (docs/DESIGN.md §7 optim): a UV chart drawn larger than the views resolve it
    (bob's head: 2–5 texels per pixel side at its best view while the texture's density-matched
    size fits the body) carries texel patterns no render shows, and Adam's steps random-walk
    them into stipple; ``optimize`` blurs such a texel's step over its footprint.
    """
    h, w = tex_shape
    best = np.full(h * w, np.inf)
    for i in range(len(frags)):
        uv = np.asarray(frags.uv(i), np.float64)
        m = np.asarray(frags.mask(i), bool)
        rho = pixel_texel_density(uv, m, tex_shape)
        if not len(rho):
            continue
        keep = rho <= SEAM_FACTOR * np.median(rho)
        centre = uv[:-1, :-1][_measured(m)][keep]
        col = np.clip(np.floor((centre[:, 0] % 1.0) * w), 0, w - 1).astype(np.int64)
        row = np.clip(np.floor((centre[:, 1] % 1.0) * h), 0, h - 1).astype(np.int64)
        np.minimum.at(best, row * w + col, rho[keep])
    best = best.reshape(h, w)
    have = np.isfinite(best)
    if not have.any():
        return np.ones(tex_shape, np.float32)
    num = gaussian_filter(np.where(have, best, 0.0), smooth, mode="nearest")
    den = gaussian_filter(have.astype(np.float64), smooth, mode="nearest")
    out = np.where(den > 1e-3, num / np.maximum(den, 1e-12), 1.0)
    return out.astype(np.float32)


def texels_per_pixel(frags, tex_shape: tuple[int, int], max_views: int = 32,
                     quantile: float = 0.5) -> float:
    """Median (or the given ``quantile`` in (0, 1)) of the texels per rendered pixel side over
    the covered pixels of (up to ``max_views`` evenly spread) views of ``frags``
    (:class:`sb_mitsuba.render.fragments.Fragments`)."""
    n = len(frags)
    idx = np.unique(np.linspace(0, n - 1, min(n, max_views)).round().astype(int))
    vals = [pixel_texel_density(frags.uv(i), frags.mask(i), tex_shape) for i in idx]
    vals = np.concatenate(vals) if vals else np.zeros(0)
    # UV seams give huge finite differences: the median (any quantile short of 1) ignores them.
    return float(np.quantile(vals, quantile)) if len(vals) else float("nan")


#: Fewest and most samples per pixel that :func:`samples_per_pixel` picks.
MIN_SPP, MAX_SPP = 4, 16


def samples_per_pixel(texels: float) -> int:
    """Samples per pixel of the antialiased render for a footprint of ``texels`` texels per
    pixel side: ``ceil(texels)²`` (a k×k grid of samples spaced at most a texel apart, so every
    texel of the footprint gets gradient), within [:data:`MIN_SPP`, :data:`MAX_SPP`]."""
    k = math.ceil(texels) if math.isfinite(texels) and texels > 0 else 1
    return int(min(MAX_SPP, max(MIN_SPP, k * k)))


def scale_sizes(render_size: int, texture_shape: tuple[int, int], factor: float,
                texture_size: int = 0) -> tuple[int, tuple[int, int]]:
    """``(resolution, (H, W))`` of one scale (``factor`` in (0, 1]) before the density match
    (:func:`density_matched_shape`): the views' side (px, ≥ 32) and the texture's, whose long
    side is ``factor`` × ``texture_size`` (``Config.texture_size``; 0: the input's)."""
    tex_long = texture_size or max(texture_shape)
    res = max(32, int(round(render_size * factor)))
    return res, scaled_size(texture_shape, max(8, int(round(tex_long * factor))))


def density_matched_shape(tex_shape: tuple[int, int], frags,
                          quantile: float = 0.5) -> tuple[int, int]:
    """The texture shape at which one texel covers about one rendered pixel side: ``tex_shape``
    divided by :func:`texels_per_pixel` at ``quantile`` of the pixels (the median: half the
    pixels see more texels than one, half fewer; lower: a larger texture), never larger than
    ``tex_shape``, at least 16 texels."""
    m = texels_per_pixel(frags, tex_shape, quantile=quantile)
    if not m > 1.0:
        return tuple(tex_shape)
    h, w = tex_shape
    f = 1.0 / m
    return max(16, min(h, round(h * f))), max(16, min(w, round(w * f)))


def widen_lines(guide: np.ndarray, texels: float) -> np.ndarray:
    """Guide (H, W) grey, dark lines on light → the same with every line widened by a grey
    erosion (minimum filter) ``⌈texels⌉`` wide (odd), so no line is narrower than a pixel's
    footprint of ``texels`` texels. ``texels`` ≤ 1.5 returns the guide unchanged."""
    g = np.asarray(guide, np.float32)
    if not texels > 1.5:
        return g
    k = int(math.ceil(texels))
    k += 1 - k % 2
    return grey_erosion(g, size=(k, k), mode="wrap")


def _diffs(uv: np.ndarray, m: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Forward difference along ``axis`` where both pixels are covered, else the backward one."""
    fwd = np.zeros_like(uv)
    ok_f = np.zeros(m.shape, bool)
    sl_a = [slice(None)] * 2
    sl_b = [slice(None)] * 2
    sl_a[axis], sl_b[axis] = slice(0, -1), slice(1, None)
    d = uv[tuple(sl_b)] - uv[tuple(sl_a)]
    both = m[tuple(sl_b)] & m[tuple(sl_a)]
    fwd[tuple(sl_a)] = d
    ok_f[tuple(sl_a)] = both
    bwd = np.zeros_like(uv)
    ok_b = np.zeros(m.shape, bool)
    bwd[tuple(sl_b)] = d
    ok_b[tuple(sl_b)] = both
    out = np.where(ok_f[..., None], fwd, bwd)
    return out, ok_f | ok_b


def _singular_values(jac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(σ_max, σ_min) of (..., 2, 2) matrices, by the 2×2 closed form."""
    a, b = jac[..., 0, 0], jac[..., 0, 1]
    c, d = jac[..., 1, 0], jac[..., 1, 1]
    s1 = a * a + b * b + c * c + d * d
    det = np.abs(a * d - b * c)
    disc = np.sqrt(np.maximum(s1 * s1 - 4 * det * det, 0))
    smax = np.sqrt(np.maximum((s1 + disc) / 2, 0))
    return smax, det / np.maximum(smax, 1e-12)


def uv_jacobian(uv, mask, tex_shape: tuple[int, int] = (1, 1)) -> tuple[np.ndarray, np.ndarray]:
    """The Jacobian ``J = ∂(texel col, row)/∂(pixel x, y)`` of each covered pixel, from finite
    differences between covered neighbours.

    uv (R, R, 2) float UVs (Mitsuba's convention, v down the image), mask (R, R) bool, tex_shape
    (H, W): the texel units. Returns (J, ok): J (R, R, 2, 2) float64 with ``J[..., 0, :]`` =
    ∂col/∂(x, y) and ``J[..., 1, :]`` = ∂row/∂(x, y); ok (R, R) bool where J was measured (both
    axes had a covered neighbour and the step is no UV seam: σ_max under :data:`SEAM_FACTOR` ×
    the view's median). Unmeasured pixels hold the nearest measured pixel's J (zeros when none).
    """
    uv = np.asarray(uv, np.float64) * np.array([tex_shape[1], tex_shape[0]], np.float64)
    m = np.asarray(mask, bool)
    jac = np.zeros((*m.shape, 2, 2))
    if not m.any():
        return jac, np.zeros(m.shape, bool)
    dx, okx = _diffs(uv, m, 1)
    dy, oky = _diffs(uv, m, 0)
    ok = okx & oky & m
    jac[..., :, 0] = dx
    jac[..., :, 1] = dy
    if ok.any():
        smax = _singular_values(jac)[0]
        ok &= smax < SEAM_FACTOR * max(float(np.median(smax[ok])), 1e-12)
    if ok.any() and (m & ~ok).any():
        _, (ri, ci) = distance_transform_edt(~ok, return_indices=True)
        hole = m & ~ok
        jac[hole] = jac[ri[hole], ci[hole]]
    return jac, ok


def footprint_cosine(uv, mask, tex_shape: tuple[int, int] = (1, 1)) -> np.ndarray:
    """(R, R) float32 σ_min/σ_max of the UV Jacobian (:func:`uv_jacobian`) of each covered
    pixel, in [0, 1]; 0 off the mesh. uv (R, R, 2) float UVs, mask (R, R) bool, tex_shape (H, W)
    (texel aspect)."""
    m = np.asarray(mask, bool)
    out = np.zeros(m.shape, np.float32)
    if not m.any():
        return out
    jac, ok = uv_jacobian(uv, m, tex_shape)
    if not ok.any():
        return out
    smax, smin = _singular_values(jac)
    cos = smin / np.maximum(smax, 1e-12)
    out[m] = cos[m]
    return out


def obliqueness_weights(uv, mask, tex_shape: tuple[int, int] = (1, 1),
                        cos_min: float = COS_MIN) -> np.ndarray:
    """(R, R) float32 per-pixel gradient weight: cos̃ where cos̃ ≥ ``cos_min``, else 0 (and 0 off
    the mesh). See the module docstring."""
    cos = footprint_cosine(uv, mask, tex_shape)
    return np.where(cos >= cos_min, cos, 0.0).astype(np.float32)


def view_weights(frags, view: int, tex_shape: tuple[int, int], cos_min: float) -> torch.Tensor:
    """(R, R) float32 :func:`obliqueness_weights` of view ``view`` of ``frags``."""
    return torch.from_numpy(obliqueness_weights(frags.uv(view).numpy(), frags.mask(view).numpy(),
                                                tex_shape, cos_min))


class _ScaleGrad(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, w):
        ctx.save_for_backward(w)
        return x.view_as(x)

    @staticmethod
    def backward(ctx, g):
        (w,) = ctx.saved_tensors
        return g * w, None


def scale_gradient(img: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Identity on ``img`` (R, R, C) whose backward multiplies the gradient by ``weight`` (R, R)."""
    return _ScaleGrad.apply(img, weight.to(img.device, img.dtype)[..., None])


def loop_spp(spp: int, frags, tex_shape: tuple[int, int]) -> int:
    """Samples per pixel of the Mitsuba render in the loop at one scale: ``spp``
    (``Config.spp``), or for 0 from the views' texel density at ``tex_shape``
    (:func:`samples_per_pixel`)."""
    return spp or samples_per_pixel(texels_per_pixel(frags, tex_shape))
