"""The stylization: colour matching, then multiscale Adam on directional NNFM + λ·TV.

Paper §3.3–3.7. For each scale (coarse to fine, each halving the one after it) the texture,
the style images and the render resolution are downsampled by the same ratio; one (or
``views_per_iter``) random Fibonacci view is rendered per step, either from the precomputed
fragments (fast path) or by Mitsuba's differentiable render (``renderer="mitsuba"``).
Between scales the result is upsampled and blended with the colour-matched original at that
scale: ``T ← (1 − β)·up(T) + β·T_cm``.

The library reports progress through a callback and never prints; the CLI owns tqdm, saving
and Ctrl-C (``should_stop``).
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .config import Config
from .errors import InputError
from .fragments import Fragments, render_fragments
from .imageio import resize_image
from .scene import SceneInput
from .views import Views, make_views

#: Background grey of the renders (excluded from the loss; seen only by VGG's receptive field).
BACKGROUND = 1.0
#: Refuse dictionaries above this size (bytes) before building them.
MAX_DICTIONARY_BYTES = 6 * 2**30


@dataclass
class Event:
    """A progress report: ``phase`` ("dictionary", "fragments", "contours", "scale 1/2", ...),
    ``done`` of ``total`` steps, and for optimization steps the current ``loss`` terms."""

    phase: str
    done: int
    total: int
    loss: dict[str, float] | None = None
    message: str | None = None


Callback = Callable[[Event], None]


@dataclass
class Style:
    """A style image ``(H, W, 3)`` float32 in [0, 1] with an optional partial-style mask."""

    image: np.ndarray
    mask: np.ndarray | None = None
    name: str = "style"


@dataclass
class Result:
    """Outcome of :func:`stylize`.

    Attributes:
        texture: ``(H, W, 3)`` float32 in [0, 1] at the finest optimized resolution.
        original: the colour-matched content texture at that resolution.
        used: ``(H, W)`` bool used-texel mask at that resolution.
        history: one dict per step: scale, iteration, loss terms.
        timings: seconds per phase.
        interrupted: True when ``should_stop`` ended the run early (a checkpoint was saved).
    """

    texture: np.ndarray
    original: np.ndarray
    used: np.ndarray
    history: list[dict[str, Any]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    interrupted: bool = False
    notices: list[str] = field(default_factory=list)
    views: Views | None = None


# ------------------------------------------------------------------------------------------
# Pure helpers
# ------------------------------------------------------------------------------------------


def scale_factors(scales: int) -> list[float]:
    """Downsampling ratio of each scale, coarse to fine: 2 scales → [0.5, 1.0]."""
    return [0.5 ** (scales - 1 - s) for s in range(scales)]


def scaled_size(shape: tuple[int, int], longest: int) -> tuple[int, int]:
    """(h, w) with the long side ``longest``, aspect ratio kept."""
    h, w = shape
    f = longest / max(h, w)
    return max(1, round(h * f)), max(1, round(w * f))


def style_regions(style_mask: np.ndarray, n_styles: int) -> np.ndarray:
    """Style-mask texture ``(H, W, 3)`` → ``(H, W)`` int64 style index.

    The ``n_styles`` most frequent colours are the regions, ordered by luminance: the darkest
    region takes the first ``--style``, the brightest the last. Other colours (antialiased
    edges) join the nearest region colour.

    Raises:
        InputError: fewer distinct colours than styles, or the main colours cover < 90 %.
    """
    q = np.round(np.asarray(style_mask, np.float32) * 255).astype(np.int32).reshape(-1, 3)
    codes = (q[:, 0] << 16) | (q[:, 1] << 8) | q[:, 2]
    uniq, counts = np.unique(codes, return_counts=True)
    if len(uniq) < n_styles:
        raise InputError(
            f"style-mask texture has {len(uniq)} colour(s) but {n_styles} styles were given; "
            "paint one flat colour per style (darkest = first --style)")
    top = uniq[np.argsort(-counts)[:n_styles]]
    cover = counts[np.isin(uniq, top)].sum() / counts.sum()
    if cover < 0.9:
        raise InputError(
            f"style-mask texture: its {n_styles} main colours cover only {cover:.0%} of it; "
            f"expected one flat colour per style ({n_styles} styles)")
    rgb = np.stack([(top >> 16) & 255, (top >> 8) & 255, top & 255], 1).astype(np.float32)
    rgb = rgb[np.argsort(rgb @ np.array([0.299, 0.587, 0.114]))]
    d = ((q[:, None, :].astype(np.float32) - rgb[None]) ** 2).sum(-1)
    return d.argmin(1).reshape(style_mask.shape[:2]).astype(np.int64)


def sample_nearest(labels: torch.Tensor, uv: torch.Tensor, mask: torch.Tensor,
                   fill: int = -1) -> torch.Tensor:
    """Integer texture ``(H, W)`` sampled at the texel under each fragment → ``(R, R)``."""
    h, w = labels.shape
    col = torch.remainder(torch.floor(uv[..., 0] * w).long(), w)
    row = torch.remainder(torch.floor(uv[..., 1] * h).long(), h)
    out = labels[row, col]
    return torch.where(mask, out, torch.full_like(out, fill))


def style_long(long_side: int, style_size: int, factor: float) -> int:
    """Long side of a style image at a scale: ``min(long_side, style_size) · factor`` (≥ 16).

    The cap applies to the finest scale only, so a style smaller than ``style_size`` keeps the
    shared downsampling ratio across scales (paper §3.5) instead of being capped at its own
    size at the finer scales only. Styles are never upscaled: ``style_size`` is a cap (512 px at
    the paper's settings, as the dictionary's memory grows with the style's area).
    """
    return max(16, int(round(min(long_side, style_size) * factor)))


def random_texture(shape: tuple[int, int], seed: int) -> np.ndarray:
    """Uniform noise in [0, 1] (the paper's "random initial texture" ablation)."""
    g = np.random.default_rng(seed)
    return g.random((*shape, 3), dtype=np.float32)


def preflight(scene: SceneInput, styles: list[Style], cfg: Config) -> None:
    """Cheap checks of a run's inputs, before anything is computed or written.

    The CLI calls this before it creates the output folder, so that bad input leaves nothing
    behind; :func:`prepare` calls it again. Checks: styles vs. style-mask texture, guidance
    present and with dark contour lines for the directional methods, style images large
    enough for the feature pyramid at the coarsest scale, and dictionaries within
    :data:`MAX_DICTIONARY_BYTES` at the finest scale.

    Raises:
        InputError: with what is wrong, expected vs. actual, and how to fix it.
    """
    from .dictionary import estimate_dictionary_bytes
    from .guidance import LINE_THRESHOLD

    if not styles:
        raise InputError("no style image given; pass at least one --style")
    directional = cfg.method in ("stylebrush", "wu2019")
    if len(styles) > 1:
        if scene.style_mask is None:
            raise InputError(f"{len(styles)} styles need a style-mask texture saying which goes "
                             "where; pass --style-mask-texture M.png (one flat colour per style)")
        style_regions(scene.style_mask, len(styles))
    if directional:
        if scene.guide is None:
            raise InputError(f"method {cfg.method} needs a guidance texture (--guide G.png, or a "
                             "bitmap with id 'guide' in the scene); use --method nnfm for "
                             "undirected style")
        darkest = float(np.min(scene.guide))
        if not darkest < LINE_THRESHOLD:
            raise InputError(f"the guidance texture has no contour lines: its darkest value is "
                             f"{darkest:.2f}, lines must be darker than {LINE_THRESHOLD}; paint "
                             "dark lines on a light background, or use --method nnfm")
    d = cfg.feature_downsample
    tau = cfg.tau if directional else 180.0
    factors = scale_factors(cfg.scales)
    limit = MAX_DICTIONARY_BYTES  # read at call time (tests lower it)
    for st in styles:
        h, w = st.image.shape[:2]
        sizes = [scaled_size((h, w), style_long(max(h, w), cfg.style_size, f)) for f in factors]
        ch, cw = sizes[0]
        if min(ch, cw) < 4 * d:
            raise InputError(f"style image {st.name!r} ({w}x{h}) is resized to {cw}x{ch} at the "
                             f"coarsest of {cfg.scales} scales: too small for the feature "
                             f"pyramid; expected at least {4 * d} px on each side. Use a larger "
                             "style image, raise --style-size or lower --scales")
        if cfg.method in GRAM_METHODS:  # the Gram baselines build no dictionary
            continue
        fh, fw = sizes[-1]
        est = estimate_dictionary_bytes(fh, fw, tau, d)
        if est > limit:
            raise InputError(f"style image {st.name!r}: its dictionary at {fw}x{fh} px and "
                             f"tau = {tau:g} would take up to {est / 2**20:.0f} MiB, over the "
                             f"limit of {limit / 2**20:.0f} MiB; lower --style-size or raise "
                             "--tau")


# ------------------------------------------------------------------------------------------
# Per-scale precomputation
# ------------------------------------------------------------------------------------------


@dataclass
class ScaleData:
    """Everything one scale's optimization reads: views, fragments, direction sets ..."""

    factor: float
    tex_shape: tuple[int, int]
    views: Views
    fragments: Fragments
    sets: torch.Tensor  # (V, R, R) int8, -1 background / no guidance
    regions: torch.Tensor | None  # (V, R, R) int8 style ids or None
    dictionaries: list  # one StyleDictionary per style
    original: np.ndarray  # colour-matched content texture at this scale
    used: np.ndarray
    # Style images (H, W, 3) float32 [0, 1] at this scale and their partial-style masks
    # (H, W) bool or None, one per style: what the Gram baselines (gram, wu2019) read.
    style_images: list = field(default_factory=list)
    style_masks: list = field(default_factory=list)


def _contour_sets(scene: SceneInput, frags: Fragments, cfg: Config, cache_dir: Path | None,
                  progress: Callable[[int, int], None] | None) -> torch.Tensor:
    """(V, R, R) int8 angle sets of the guidance rendered from every view (−1 = none)."""
    import hashlib

    from .guidance import contour_fields, rendered_guides

    v, r = len(frags), frags.resolution
    if scene.guide is None or cfg.method == "nnfm":
        return torch.where(frags.masks(), 0, -1).to(torch.int8)
    if cfg.widen_guide:  # thin lines alias at one tap per pixel (footprint.py)
        import dataclasses

        from .footprint import texels_per_pixel, widen_lines

        scene = dataclasses.replace(scene, guide=widen_lines(
            scene.guide, texels_per_pixel(frags, scene.guide.shape[:2])))
    path = None
    if cache_dir is not None:
        h = hashlib.sha256()
        h.update(frags.uv_q.tobytes()[:: 97])  # strided: the fragments' own key covers them
        h.update(frags.mask_bits.tobytes())
        guide_np = np.ascontiguousarray(scene.guide, np.float32)
        h.update(f"{guide_np.shape}".encode())
        h.update(guide_np.tobytes())
        h.update(f"{cfg.contour_etf_radius}/{cfg.contour_etf_iterations}/{cfg.tau}/"
                 f"v{_CONTOURS_FORMAT}".encode())
        path = cache_dir / f"contours-{h.hexdigest()[:24]}.npz"
        if path.exists():
            sets_np = _load_contour_cache(path, (v, r, r), cfg.n_sets)
            if sets_np is not None:
                if progress:
                    progress(v, v)
                return torch.from_numpy(sets_np)
    guides, masks = rendered_guides(scene.guide, frags)
    _, sets = contour_fields(guides, masks, radius=cfg.contour_etf_radius,
                             iterations=cfg.contour_etf_iterations, tau_deg=cfg.tau,
                             progress=progress)
    sets = torch.as_tensor(sets).to(torch.int8)
    if path is not None:
        from .imageio import atomic_path

        arr = np.ascontiguousarray(sets.numpy())
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, sets=arr, sha256=np.array(hashlib.sha256(arr.tobytes()).hexdigest()))
    return sets


#: Version of the contour-set cache files (``contours-*.npz``).
_CONTOURS_FORMAT = 2


def _load_contour_cache(path: Path, shape: tuple[int, int, int],
                        n_sets: int) -> np.ndarray | None:
    """The cached (V, R, R) int8 sets, or None when the file is truncated, corrupt or stale
    (checked: zip CRCs, a sha256 of the sets, the shape and the value range)."""
    import hashlib
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as z:
            sets = z["sets"]
            digest = str(z["sha256"])
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return None
    if (sets.dtype != np.int8 or sets.shape != shape
            or hashlib.sha256(np.ascontiguousarray(sets).tobytes()).hexdigest() != digest
            or sets.size and (int(sets.min()) < -1 or int(sets.max()) >= n_sets)):
        return None
    return sets


def prepare(scene: SceneInput, styles: list[Style], cfg: Config, *,
            cache_dir: str | Path | None = None, callback: Callback | None = None,
            device: str = "cpu") -> tuple[list[ScaleData], dict[str, float], list[str]]:
    """Precompute every scale: views, fragments, contour sets, dictionaries, colour matching."""
    from .color import match_colors, match_colors_regions
    from .dictionary import build_or_load
    from .features import get_extractor

    preflight(scene, styles, cfg)
    cache = Path(cache_dir) if cache_dir is not None else None
    timings: dict[str, float] = {}
    notices: list[str] = []

    def report(phase):
        if callback is None:
            return None
        return lambda done, total: callback(Event(phase, done, total))

    multi = len(styles) > 1  # (preflight checked styles, masks and guidance)
    if not multi and scene.style_mask is not None:
        notices.append("the style-mask texture is unused: it chooses between several styles and "
                       "one was given")

    full_views = make_views(scene.mesh.vertices, cfg.n_views, cfg.render_size)
    tex_long = cfg.texture_size or max(scene.texture.shape[:2])
    extractor = get_extractor(device, cfg.feature_downsample)
    tau = cfg.tau if cfg.method in ("stylebrush", "wu2019") else 180.0
    regions_tex = style_regions(scene.style_mask, len(styles)) if multi else None

    out = []
    for s, f in enumerate(scale_factors(cfg.scales)):
        tag = f" {s + 1}/{cfg.scales}"
        res = max(32, int(round(full_views.resolution * f)))
        views = full_views.with_resolution(res)
        tex_shape = scaled_size(scene.texture.shape[:2], max(8, int(round(tex_long * f))))

        t0 = time.perf_counter()
        frags = render_fragments(scene.mesh, views, cache_dir=cache,
                                 progress=report("fragments" + tag))
        timings[f"fragments{tag}"] = time.perf_counter() - t0
        if cfg.texel_density:  # optimize at the density the views resolve (footprint.py)
            from .footprint import density_matched_shape

            tex_shape = density_matched_shape(tex_shape, frags)

        t0 = time.perf_counter()
        sets = _contour_sets(scene, frags, cfg, cache, report("contours" + tag))
        timings[f"contours{tag}"] = time.perf_counter() - t0
        if cfg.method == "stylebrush":
            empty = int(((sets < 0) & frags.masks()).sum())
            if empty == int(frags.masks().sum()):
                raise InputError("the guidance texture has no contours visible in any view: "
                                 "paint dark lines on a light background, or use --method nnfm")

        regions = None
        if regions_tex is not None:
            lab = torch.from_numpy(regions_tex)
            regions = torch.stack([sample_nearest(lab, frags.uv(i), frags.mask(i))
                                   for i in range(len(frags))]).to(torch.int8)

        t0 = time.perf_counter()
        dicts, style_images, style_masks = [], [], []
        for k, st in enumerate(styles):
            img = st.image
            shape = scaled_size(img.shape[:2], style_long(max(img.shape[:2]), cfg.style_size, f))
            img_s = resize_image(img, shape)
            mask_s = (resize_image(st.mask.astype(np.float32), shape) > 0.5
                      if st.mask is not None else None)
            style_images.append(np.asarray(img_s, np.float32))
            style_masks.append(mask_s)
            if cfg.method in GRAM_METHODS:  # Gram baselines need no dictionary
                continue
            d = build_or_load(img_s, mask_s, cache_dir=cache or Path(".cache/sb_mitsuba"),
                              tau=tau, etf_radius=cfg.style_etf_radius,
                              etf_iterations=cfg.style_etf_iterations, extractor=extractor,
                              progress=report(f"dictionary {k + 1}/{len(styles)}{tag}"),
                              max_bytes=MAX_DICTIONARY_BYTES)
            dicts.append(d)
            if s == len(scale_factors(cfg.scales)) - 1:
                notices.append(f"style dictionary {st.name}: {d.features.shape[0]} features in "
                               f"{d.n_sets} angle sets, {d.nbytes / 2**20:.0f} MiB")
        timings[f"dictionary{tag}"] = time.perf_counter() - t0

        # Colour matching on the used texels (paper §3.4), per style region if several.
        t0 = time.perf_counter()
        used = frags.used_texels(*tex_shape)
        content = resize_image(scene.texture, tex_shape)
        if cfg.init == "random":
            # drawn once at the input's size and resized, so every scale sees the same noise
            content = resize_image(random_texture(scene.texture.shape[:2], cfg.seed), tex_shape)
        if cfg.color_match:
            pix = [(st.image[st.mask] if st.mask is not None else st.image.reshape(-1, 3))
                   for st in styles]
            if regions_tex is None:
                content = match_colors(content, used, pix[0])
            else:
                reg = resize_image(regions_tex.astype(np.float32), tex_shape, nearest=True)
                reg = np.where(used, np.round(reg).astype(np.int64), -1)
                content = match_colors_regions(content, used, reg, pix)
        timings[f"color{tag}"] = time.perf_counter() - t0
        out.append(ScaleData(f, tex_shape, views, frags, sets, regions, dicts,
                             np.asarray(content, np.float32), used,
                             style_images=style_images, style_masks=style_masks))
    return out, timings, notices


# ------------------------------------------------------------------------------------------
# The optimization
# ------------------------------------------------------------------------------------------


_BF16_FAST: bool | None = None


def _bf16_is_fast() -> bool:
    """Whether this CPU multiplies bfloat16 matrices faster than float32 (timed once).

    CPUs without native bf16 (no AVX512-BF16/AMX) emulate it and are slower.
    """
    global _BF16_FAST
    if _BF16_FAST is None:
        import time as _t

        a = torch.randn(256, 1152)
        b = torch.randn(1152, 4096)
        best = {}
        for dt in (torch.float32, torch.bfloat16):
            x, y = a.to(dt), b.to(dt)
            x @ y
            t0 = _t.perf_counter()
            for _ in range(3):
                x @ y
            best[dt] = _t.perf_counter() - t0
        _BF16_FAST = best[torch.bfloat16] < 0.8 * best[torch.float32]
    return _BF16_FAST


def search_dtype(precision: str, device: torch.device | str) -> torch.dtype | None:
    """Dtype of the nearest-neighbour search: ``auto`` = bfloat16 on CPU, float16 on CUDA.

    Low-precision search keeps 8 candidates per feature and re-scores them in float32
    (loss.nnfm_loss ``rerank``): on real VGG features it picks the same neighbours as a float32
    search (tests/test_loss.py, benchmarks/bench_loss.py) at about half the cost on CPU.
    """
    if precision == "auto":
        if torch.device(device).type == "cuda":
            return torch.float16
        return torch.bfloat16 if _bf16_is_fast() else None
    return {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}[precision]


class Objective:
    """Loss of one rendered view: directional NNFM (or a baseline) + λ·TV (paper eq. 4)."""

    def __init__(self, cfg: Config, data: ScaleData, device: str = "cpu") -> None:
        from .features import get_extractor

        self.cfg = cfg
        self.data = data
        self.extractor = get_extractor(device, cfg.feature_downsample)

    def __call__(self, img: torch.Tensor, view: int) -> tuple[torch.Tensor, dict[str, float]]:
        """img ``(R, R, 3)`` render in [0, 1] of view ``view`` → (loss, terms)."""
        from .features import feature_grid_labels, feature_grid_mask
        from .loss import multi_style_nnfm_loss, nnfm_loss, tv_loss

        cfg, data = self.cfg, self.data
        mask = data.fragments.mask(view).to(img.device)
        x = img.permute(2, 0, 1)[None]
        feats = self.extractor(x)[0]  # (C, h, w)
        d = cfg.feature_downsample
        fg = feature_grid_mask(mask, d)
        sets = feature_grid_labels(data.sets[view].long().to(img.device), d)
        keep = fg & (sets >= 0)
        if data.regions is not None:
            reg = feature_grid_labels(data.regions[view].long().to(img.device), d)
            keep = keep & (reg >= 0)
        terms: dict[str, float] = {}
        if int(keep.sum()) == 0:
            style = img.sum() * 0
        else:
            fr = feats[:, keep].T
            sr = sets[keep] if cfg.method == "stylebrush" else torch.zeros_like(sets[keep])
            kw = {"search_dtype": search_dtype(cfg.search_precision, img.device)}
            if data.regions is not None:
                style = multi_style_nnfm_loss(fr, sr, reg[keep], data.dictionaries, **kw)
            else:
                style = nnfm_loss(fr, sr, data.dictionaries[0], **kw)
        tv = tv_loss(x[0], mask)
        terms["style"] = float(style.detach())
        terms["tv"] = float(tv.detach())
        loss = style + cfg.tv_weight * tv
        terms["total"] = float(loss.detach())
        return loss, terms


# --- Baselines: Gatys et al. (gram) and Wu et al. 2019 (wu2019) --------------------------------

#: Methods optimized with Gram-matrix style losses (no style dictionary is built for them).
GRAM_METHODS = ("gram", "wu2019")
#: Gatys style layers, indices into features.VGG_LAYERS: relu1_1, relu2_1, relu3_1. Gatys et al.
#: also use relu4_1 and relu5_1; our backbone stops at relu3_3 (features.py).
GRAM_LAYERS = (0, 2, 4)
#: Content layer (relu3_2; Gatys et al. use conv4_2, beyond our backbone).
CONTENT_LAYER = 5
#: Content targets cached per view up to this many bytes; beyond, recomputed each step.
CONTENT_CACHE_BYTES = 256 * 2**20


def layer_masks(mask: torch.Tensor, layers: list[torch.Tensor]) -> list[torch.Tensor]:
    """Foreground mask (H, W) bool → one (h_l, w_l) bool per (1, C_l, h_l, w_l) layer map:
    True where the whole pooled block of the layer cell is foreground."""
    from .features import feature_grid_mask

    h = mask.shape[-2]
    return [feature_grid_mask(mask, max(1, h // x.shape[-2])).to(x.device) for x in layers]


def masked_layer_features(layers: list[torch.Tensor], masks: list[torch.Tensor],
                          which: tuple[int, ...]) -> list[torch.Tensor]:
    """(C_l, N_l) float32 features of the selected layers at their masks' True cells."""
    return [layers[i][0][:, masks[i]].float() for i in which]


def style_layer_grams(extractor, image: np.ndarray, mask: np.ndarray | None,
                      which: tuple[int, ...] = GRAM_LAYERS) -> list[torch.Tensor]:
    """Gram matrices (C_l, C_l) float32 of a style image ``(H, W, 3)`` in [0, 1] over its
    partial-style ``mask`` (H, W) bool (None: whole image), on the extractor's device."""
    from .loss import gram_matrix

    bb = extractor.backbone
    dev = next(bb.parameters()).device if isinstance(bb, torch.nn.Module) else "cpu"
    x = torch.from_numpy(np.ascontiguousarray(image, np.float32)).permute(2, 0, 1)[None].to(dev)
    m = (torch.from_numpy(np.asarray(mask, bool)) if mask is not None
         else torch.ones(image.shape[:2], dtype=torch.bool)).to(dev)
    with torch.no_grad():
        layers = extractor.forward_layers(x)
        feats = masked_layer_features(layers, layer_masks(m, layers), which)
    return [gram_matrix(f) for f in feats]


def relative_gram_loss(render_feats: list[torch.Tensor],
                       style_grams: list[torch.Tensor]) -> torch.Tensor:
    """Mean over layers of ‖G(F_l) − G_l‖²_F / ‖G_l‖²_F (scalar, ≥ 0; 0 = same statistics).

    render_feats: (C_l, N_l) per layer; style_grams: (C_l, C_l) per layer.
    Departure from Gatys et al. (who weight raw squared Gram differences by 1/(4 N² M²)):
    normalizing by the style's own Gram energy makes every layer O(1) whatever its activation
    scale (our Caffe-scale VGG activations give raw Gram errors of 1e6–1e9), so the default
    weights content_weight = direction_weight = 1 are meaningful.
    """
    from .loss import gram_loss

    total = render_feats[0].new_zeros(())
    for f, g in zip(render_feats, style_grams, strict=True):
        total = total + gram_loss([f], [g]) / g.square().mean().clamp_min(1e-12)
    return total / len(style_grams)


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

    def __init__(self, cfg: Config, data: ScaleData, device: str = "cpu") -> None:
        from .features import get_extractor

        if not data.style_images:
            raise ValueError(f"method {cfg.method} needs ScaleData.style_images (prepare())")
        self.cfg = cfg
        self.data = data
        self.device = device
        self.extractor = get_extractor(device, cfg.feature_downsample)
        self.style_grams = [style_layer_grams(self.extractor, img, m, GRAM_LAYERS)
                            for img, m in zip(data.style_images, data.style_masks, strict=True)]
        self._original = torch.from_numpy(np.ascontiguousarray(data.original, np.float32))
        self._content: dict[int, torch.Tensor] = {}
        self._content_bytes = 0

    def content_target(self, view: int, device: torch.device) -> torch.Tensor:
        """(C, h, w) float32 relu3_2 features of the colour-matched original from ``view``."""
        from .render import render_from_fragments

        hit = self._content.get(view)
        if hit is not None:
            return hit.to(device)
        frags = self.data.fragments
        with torch.no_grad():
            img = render_from_fragments(self._original.to(device), frags.uv(view).to(device),
                                        frags.mask(view).to(device), BACKGROUND)
            f = self.extractor.forward_layers(img.permute(2, 0, 1)[None])[CONTENT_LAYER][0]
            f = f.float()
        if self._content_bytes + f.numel() * 4 <= CONTENT_CACHE_BYTES:
            self._content[view] = f
            self._content_bytes += f.numel() * 4
        return f

    def _style_term(self, layers: list[torch.Tensor], masks: list[torch.Tensor],
                    view: int) -> torch.Tensor:
        from .features import feature_grid_labels

        data = self.data
        if data.regions is None:
            feats = masked_layer_features(layers, masks, GRAM_LAYERS)
            if any(f.shape[1] == 0 for f in feats):
                return layers[0].sum() * 0
            return relative_gram_loss(feats, self.style_grams[0])
        reg = data.regions[view].long().to(layers[0].device)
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

    def terms(self, img: torch.Tensor, view: int) -> dict[str, torch.Tensor]:
        """img (R, R, 3) render in [0, 1] → differentiable terms style, content, tv."""
        from .loss import content_loss, tv_loss

        mask = self.data.fragments.mask(view).to(img.device)
        x = img.permute(2, 0, 1)[None]
        layers = self.extractor.forward_layers(x)
        masks = layer_masks(mask, layers)
        style = self._style_term(layers, masks, view)
        cm = masks[CONTENT_LAYER]
        if int(cm.sum()) == 0:
            content = img.sum() * 0
        else:
            target = self.content_target(view, img.device)[:, cm]
            content = (content_loss(layers[CONTENT_LAYER][0][:, cm].float(), target)
                       / target.square().mean().clamp_min(1e-12))
        return {"style": style, "content": content, "tv": tv_loss(x[0], mask)}

    def combine(self, t: dict[str, torch.Tensor]) -> torch.Tensor:
        cfg = self.cfg
        return t["style"] + cfg.content_weight * t["content"] + cfg.tv_weight * t["tv"]

    def __call__(self, img: torch.Tensor, view: int) -> tuple[torch.Tensor, dict[str, float]]:
        """img ``(R, R, 3)`` render in [0, 1] of view ``view`` → (loss, terms)."""
        t = self.terms(img, view)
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
    tensor orientation (:func:`sb_mitsuba.metrics.orientation_field`, integration scale
    σ = feature_downsample px), whose vector shrinks towards 0 in flat regions (so they pull
    towards "some pattern" rather than a noisy direction). The guidance angle is the centre of
    each pixel's angle set (width τ, from prepare()), i.e. quantized to ±τ/2.
    """

    def __init__(self, cfg: Config, data: ScaleData, device: str = "cpu") -> None:
        from .etf import set_angles

        super().__init__(cfg, data, device)
        self.centres = set_angles(cfg.tau)
        self.sigma = float(cfg.feature_downsample)

    def direction_term(self, img: torch.Tensor, view: int) -> torch.Tensor:
        """½ mean ‖u_R − u_G‖² over the pixels of ``view`` that have a guidance direction."""
        from .metrics import orientation_field, to_gray

        mask = self.data.fragments.mask(view).to(img.device)
        sets = self.data.sets[view].long().to(img.device)
        keep = mask & (sets >= 0)
        if int(keep.sum()) == 0:
            return img.sum() * 0
        vec, _, _ = orientation_field(to_gray(img), mask, self.sigma)
        theta = self.centres.to(img.device, img.dtype)[sets.clamp_min(0)]
        guide = torch.stack([torch.cos(2 * theta), torch.sin(2 * theta)], dim=-1)
        return 0.5 * (vec[keep] - guide[keep]).square().sum(-1).mean()

    def terms(self, img: torch.Tensor, view: int) -> dict[str, torch.Tensor]:
        t = super().terms(img, view)
        t["direction"] = self.direction_term(img, view)
        return t

    def combine(self, t: dict[str, torch.Tensor]) -> torch.Tensor:
        return super().combine(t) + self.cfg.direction_weight * t["direction"]


def make_objective(cfg: Config, data: ScaleData, device: str = "cpu"):
    """The loss of ``cfg.method``: callables ``(img (R, R, 3), view) → (loss, terms)``."""
    if cfg.method in ("stylebrush", "nnfm"):
        return Objective(cfg, data, device)
    if cfg.method == "gram":
        return GramObjective(cfg, data, device)
    if cfg.method == "wu2019":
        return Wu2019Objective(cfg, data, device)
    raise ValueError(f"unknown method {cfg.method!r}")


def _render(cfg: Config, data: ScaleData, tex: torch.Tensor, view: int, step: int,
            renderer) -> torch.Tensor:
    from .render import render_from_fragments

    if cfg.renderer == "mitsuba":
        rgb, cov = renderer.render_mitsuba(tex, view, spp=cfg.spp, seed=step)
        return rgb + (1 - cov)[..., None] * BACKGROUND
    frags = data.fragments
    return render_from_fragments(tex, frags.uv(view), frags.mask(view), BACKGROUND)


def _checkpoint_state(scale: int, it: int, tex: torch.Tensor, opt: torch.optim.Optimizer,
                      rng: np.random.Generator, history: list, cfg: Config) -> dict:
    return {"scale": scale, "iteration": it, "texture": tex.detach().clone(),
            "optimizer": opt.state_dict(), "rng": rng.bit_generator.state,
            "history": list(history), "config": cfg.to_dict(), "format": 1}


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Write a checkpoint atomically (torch.save to a temp file, then rename)."""
    from .imageio import atomic_path

    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint; raises InputError when it is missing or corrupt."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"no checkpoint at {path}; nothing to resume")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
        if not isinstance(state, dict) or state.get("format") != 1:
            raise ValueError("unknown format")
    except Exception as e:
        raise InputError(f"checkpoint {path} is corrupt ({e}); start a new run instead") from None
    return state


def optimize(cfg: Config, scales: list[ScaleData], *, callback: Callback | None = None,
             should_stop: Callable[[], bool] | None = None,
             checkpoint_path: str | Path | None = None, resume: dict | None = None,
             device: str = "cpu", mesh=None) -> Result:
    """Multiscale Adam (paper §3.5) over the prepared scales; see the module docstring.

    Args:
        resume: a checkpoint dict (:func:`load_checkpoint`) to continue from.
        should_stop: polled every step; True saves a checkpoint and returns early.
        checkpoint_path: where checkpoints go every ``cfg.checkpoint_every`` steps.
        mesh: the :class:`~sb_mitsuba.scene.MeshData` (needed for ``renderer="mitsuba"``).
    """
    history: list[dict[str, Any]] = list(resume["history"]) if resume else []
    timings: dict[str, float] = {}
    rng = np.random.default_rng(cfg.seed)
    tex_np = scales[0].original
    start_scale, start_it = 0, 0
    if resume is not None:
        start_scale, start_it = int(resume["scale"]), int(resume["iteration"])
        rng.bit_generator.state = resume["rng"]
    interrupted = False
    tex = None
    for s in range(start_scale, len(scales)):
        data = scales[s]
        phase = f"scale {s + 1}/{len(scales)}"
        t0 = time.perf_counter()
        if resume is not None and s == start_scale:
            tex = resume["texture"].to(device).clone().requires_grad_(True)
        else:
            if s == 0:
                init = data.original
            else:
                # Upsample the previous scale and blend with the colour-matched original (β).
                up = resize_image(tex_np, data.tex_shape)
                init = (1 - cfg.beta) * up + cfg.beta * data.original
                init = np.where(data.used[..., None], init, data.original)
            tex = torch.tensor(np.asarray(init, np.float32), device=device, requires_grad=True)
            start_it = 0
        from .pyramid import make_optimizer

        opt = make_optimizer(cfg.optimizer, tex, cfg.lr)
        weights: dict[int, torch.Tensor] = {}  # per-view pixel weights (footprint.py)
        if resume is not None and s == start_scale:
            opt.load_state_dict(resume["optimizer"])
        renderer = None
        if cfg.renderer == "mitsuba":
            from .render import TextureRenderer

            if mesh is None:
                raise ValueError("renderer='mitsuba' needs the mesh")
            renderer = TextureRenderer(mesh, data.views, data.original)
        objective = make_objective(cfg, data, device)
        # The last good state, restored when a step goes non-finite. ``state_dict()`` holds
        # references to the live Adam moments, so the snapshot must be a deep copy.
        good = tex.detach().clone()
        good_opt = copy.deepcopy(opt.state_dict())
        good_len = len(history)
        for it in range(start_it, cfg.iterations):
            if should_stop is not None and should_stop():
                interrupted = True
                if checkpoint_path is not None:
                    save_checkpoint(checkpoint_path,
                                    _checkpoint_state(s, it, tex, opt, rng, history, cfg))
                break
            views = rng.choice(len(data.views), size=cfg.views_per_iter, replace=False)
            opt.zero_grad(set_to_none=True)
            terms_sum: dict[str, float] = {}
            finite = True
            for v in views:
                img = _render(cfg, data, tex, int(v), it + 1000 * s, renderer)
                if cfg.view_weight_cos > 0:
                    from .footprint import scale_gradient, view_weights

                    if int(v) not in weights:
                        weights[int(v)] = view_weights(data.fragments, int(v), data.tex_shape,
                                                       cfg.view_weight_cos).to(device)
                    img = scale_gradient(img, weights[int(v)])
                loss, terms = objective(img, int(v))
                if not torch.isfinite(loss):
                    finite = False
                    break
                # One backward per view: the Mitsuba path requires it (render.py), and the
                # loss is a mean over views anyway.
                (loss / len(views)).backward()
                for k, val in terms.items():
                    terms_sum[k] = terms_sum.get(k, 0.0) + val / len(views)
            if not finite or (tex.grad is not None and not torch.isfinite(tex.grad).all()):
                with torch.no_grad():
                    tex.copy_(good)
                opt.load_state_dict(copy.deepcopy(good_opt))
                del history[good_len:]  # the steps rolled back are no longer in the texture
                if callback is not None:
                    callback(Event(phase, it + 1, cfg.iterations,
                                   message=f"non-finite loss at step {it + 1}: restored the "
                                           "last good state and skipped the step"))
                continue
            opt.step()
            with torch.no_grad():
                tex.clamp_(0.0, 1.0)
            history.append({"scale": s, "iteration": it, **terms_sum})
            if (it + 1) % cfg.checkpoint_every == 0:
                good = tex.detach().clone()
                good_opt = copy.deepcopy(opt.state_dict())
                good_len = len(history)
            if callback is not None:
                callback(Event(phase, it + 1, cfg.iterations, loss=terms_sum))
            if checkpoint_path is not None and (it + 1) % cfg.checkpoint_every == 0:
                save_checkpoint(checkpoint_path,
                                _checkpoint_state(s, it + 1, tex, opt, rng, history, cfg))
        timings[phase] = time.perf_counter() - t0
        tex_np = tex.detach().cpu().numpy()
        if interrupted:
            break
        resume = None
    last = scales[-1] if not interrupted else scales[s]
    return Result(np.asarray(tex_np, np.float32), last.original, last.used, history, timings,
                  interrupted, views=last.views)


def stylize(scene: SceneInput, styles: list[Style], config: Config | None = None, *,
            callback: Callback | None = None, cache_dir: str | Path | None = None,
            should_stop: Callable[[], bool] | None = None,
            checkpoint_path: str | Path | None = None, resume: dict | None = None,
            device: str | None = None) -> Result:
    """Stylize a scene's texture (Python API; the CLI's ``run`` calls this).

    Args:
        scene: from :func:`sb_mitsuba.scene.load_scene`.
        styles: one or more :class:`Style`; several need ``scene.style_mask``.
        config: parameters (default: the paper's, :class:`~sb_mitsuba.config.Config`).
        callback: receives :class:`Event` progress reports.
        cache_dir: on-disk cache of fragments, contour fields and style dictionaries.
        should_stop, checkpoint_path, resume: see :func:`optimize`.

    Returns:
        :class:`Result` with the texture at the finest optimized resolution.
    """
    from .variant import choose_variant, torch_device

    cfg = (config or Config()).validate()
    choose_variant()
    dev = device or torch_device()
    torch.manual_seed(cfg.seed)
    t0 = time.perf_counter()
    scales, timings, notices = prepare(scene, styles, cfg, cache_dir=cache_dir,
                                       callback=callback, device=dev)
    timings["precompute"] = time.perf_counter() - t0
    if resume is not None:
        saved = dict(resume.get("config", {}))
        for k in ("iterations", "checkpoint_every"):
            saved.pop(k, None)
        now = {k: v for k, v in cfg.to_dict().items() if k in saved}
        diff = sorted(k for k in saved if saved[k] != now.get(k))
        if diff:
            raise InputError(f"--resume: the checkpoint was made with other parameters "
                             f"({', '.join(diff)}); resume with the same config")
    result = optimize(cfg, scales, callback=callback, should_stop=should_stop,
                      checkpoint_path=checkpoint_path, resume=resume, device=dev,
                      mesh=scene.mesh)
    result.timings = {**timings, **result.timings}
    result.notices = notices + result.notices
    if not math.isfinite(float(np.sum(result.texture))):
        raise RuntimeError("optimization produced a non-finite texture")
    return result
