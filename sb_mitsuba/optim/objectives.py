"""The losses of one rendered view, one interface for every method: ``objective(img, view,
window, scale) → (loss, terms)`` from :func:`make_objective` (stylebrush / nnfm: directional or
undirected NNFM + λ·TV, paper eq. 4; gram: Gatys et al.; wu2019: Wu et al. 2019 as the paper
adapted it). ``img`` is the view's render cropped to ``window`` (window.py; default the whole
view): every per-view input (coverage, angle sets, style regions, content target) is cropped
the same way here.

Owns the per-view objectives and the search precision; it must not choose views, step the
optimizer or precompute (optimize.py, precompute.py do).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from ..config import Config
from ..flow.etf import set_angles
from ..flow.orientation import orientation_field
from ..precision import search_dtype, vgg_dtype
from ..render.render import BACKGROUND, render_from_fragments
from ..render.window import RECEPTIVE_RADIUS, Window, full_window
from ..scene.color import to_gray
from ..style.features import (
    cell_matrix,
    feature_grid_labels,
    feature_grid_mask,
    get_extractor,
    zoom_matrix,
)
from ..style.loss import (
    CONTENT_LAYER,
    GRAM_LAYERS,
    content_loss,
    layer_masks,
    masked_layer_features,
    multi_style_nnfm_loss,
    nnfm_loss,
    relative_gram_loss,
    style_layer_grams,
    tv_loss,
)
from .precompute import ScaleData


def direction_term(img: torch.Tensor, mask: torch.Tensor, sets: torch.Tensor,
                   centres: torch.Tensor, sigma: float, pool: int = 1) -> torch.Tensor:
    """½ mean ‖u_R − u_G‖² over the pixels of ``mask`` that have an angle set (``sets`` ≥ 0):
    u_R the doubled-angle vector of the render's structure-tensor orientation
    (:func:`orientation_field` of its luma, integration σ px), u_G = (cos 2θ, sin 2θ) of each
    pixel's set centre θ (``centres``, radians). img (h, w, 3), mask (h, w) bool, sets (h, w)
    long. 0 aligned, 1 random, 2 perpendicular; ½ where the render has no pattern.

    ``pool`` p > 1: the luma is first averaged over p×p pixel blocks (the trailing rows and
    columns that fill no block are dropped), σ stays in render pixels (σ/p blocks), a block
    counts when all its pixels are in ``mask`` and takes the angle set of its pixel (p//2,
    p//2): the term then sees only patterns coarser than p pixels and cannot be met by a
    hatching finer than that."""
    gray = to_gray(img)
    if pool > 1:  # the blocks of the feature grid's helpers, at p instead of d
        gray = F.avg_pool2d(gray[None, None], pool)[0, 0]
        mask, sets = feature_grid_mask(mask, pool), feature_grid_labels(sets, pool)
        sigma = sigma / pool
    keep = mask & (sets >= 0)
    if int(keep.sum()) == 0:
        return img.sum() * 0
    vec, _, _ = orientation_field(gray, mask, sigma)
    theta = centres.to(img.device, img.dtype)[sets.clamp_min(0)]
    guide = torch.stack([torch.cos(2 * theta), torch.sin(2 * theta)], dim=-1)
    return 0.5 * (vec[keep] - guide[keep]).square().sum(-1).mean()


def jitter_scale(amplitude: float, seed: int, step: int, view: int) -> float:
    """The factor e^u, u uniform in [-amplitude, amplitude], by which draw (``step``, ``view``)
    of a run seeded ``seed`` zooms its render before VGG (:func:`zoomed`), drawn from (seed,
    step, view) alone, so a resumed run draws the same; 1.0 when ``amplitude`` is 0. Why
    (docs/notes/2026-12-22-scale-jitter.md): seen at one scale per view, flat regions settle
    into a lattice of dabs about a receptive field apart; 5 fixed factors leave more of it
    than a continuous one."""
    if amplitude <= 0:
        return 1.0
    u = np.random.default_rng((int(seed), int(step), int(view))).uniform(-amplitude, amplitude)
    return float(np.exp(u))


def zoomed(x: torch.Tensor, scale: float, background: float = BACKGROUND) -> torch.Tensor:
    """x (1, 3, h, w) zoomed by ``scale`` about its centre into the same (h, w) canvas
    (:func:`~sb_mitsuba.style.features.zoom_matrix`; what falls outside is ``background``):
    the same input shape for every factor, so oneDNN compiles no new primitives;
    differentiable."""
    h, w = x.shape[-2:]
    zh = zoom_matrix(h, scale, x.device, x.dtype)
    zw = zoom_matrix(w, scale, x.device, x.dtype)
    return torch.matmul(torch.matmul(zh, x - background), zw.T) + background


class Objective:
    """Loss of one rendered view: directional NNFM (or a baseline) + λ·TV (paper eq. 4)."""

    def __init__(self, cfg: Config, data: ScaleData, extractor) -> None:
        self.cfg = cfg
        self.data = data
        self.extractor = extractor  # features.FeatureExtractor
        self.centres = set_angles(cfg.tau)

    def __call__(self, img: torch.Tensor, view: int, window: Window | None = None,
                 scale: float = 1.0, focus: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, dict[str, float]]:
        """img ``(h, w, 3)`` render in [0, 1] of view ``view`` cropped to ``window`` (default:
        the whole ``(R, R)`` view) → (loss, terms). ``scale``: VGG sees the render zoomed by
        this factor about the window's centre (:func:`jitter_scale`, :func:`zoomed`), and each
        cell's hypercolumn is read where the zoom moved it, so its angle set, mask and the TV
        and orientation terms stay the render's own; zoomed in, the cells pushed out of the
        window or within VGG's reach of its border have no style term in this draw.
        ``focus``: (h, w) bool, the pixels whose cells have a style term (default: all; a
        touch-up's cells within VGG's reach of its region, the rest having no gradient there).
        """
        cfg, data = self.cfg, self.data
        win = window or full_window(data.sets[view].shape)
        mask = data.fragments.mask(view)[win].to(img.device)
        x = img.permute(2, 0, 1)[None]
        d = cfg.feature_downsample
        fg = feature_grid_mask(mask, d)
        sets = feature_grid_labels(data.sets[view][win].long().to(img.device), d)
        keep = fg & (sets >= 0)
        if focus is not None:
            keep = keep & feature_grid_labels(focus.to(img.device), d)
        if data.regions is not None:
            reg = feature_grid_labels(data.regions[view][win].long().to(img.device), d)
            keep = keep & (reg >= 0)
        warp = None
        if scale != 1.0:  # VGG sees the render zoomed; the cells read it where they moved to
            # Zoomed out, the canvas's border is the background the window's margin holds
            # anyway; zoomed in, a cell within VGG's reach of the canvas's border would read
            # its zero padding, and the cells pushed out are gone: neither is in this draw.
            margin = RECEPTIVE_RADIUS if scale > 1 else 0
            (ch, in_h), (cw, in_w) = (cell_matrix(g, d, n, scale, margin, img.device)
                                      for g, n in zip(keep.shape, x.shape[-2:], strict=True))
            warp = (ch, cw)
            keep = keep & in_h[:, None] & in_w[None, :]
        terms: dict[str, float] = {}
        if int(keep.sum()) == 0:
            style = img.sum() * 0
        else:
            fr = self.extractor(x if warp is None else zoomed(x, scale), keep, warp)
            sr = sets[keep] if cfg.method == "stylebrush" else torch.zeros_like(sets[keep])
            kw = {"search_dtype": search_dtype(cfg.search_precision, img.device),
                  "dims": cfg.search_dims}
            if data.regions is not None:
                style = multi_style_nnfm_loss(fr, sr, reg[keep], data.dictionaries, **kw)
            else:
                style = nnfm_loss(fr, sr, data.dictionaries[0], **kw)
        tv = tv_loss(x[0], mask)
        terms["style"] = float(style.detach())
        terms["tv"] = float(tv.detach())
        loss = style + cfg.tv_weight * tv
        if cfg.orient_weight > 0 and cfg.method == "stylebrush":
            orient = direction_term(img, mask, data.sets[view][win].long().to(img.device),
                                    self.centres, float(cfg.orient_sigma or d),
                                    cfg.orient_block)
            terms["orient"] = float(orient.detach())
            loss = loss + cfg.orient_weight * orient
        terms["total"] = float(loss.detach())
        return loss, terms


# --- Baselines: Gatys et al. (gram) and Wu et al. 2019 (wu2019) --------------------------------

#: Content targets cached per view up to this many bytes; beyond, recomputed each step.
CONTENT_CACHE_BYTES = 256 * 2**20


class GramObjective:
    """Gatys et al. 2015 on renders: relative Gram style loss + content loss + λ·TV.

    Style: :func:`relative_gram_loss` of the foreground features of relu1_1, relu2_1, relu3_1
    against the style image's Gram matrices at this scale (per style region with a style-mask
    texture, weighted by region size). Content: ‖F_R − F_C‖² / ‖F_C‖² at relu3_2 over the
    foreground, F_C the features of the colour-matched original rendered from the same view
    (0 at the start, ≈ 1 when the render's features are unrelated to it). Total =
    style + content_weight · content + tv_weight · tv; with content_weight = 1 both terms
    start O(1) (style ≈ 0.3–1 on the colour-matched texture, content 0) and meet halfway.
    """

    def __init__(self, cfg: Config, data: ScaleData, extractor, device: str = "cpu") -> None:
        if not data.style_images:
            raise ValueError(f"method {cfg.method} needs ScaleData.style_images (prepare())")
        self.cfg = cfg
        self.data = data
        self.device = device
        self.extractor = extractor  # features.FeatureExtractor
        self.style_grams = [style_layer_grams(self.extractor, img, m, GRAM_LAYERS)
                            for img, m in zip(data.style_images, data.style_masks, strict=True)]
        self._original = torch.from_numpy(np.ascontiguousarray(data.original, np.float32))
        self._content: dict[int, torch.Tensor] = {}
        self._content_bytes = 0

    def content_target(self, view: int, device: torch.device,
                       window: Window | None = None) -> torch.Tensor:
        """(C, h, w) float32 relu3_2 features of the colour-matched original from ``view``,
        rendered in ``window`` (default: the whole view)."""
        frags = self.data.fragments
        win = window or full_window(self.data.sets[view].shape)
        key = (view, win[0].start, win[0].stop, win[1].start, win[1].stop)
        hit = self._content.get(key)
        if hit is not None:
            return hit.to(device)
        with torch.no_grad():
            img = render_from_fragments(self._original.to(device),
                                        frags.uv(view)[win].to(device),
                                        frags.mask(view)[win].to(device), BACKGROUND,
                                        **self.data.sampling)
            f = self.extractor.forward_layers(img.permute(2, 0, 1)[None])[CONTENT_LAYER][0]
            f = f.float()
        if self._content_bytes + f.numel() * 4 <= CONTENT_CACHE_BYTES:
            self._content[key] = f
            self._content_bytes += f.numel() * 4
        return f

    def _style_term(self, layers: list[torch.Tensor], masks: list[torch.Tensor],
                    view: int, win: Window) -> torch.Tensor:
        data = self.data
        if data.regions is None:
            feats = masked_layer_features(layers, masks, GRAM_LAYERS)
            if any(f.shape[1] == 0 for f in feats):
                return layers[0].sum() * 0
            return relative_gram_loss(feats, self.style_grams[0])
        reg = data.regions[view][win].long().to(layers[0].device)
        h = reg.shape[-2]
        total, weight = layers[0].sum() * 0, 0
        for k in torch.unique(reg[reg >= 0]).tolist():
            mk = [m & (feature_grid_labels(reg, max(1, h // m.shape[-2])) == k) for m in masks]
            feats = masked_layer_features(layers, mk, GRAM_LAYERS)
            n = feats[0].shape[1]
            if n == 0 or any(f.shape[1] == 0 for f in feats):
                continue
            total = total + n * relative_gram_loss(feats, self.style_grams[k])
            weight += n
        return total / max(1, weight)

    def terms(self, img: torch.Tensor, view: int,
              win: Window) -> dict[str, torch.Tensor]:
        """img (h, w, 3) render in [0, 1] in ``win`` → differentiable terms style, content,
        tv."""
        mask = self.data.fragments.mask(view)[win].to(img.device)
        x = img.permute(2, 0, 1)[None]
        layers = self.extractor.forward_layers(x)
        masks = layer_masks(mask, layers)
        style = self._style_term(layers, masks, view, win)
        cm = masks[CONTENT_LAYER]
        if int(cm.sum()) == 0:
            content = img.sum() * 0
        else:
            target = self.content_target(view, img.device, win)[:, cm]
            content = (content_loss(layers[CONTENT_LAYER][0][:, cm].float(), target)
                       / target.square().mean().clamp_min(1e-12))
        return {"style": style, "content": content, "tv": tv_loss(x[0], mask)}

    def combine(self, t: dict[str, torch.Tensor]) -> torch.Tensor:
        cfg = self.cfg
        return t["style"] + cfg.content_weight * t["content"] + cfg.tv_weight * t["tv"]

    def __call__(self, img: torch.Tensor, view: int, window: Window | None = None,
                 scale: float = 1.0, focus: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, dict[str, float]]:
        """img ``(h, w, 3)`` render in [0, 1] of view ``view`` in ``window`` (default: the
        whole view) → (loss, terms). ``scale`` and ``focus`` are not used: Gram matrices are
        statistics of the whole view, with no nearest-neighbour packing to break."""
        t = self.terms(img, view, window or full_window(self.data.sets[view].shape))
        loss = self.combine(t)
        out = {k: float(v.detach()) for k, v in t.items()}
        out["total"] = float(loss.detach())
        return loss, out


class Wu2019Objective(GramObjective):
    """Wu et al. 2019 as the Style Brush paper adapted it (§4.3): Gatys style + content losses
    (:class:`GramObjective`) + direction_weight · directional loss.

    Directional loss: ½ · mean over guided foreground pixels of ‖u_R − u_G‖², u the doubled-angle
    vectors (cos 2θ, sin 2θ) — axial, so θ and θ + π agree — of the render's orientation and of
    the guidance. = 1 − cos 2Δθ per pixel: 0 aligned, 1 random, 2 perpendicular; O(1)
    (½ where the render has no pattern at all: its vector is then ~0, see below).
    Departures: Wu et al. differentiate an ETF estimate; we use the differentiable structure
    tensor orientation (:func:`sb_mitsuba.evaluate.metrics.orientation_field`, integration scale
    σ = feature_downsample px), whose vector shrinks towards 0 in flat regions (so they pull
    towards "some pattern" rather than a noisy direction). The guidance angle is the centre of
    each pixel's angle set (width τ, from prepare()), i.e. quantized to ±τ/2.
    """

    def __init__(self, cfg: Config, data: ScaleData, extractor, device: str = "cpu") -> None:
        super().__init__(cfg, data, extractor, device)
        self.centres = set_angles(cfg.tau)
        self.sigma = float(cfg.feature_downsample)

    def direction_term(self, img: torch.Tensor, view: int,
                       win: Window | None = None) -> torch.Tensor:
        """:func:`direction_term` of ``view`` in ``win`` (default: the whole view)."""
        win = win or full_window(self.data.sets[view].shape)
        mask = self.data.fragments.mask(view)[win].to(img.device)
        sets = self.data.sets[view][win].long().to(img.device)
        return direction_term(img, mask, sets, self.centres, self.sigma)

    def terms(self, img: torch.Tensor, view: int, win: Window) -> dict[str, torch.Tensor]:
        t = super().terms(img, view, win)
        t["direction"] = self.direction_term(img, view, win)
        return t

    def combine(self, t: dict[str, torch.Tensor]) -> torch.Tensor:
        return super().combine(t) + self.cfg.direction_weight * t["direction"]


def make_objective(cfg: Config, data: ScaleData, extractor, device: str = "cpu"):
    """The loss of ``cfg.method``: callables ``(img (h, w, 3), view, window=None) → (loss,
    terms)``. ``extractor``: the VGG features (:func:`features.get_extractor`), shared by
    every scale."""
    if cfg.method in ("stylebrush", "nnfm"):
        return Objective(cfg, data, extractor)
    if cfg.method == "gram":
        return GramObjective(cfg, data, extractor, device)
    if cfg.method == "wu2019":
        return Wu2019Objective(cfg, data, extractor, device)
    raise ValueError(f"unknown method {cfg.method!r}")


def objective_for(cfg: Config, data: ScaleData, device: str = "cpu"):
    """:func:`make_objective` with the extractor of ``cfg`` on ``device`` (for one-off use:
    ``optimize`` passes the run's own)."""
    extractor = get_extractor(device, cfg.feature_downsample, vgg_dtype(cfg.vgg_precision, device))
    return make_objective(cfg, data, extractor, device)
