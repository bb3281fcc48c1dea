"""Per-scale precomputation (paper §3.1–3.4): views, fragments, contour angle sets, style
dictionaries, style regions and the colour-matched start texture of every scale.

Owns :class:`ScaleData`, :func:`preflight` and :func:`prepare`; it must not optimize, render
for the loss or write outputs (objectives.py, optimize.py, outputs.py do).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..cache import (
    default_cache_dir,
)
from ..config import Config, scale_factors
from ..errors import InputError
from ..evaluate.texture_metrics import texel_noise
from ..guidance.contour_sets import contour_sets
from ..guidance.guidance import (
    LINE_THRESHOLD,
)
from ..memory import take_peak
from ..precision import vgg_dtype
from ..progress import Callback, Event
from ..render.footprint import (
    best_footprint,
    density_matched_shape,
    loop_spp,
    scale_sizes,
)
from ..render.fragments import Fragments, render_fragments, texel_counts
from ..render.render import sample_nearest
from ..render.seams import seam_points
from ..scene.charts import chart_texels
from ..scene.color import match_colors, match_colors_regions
from ..scene.imageio import resize_image
from ..scene.scene import SceneInput
from ..scene.shapes import part_map
from ..scene.synthetic import random_texture
from ..scene.views import Views, make_views
from ..style.dictionary import build_or_load, estimate_dictionary_bytes
from ..style.features import get_extractor
from ..style.style import Style, prepare_style
from .pyramid import auto_step_sigma, step_confidence

#: Refuse dictionaries above this size (bytes) before building them.
MAX_DICTIONARY_BYTES = 6 * 2**30
#: Methods optimized with Gram-matrix style losses (no style dictionary is built for them).
GRAM_METHODS = ("gram", "wu2019")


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


def preflight(scene: SceneInput, styles: list[Style], cfg: Config, *,
              notices: list[str] | None = None
              ) -> list[tuple[Style, list[tuple[np.ndarray, np.ndarray | None]]]]:
    """Cheap checks of a run's inputs, before anything is computed or written.

    The CLI calls this before it creates the output folder, so that bad input leaves nothing
    behind; :func:`prepare` calls it again. Checks: styles vs. style-mask texture, guidance
    present and with dark contour lines for the directional methods, style images large
    enough for the feature pyramid (:func:`sb_mitsuba.style.style.prepare_style`), and dictionaries
    within :data:`MAX_DICTIONARY_BYTES` at the finest scale.

    Returns :func:`~sb_mitsuba.style.style.prepare_style`'s result for every style.

    Raises:
        InputError: with what is wrong, expected vs. actual, and how to fix it.
    """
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
    limit = MAX_DICTIONARY_BYTES  # read at call time (tests lower it)
    prepared = []
    for st in styles:
        st, scaled = prepare_style(st, cfg, notices=notices)
        prepared.append((st, scaled))
        if cfg.method in GRAM_METHODS:  # the Gram baselines build no dictionary
            continue
        fh, fw = scaled[-1][0].shape[:2]
        est = estimate_dictionary_bytes(fh, fw, tau, d)
        if est > limit:
            raise InputError(f"style image {st.name!r}: its dictionary at {fw}x{fh} px and "
                             f"tau = {tau:g} would take up to {est / 2**20:.0f} MiB, over the "
                             f"limit of {limit / 2**20:.0f} MiB; lower --style-size or raise "
                             "--tau")
    return prepared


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
    # The scene's bitmap lookup {"filter_type", "wrap_mode"} (SceneInput.sampling).
    sampling: dict = field(default_factory=lambda: {"filter_type": "bilinear",
                                                    "wrap_mode": "repeat"})
    # Samples per pixel of the Mitsuba render in the loop (loop_spp).
    spp: int = 4
    # The fragments of a k·R film (k = Config.supersample > 1, else None): the k×k sub-pixel
    # taps of the render in the loop (render.render_supersampled); all else reads ``fragments``.
    subpixel: Fragments | None = None
    # The blur of each Adam step at this scale in texels (Config.step_sigma, or its automatic
    # value: :func:`step_blur`); 0 = none.
    step_sigma: float = 0.0
    # How far each texel's step is its own, (H, W) float32 in [0, 1] (pyramid.step_confidence
    # of the views' counts, Config.confident_views > 0), else None; and the texels a blurred
    # step may move, (H, W) bool: the used ones and the chart texels between them.
    confidence: np.ndarray | None = None
    step_mask: np.ndarray | None = None
    # Per-texel step blur (H, W) float32 texels, max(step_sigma, Config.footprint_blur ×
    # footprint.best_footprint) when footprint_blur > 0, else None (step_sigma everywhere).
    sigma_map: np.ndarray | None = None
    # Per-texel factor of each step (H, W) float32 in [1, Config.footprint_gain]: the texel's
    # footprint.best_footprint, when footprint_gain > 1, else None.
    step_gain: np.ndarray | None = None
    # Points along the UV seams at tex_shape, (uv_a, uv_b) float32 tensors (K, 2) of the same
    # surface points in the two islands (seams.seam_samples), when Config.seam_weight > 0.
    seams: tuple | None = None


def rare_texel_blurs(cfg: Config, mesh, frags: Fragments, counts: np.ndarray,
                     tex_shape: tuple[int, int], sigma: float
                     ) -> tuple[np.ndarray | None, ...]:
    """The step blurs and gains of rarely seen texels and magnified charts at one scale
    (docs/DESIGN.md "Rarely seen texels and magnified charts"): ``(confidence, step_mask,
    sigma_map, step_gain)`` of :class:`ScaleData`, each None when its option is off.
    ``counts`` (H, W) int: the views reaching each texel (``Fragments.view_counts``);
    ``sigma``: the scale's step blur."""
    confidence = step_mask = sigma_map = gain = None
    if cfg.confident_views > 0:
        confidence = step_confidence(counts, cfg.confident_views)
    if cfg.footprint_blur > 0 or cfg.footprint_gain > 1:
        # per pixel, not per sub-pixel tap: the loss sees the pixels
        fp = best_footprint(frags, tex_shape)
        if cfg.footprint_blur > 0:
            sigma_map = np.maximum(sigma, cfg.footprint_blur * fp).astype(np.float32)
        if cfg.footprint_gain > 1:
            gain = np.clip(fp, 1.0, cfg.footprint_gain).astype(np.float32)
    if confidence is not None or sigma_map is not None or gain is not None:
        # where a view's pixel centres reach only some texels, the ones between take the
        # (blurred) step too: a mask of the reached ones alone would stipple it again
        step_mask = (counts > 0) | chart_texels(mesh, tex_shape)
    return confidence, step_mask, sigma_map, gain


def step_blur(cfg: Config, style_images: list, style_masks: list,
              own_sides: list[int] | None = None) -> float:
    """The step blur σ (texels) of one scale: ``Config.step_sigma``, or (−1) the largest
    :func:`pyramid.auto_step_sigma` of the scale's style images (H, W, 3) float32 [0, 1], each
    measured over its partial-style mask (H, W) bool or None: the smoothest style sets it.
    ``own_sides``: each image's long side as given (px); an image larger at this scale was
    enlarged, and takes at least the blur of its enlargement. None: none was."""
    if cfg.step_sigma >= 0:
        return float(cfg.step_sigma)
    sides = own_sides or [max(img.shape[:2]) for img in style_images]
    return max(auto_step_sigma(max(texel_noise(img, mask), 1e-6),
                               enlarged=max(img.shape[:2]) / side)
               for img, mask, side in zip(style_images, style_masks, sides, strict=True))


def _half(progress: Callable[[int, int], None] | None,
          part: int) -> Callable[[int, int], None] | None:
    """One of the two equal parts (0, 1) of a phase: ``(i, n)`` → ``progress(part·n + i, 2n)``."""
    if progress is None:
        return None
    return lambda i, n: progress(part * n + i, 2 * n)


def prepare(scene: SceneInput, styles: list[Style], cfg: Config, *,
            cache_dir: str | Path | None = None, callback: Callback | None = None,
            device: str = "cpu", memory: dict[str, float] | None = None,
            only_views: Callable | None = None,
            ) -> tuple[list[ScaleData], dict[str, float], list[str]]:
    """Precompute every scale: views, fragments, contour sets, dictionaries, colour matching.
    ``only_views(scale, fragments, tex_shape)``: the views whose contour sets are needed, each
    with the window it needs them in (a touch-up's ``{view: (rows, cols)}``); None for all.

    Returns the scales, seconds per phase and notices; ``memory``, if given, receives the peak
    RSS (MiB) of each phase (memory.py).
    """
    cache = Path(cache_dir) if cache_dir is not None else None
    timings: dict[str, float] = {}
    if memory is not None:
        take_peak()  # the phases' peaks start here

    def done(phase: str, t0: float) -> None:
        timings[phase] = time.perf_counter() - t0
        if memory is not None:
            memory[phase] = take_peak()
    notices: list[str] = []
    prepared = preflight(scene, styles, cfg, notices=notices)
    styles = [st for st, _ in prepared]
    own_sides = [max(st.image.shape[:2]) for st in styles]  # as given: step_blur's enlargement

    def report(phase):
        if callback is None:
            return None
        return lambda done, total: callback(Event(phase, done, total))

    multi = len(styles) > 1  # (preflight checked styles, masks and guidance)
    if not multi and scene.style_mask is not None:
        notices.append("the style-mask texture is unused: it chooses between several styles and "
                       "one was given")

    regions_tex = style_regions(scene.style_mask, len(styles)) if multi else None
    full_views = make_views(scene.mesh.vertices, cfg.n_views, cfg.render_size)
    # The dictionary's features in the precision of the render's (precision.py).
    extractor = get_extractor(device, cfg.feature_downsample, vgg_dtype(cfg.vgg_precision, device))
    tau = cfg.tau if cfg.method in ("stylebrush", "wu2019") else 180.0

    # The dictionaries first, while the process is small: a build's temporaries (VGG on the
    # rotated canvases) then no longer stack on the fragments and contour fields (the paper
    # preset's peak, 4.4 GiB during the scale-2 build, docs/PERFORMANCE.md).
    dictionaries = []
    for s in range(cfg.scales):
        tag = f" {s + 1}/{cfg.scales}"
        t0 = time.perf_counter()
        dicts = []
        for k, (st, scaled) in enumerate(prepared):
            img_s, mask_s = scaled[s]
            if cfg.method in GRAM_METHODS:  # Gram baselines need no dictionary
                continue
            d = build_or_load(img_s, mask_s, cache_dir=cache or default_cache_dir(),
                              tau=tau, etf_radius=cfg.style_etf_radius,
                              etf_iterations=cfg.style_etf_iterations, extractor=extractor,
                              progress=report(f"dictionary {k + 1}/{len(styles)}{tag}"),
                              max_bytes=MAX_DICTIONARY_BYTES,
                              stroke_check=cfg.style_stroke_check if tau < 180 else 0.0,
                              rotation_step=cfg.style_rotation_step if tau < 180 else 1)
            dicts.append(d)
            if s == cfg.scales - 1:
                notices.append(f"style dictionary {st.name}: {d.features.shape[0]} features in "
                               f"{d.n_sets} angle sets, {d.nbytes / 2**20:.0f} MiB")
        dictionaries.append(dicts)
        done(f"dictionary{tag}", t0)

    out = []
    for s, f in enumerate(scale_factors(cfg.scales)):
        tag = f" {s + 1}/{cfg.scales}"
        dicts = dictionaries[s]
        res, tex_shape = scale_sizes(full_views.resolution, scene.texture.shape[:2], f,
                                    cfg.texture_size)
        views = full_views.with_resolution(res)

        t0 = time.perf_counter()
        k = cfg.supersample
        prog = report("fragments" + tag)
        frags = render_fragments(scene.mesh, views, cache_dir=cache,
                                 progress=_half(prog, 0) if k > 1 else prog)
        sub = None
        if k > 1:  # the k·R film's pixel centres are the sub-cell centres (a + 0.5) / k
            sub = render_fragments(scene.mesh, views.with_resolution(k * res), cache_dir=cache,
                                   progress=_half(prog, 1))
        done(f"fragments{tag}", t0)
        if cfg.texel_density:  # optimize at the density the views resolve (footprint.py)
            tex_shape = density_matched_shape(tex_shape, frags, cfg.density_quantile)

        t0 = time.perf_counter()
        sets = contour_sets(scene, frags, cfg, cache, report("contours" + tag),
                             only_views and only_views(s, frags, tex_shape))
        done(f"contours{tag}", t0)
        if cfg.method == "stylebrush":
            empty = int(((sets < 0) & frags.masks()).sum())
            if empty == int(frags.masks().sum()):
                raise InputError("the guidance texture has no contours visible in any view: "
                                 "paint dark lines on a light background, or use --method nnfm")

        regions = None
        if regions_tex is not None:
            lab = torch.from_numpy(regions_tex)
            regions = torch.stack([sample_nearest(lab, frags.uv(i), frags.mask(i),
                                                  wrap_mode=scene.wrap_mode)
                                   for i in range(len(frags))]).to(torch.int8)

        style_images = [scaled[s][0] for _, scaled in prepared]
        style_masks = [scaled[s][1] for _, scaled in prepared]

        # Colour matching fitted on the used texels (paper §3.4), per style region if several;
        # applied to every texel (the paper's leaves unseen ones as they were: color.py says why).
        t0 = time.perf_counter()
        counts = texel_counts(frags, sub, tex_shape, scene.sampling)
        used = counts > 0
        content = resize_image(scene.texture, tex_shape)
        if cfg.init == "random":
            # drawn once at the input's size and resized, so every scale sees the same noise
            content = resize_image(random_texture(scene.texture.shape[:2], cfg.seed), tex_shape)
        if cfg.color_match:
            pix = [(st.image[st.mask] if st.mask is not None else st.image.reshape(-1, 3))
                   for st in styles]
            if regions_tex is None and len(scene.parts) < 2:
                content = match_colors(content, used, pix[0])
            else:  # per style region and per texture of a multi-shape scene (shapes.py)
                reg = np.zeros(tex_shape, np.int64)
                if regions_tex is not None:
                    reg = resize_image(regions_tex.astype(np.float32), tex_shape, nearest=True)
                    reg = np.round(reg).astype(np.int64)
                n = max(1, len(scene.parts))
                if n > 1:
                    part = part_map(scene.parts, scene.texture.shape[:2], tex_shape)
                    reg = np.where(reg >= 0, reg * n + part, -1)
                content = match_colors_regions(content, used, reg,
                                               [p for p in pix for _ in range(n)])
        done(f"color{tag}", t0)
        sigma = step_blur(cfg, style_images, style_masks, own_sides)
        confidence, step_mask, sigma_map, gain = rare_texel_blurs(cfg, scene.mesh, frags,
                                                                  counts, tex_shape, sigma)
        spp = loop_spp(cfg.spp, frags, tex_shape) if cfg.renderer == "mitsuba" else cfg.spp
        out.append(ScaleData(f, tex_shape, views, frags, sets, regions, dicts,
                             np.asarray(content, np.float32), used,
                             style_images=style_images, style_masks=style_masks,
                             sampling=scene.sampling, spp=spp or 4, subpixel=sub,
                             step_sigma=sigma,
                             confidence=confidence, step_mask=step_mask,
                             sigma_map=sigma_map, step_gain=gain,
                             seams=seam_points(scene.mesh, tex_shape, cfg.seam_weight)))
    if cfg.step_sigma < 0:
        notices.append("step blur (step_sigma = -1, auto from the style's texel noise and "
                       "enlargement): σ = "
                       + " / ".join(f"{d.step_sigma:.2f}" for d in out)
                       + " texels at scale " + " / ".join(str(i + 1) for i in range(len(out))))
    return out, timings, notices
