"""Metrics of a stylized mesh (issues #6, #12): direction alignment, style and content distance.

All metrics are measured on renders of the stylized texture (the fragment path, unlit, at the
run's render resolution), on *held-out* views that share no camera with the optimization
(``scene.views.heldout_view_groups``: directions in the gaps of the training set, other
distances, fields of view, rolled up vectors, close-ups at 2–4× magnification; each camera's
angle to the nearest training camera is reported; and the group *texel 1:1*, the 4× close-ups'
cameras at the magnification ``m`` of the run's texels per rendered pixel, so one texel of the
texture covers about one rendered pixel), and, for reference, on a subset of the training views.
:data:`OPTIMIZED_BY` says, per metric, which methods' losses optimize it.

* **Direction alignment.** The orientation of the synthesized pattern at a pixel is the
  eigenvector of least variation of the structure tensor of the grey render (Sobel gradients,
  tensor smoothed with a Gaussian of ``sigma`` pixels; 2 feature-grid cells = 2·d px by
  default), compared with a guidance direction field. The axial error is in [0°, 90°]; random
  orientations give 45° on average. Coherence-weighted mean (coherence (λ₁ − λ₂)/(λ₁ + λ₂):
  flat, patternless regions count little) and plain median, for the stylized texture and, as
  a reference, for the colour-matched original (``_before``). Two guide fields:
  ``align_*`` against the project's contour field (the guide rendered through the fragments,
  then :func:`sb_mitsuba.guidance.guidance.contour_fields`: distance transform → Kang ETF, as the
  optimization's angle sets are made but without quantizing), and ``align_dt_*`` against
  :func:`~.alignment.guide_field_structure` (structure tensor of the distance to the rendered
  guide lines: no ETF). ``align_etf_*`` measures the render with the ETF instead
  (:func:`~.alignment.etf_alignment`).
* **Style distance.** Undirected NNFM (``loss.nnfm_loss`` against a τ = 180° dictionary of the
  style image at the run's ``style_size``: mean cosine distance to the nearest style feature,
  in [0, 2]); the relative Gram distance of the Gatys layers
  (:func:`sb_mitsuba.style.loss.relative_gram_loss`: ‖G_R − G_S‖²/‖G_S‖², mean over layers); and,
  on layers no loss uses, the sliced Wasserstein distance (:func:`sliced_wasserstein`) between
  the relu4_1 / relu5_1 features (:class:`sb_mitsuba.style.features.DeepVGG`) of all scored views
  pooled and those of the style image (``swd_relu4_1``, ``swd_relu5_1``; ``_before``: the
  colour-matched original). The close-up groups (and *texel 1:1* where ``m`` ≥
  :data:`MAGNIFIED_FROM`) also compare with the painting magnified as much as they magnify
  the texture, bilinear as the render resamples it (``swd_*_mag``;
  its centre, at most :data:`MAGNIFIED_SIDE` px a side): the painting as it looks at the
  distance the close-up looks at the surface. With several styles each is measured over the
  whole foreground (``nnfm_<name>``), not per style region.
* **Content distance.** Mean cosine distance 1 − cos between the features of renders of the
  stylized texture and of the original (``content``, relu3_3) or the colour-matched original
  (``content_cm``, relu3_3; ``content_cm_relu4_1``), over the foreground cells; VGG features are
  non-negative, so it lies in [0, 1].

* **Seams.** ``texture.seam_rms``: the RMS colour difference of ``texture.png`` across the
  mesh's UV seams, one texel into each island (:func:`sb_mitsuba.render.seams.seam_difference`;
  ``seam_rms_start``: of the colour-matched start). The seam term optimizes it (seam_weight).

:mod:`.alignment` holds the pure alignment functions (:func:`~.alignment.direction_alignment`,
:func:`~.alignment.etf_alignment`, :func:`~.alignment.guide_field_structure`).

Owns the metrics of a finished run; it must not be imported by the optimizer (data flows
one way: the optimizer's outputs → metrics).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from ..cache import atomic_write_text, default_cache_dir
from ..config import Config
from ..errors import InputError
from ..guidance.guidance import contour_fields, rendered_guides
from ..render.fragments import render_fragments
from ..render.render import BACKGROUND, render_from_fragments
from ..render.seams import seam_difference
from ..render.variant import choose_variant, torch_device
from ..scene.imageio import load_image, resize_image
from ..scene.scene import load_scene
from ..scene.views import heldout_view_groups, make_views
from ..style.dictionary import build_or_load
from ..style.features import DEEP_LAYERS, feature_grid_mask, get_deep_vgg, get_extractor
from ..style.loss import (
    GRAM_LAYERS,
    layer_masks,
    masked_layer_features,
    nnfm_loss,
    relative_gram_loss,
    style_layer_grams,
)
from ..style.style import load_style, prepare_style
from .alignment import direction_alignment, etf_alignment, guide_field_structure
from .texture_metrics import crop_origin, magnified_style, texture_quality

__all__ = ["OPTIMIZED_BY", "evaluate_run", "sliced_wasserstein"]

#: Layer whose features the content distance compares (index into features.VGG_LAYERS).
CONTENT_METRIC_LAYER = 6  # relu3_3
#: Fewest pooled feature vectors for a sliced Wasserstein distance (else NaN).
MIN_SWD_SAMPLES = 16
#: Training views (evenly spaced) whose texel density sets the texel-noise reference's scale.
TEXEL_DENSITY_VIEWS = 8
#: Which methods' losses optimize each metric (``_before`` and per-style keys inherit).
OPTIMIZED_BY = {
    "align_mean_deg": "wu2019 (exactly this, at another scale); stylebrush's angle sets use "
                      "the same ETF guide",
    "align_median_deg": "as align_mean_deg",
    "align_etf_mean_deg": "none directly; stylebrush's angle sets use the same ETF guide",
    "align_dt_mean_deg": "none (wu2019 optimizes the same render orientation, against the ETF "
                         "guide)",
    "align_dt_median_deg": "as align_dt_mean_deg",
    "nnfm": "nnfm (exactly), stylebrush (within angle sets)",
    "gram": "gram, wu2019",
    "swd_relu4_1": "none",
    "swd_relu5_1": "none",
    "swd_relu4_1_mag": "none",
    "swd_relu5_1_mag": "none",
    "content": "none exactly (gram, wu2019: relu3_2 against the colour-matched original)",
    "content_cm": "near gram's and wu2019's content term (relu3_2, colour-matched original)",
    "content_cm_relu4_1": "none",
    "seam_rms": "every method with seam_weight > 0 (the default), at the optimized scale",
}


# ------------------------------------------------------------------------------------------
# Metrics no method optimizes (issue #12)
# ------------------------------------------------------------------------------------------


def sliced_wasserstein(a: torch.Tensor, b: torch.Tensor, n_proj: int = 128,
                       n_quantiles: int = 256, seed: int = 0) -> float:
    """Sliced 2-Wasserstein distance between two point sets ``a (N, C)`` and ``b (M, C)``.

    ``sqrt(mean over θ of W2²(a·θ, b·θ))`` over ``n_proj`` random unit directions θ (fixed
    ``seed``); each 1-D W2² compares ``n_quantiles`` evenly spaced quantiles, so ``N != M``
    is fine. Same units as the features; 0 for identical distributions. For isotropic
    Gaussians with means μ_a, μ_b and standard deviations σ_a, σ_b it tends to
    ``sqrt(|μ_a − μ_b|²/C + (σ_a − σ_b)²)``.
    """
    a, b = a.double(), b.double()
    g = torch.Generator().manual_seed(seed)
    theta = torch.randn(a.shape[1], n_proj, generator=g, dtype=torch.float64)
    theta = (theta / theta.norm(dim=0, keepdim=True)).to(a.device)
    q = (torch.arange(n_quantiles, dtype=torch.float64, device=a.device) + 0.5) / n_quantiles
    pa = torch.quantile(a @ theta, q, dim=0)
    pb = torch.quantile(b @ theta, q, dim=0)
    return float(((pa - pb) ** 2).mean().sqrt())


# ------------------------------------------------------------------------------------------
# Run evaluation
# ------------------------------------------------------------------------------------------


def _mean(xs: list[float]) -> float:
    xs = [x for x in xs if x == x]
    return float(np.mean(xs)) if xs else float("nan")


def _view_metrics(scene, frags, textures: dict[str, np.ndarray], styles: list[dict], cfg,
                  extractor, device: str, region: torch.Tensor | None = None) -> dict[str, list]:
    """Per-view values of the metrics over the views of ``frags`` (see the module docstring):
    ``{key: [float per scored view]}``, plus ``{"deep_<layer>_<texture>": [(N, C) tensors]}``
    (the pooled deep features, for :func:`_summarize`). ``region``: (H, W, 3) float 0/1
    texels; the alignment metrics then count only the pixels that see it."""
    v = len(frags)
    angle = sets = guides = masks = None
    if scene.guide is not None:
        guides, masks = rendered_guides(scene.guide, frags, **scene.sampling)
        angle, sets = contour_fields(guides, masks, radius=cfg.contour_etf_radius,
                                     iterations=cfg.contour_etf_iterations, tau_deg=cfg.tau)
    sigma = 2.0 * cfg.feature_downsample
    d = cfg.feature_downsample
    deep = get_deep_vgg(device)
    acc: dict[str, list] = {}

    def add(k: str, val) -> None:
        acc.setdefault(k, []).append(val if torch.is_tensor(val) else float(val))

    tex_t = {k: torch.from_numpy(np.ascontiguousarray(t, np.float32)).to(device)
             for k, t in textures.items()}
    with torch.no_grad():
        for i in range(v):
            uv, m = frags.uv(i).to(device), frags.mask(i).to(device)
            if not bool(m.any()):
                continue
            renders = {k: render_from_fragments(t, uv, m, BACKGROUND, **scene.sampling)
                       for k, t in tex_t.items()}
            x = {k: r.permute(2, 0, 1)[None] for k, r in renders.items()}
            if angle is not None:
                seen = m.cpu()
                if region is not None:  # the pixels that see the region's texels
                    seen = seen & (render_from_fragments(region, uv, m, 0.0, filter_type="nearest",
                                                         wrap_mode=scene.wrap_mode)[..., 0].cpu()
                                   > 0.5)
                guided = seen & (sets[i] >= 0)
                dt_angle, dt_valid = guide_field_structure(guides[i], masks[i], sigma=sigma)
                for name in ("stylized", "color_matched"):
                    if name not in renders:
                        continue
                    tag = "" if name == "stylized" else "_before"
                    a = direction_alignment(renders[name].cpu(), angle[i], guided, sigma=sigma)
                    if a["pixels"]:
                        add(f"align_mean_deg{tag}", a["mean_deg"])
                        add(f"align_median_deg{tag}", a["median_deg"])
                    e = etf_alignment(renders[name].cpu(), angle[i], guided)
                    if e["pixels"]:
                        add(f"align_etf_mean_deg{tag}", e["mean_deg"])
                    if bool(dt_valid.any()):
                        b = direction_alignment(renders[name].cpu(), dt_angle,
                                                seen & dt_valid, sigma=sigma)
                        if b["pixels"]:
                            add(f"align_dt_mean_deg{tag}", b["mean_deg"])
                            add(f"align_dt_median_deg{tag}", b["median_deg"])
            layers = {k: extractor.forward_layers(xx) for k, xx in x.items()}
            lm = layer_masks(m, layers["stylized"])
            # style distances
            feats = extractor(x["stylized"])[0]
            fg = feature_grid_mask(m, d)
            if int(fg.sum()) > 0:
                fr = feats[:, fg].T
                for st in styles:
                    add(f"nnfm_{st['name']}", float(nnfm_loss(
                        fr, torch.zeros(fr.shape[0], dtype=torch.long, device=fr.device),
                        st["dictionary"], directional=False)))
            rf = masked_layer_features(layers["stylized"], lm, GRAM_LAYERS)
            if all(f.shape[1] > 0 for f in rf):
                for st in styles:
                    add(f"gram_{st['name']}", float(relative_gram_loss(rf, st["grams"])))
            # deep layers (no loss uses them): pooled features, content at relu4_1
            dl = {k: deep(xx) for k, xx in x.items() if k in ("stylized", "color_matched")}
            dm = deep.cell_masks(m)
            for k, maps in dl.items():
                for name, fmap, mk in zip(DEEP_LAYERS, maps, dm, strict=True):
                    if int(mk.sum()) > 0:
                        add(f"deep_{name}_{k}", fmap[0][:, mk].T.float().cpu())
            if "color_matched" in dl and int(dm[0].sum()) > 0:
                fs, fo = dl["stylized"][0][0][:, dm[0]], dl["color_matched"][0][0][:, dm[0]]
                add("content_cm_relu4_1",
                    float((1 - F.cosine_similarity(fs, fo, dim=0, eps=1e-8)).mean()))
            # content distances
            cm = lm[CONTENT_METRIC_LAYER]
            if int(cm.sum()) > 0:
                fs = layers["stylized"][CONTENT_METRIC_LAYER][0][:, cm].float()
                for ref, key in (("original", "content"), ("color_matched", "content_cm")):
                    if ref in layers:
                        fo = layers[ref][CONTENT_METRIC_LAYER][0][:, cm].float()
                        cos = F.cosine_similarity(fs, fo, dim=0, eps=1e-8)
                        add(key, float((1 - cos).mean()))
    return acc


def _summarize(acc: dict[str, list], styles: list[dict],
               magnified: list[dict] | None = None) -> dict[str, float]:
    """Per-view values → metrics: means over views; sliced Wasserstein distances of the pooled
    deep features against each style's; ``nnfm``, ``gram``, ``swd_*`` averaged over styles.
    ``magnified``: per style, the deep features of the painting magnified as much as the
    views magnify the texture (a close-up group, :func:`_magnified_deep`): ``swd_*_mag`` too."""
    out = {k: _mean(vals) for k, vals in acc.items() if not k.startswith("deep_")}
    refs = [("", [st["deep"] for st in styles])]
    if magnified is not None:
        refs.append(("_mag", magnified))
    kinds = ["nnfm", "gram"]
    for suffix, deeps in refs:
        for name in DEEP_LAYERS:
            for tex, tag in (("stylized", ""), ("color_matched", "_before")):
                pooled = acc.get(f"deep_{name}_{tex}", [])
                feats = torch.cat(pooled) if pooled else torch.zeros(0, 1)
                kind = f"swd_{name}{suffix}{tag}"
                kinds.append(kind)
                for st, deep in zip(styles, deeps, strict=True):
                    ref = deep[name]
                    ok = len(feats) >= MIN_SWD_SAMPLES and len(ref) >= MIN_SWD_SAMPLES
                    out[f"{kind}_{st['name']}"] = (
                        sliced_wasserstein(feats, ref) if ok else float("nan"))
    for kind in kinds:
        names = [f"{kind}_{st['name']}" for st in styles]
        vals = [out[k] for k in names if k in out]
        if vals:
            out[kind] = _mean(vals)
    return dict(sorted(out.items()))


def _merge(accs: list[dict[str, list]]) -> dict[str, list]:
    out: dict[str, list] = {}
    for a in accs:
        for k, vals in a.items():
            out.setdefault(k, []).extend(vals)
    return out


def _style_deep_features(image: np.ndarray, mask: np.ndarray | None,
                         device: str) -> dict[str, torch.Tensor]:
    """relu4_1 / relu5_1 features ``{layer: (N, 512) float32 cpu}`` of a style image
    ``(H, W, 3)`` over the cells inside its partial-style ``mask`` (None: all)."""
    x = torch.from_numpy(np.ascontiguousarray(image, np.float32)).permute(2, 0, 1)[None]
    m = (torch.from_numpy(np.asarray(mask, bool)) if mask is not None
         else torch.ones(image.shape[:2], dtype=torch.bool)).to(device)
    with torch.no_grad():
        deep = get_deep_vgg(device)
        maps = deep(x.to(device))
    return {name: f[0][:, mk].T.float().cpu()
            for name, f, mk in zip(DEEP_LAYERS, maps, deep.cell_masks(m), strict=True)}


#: The painting magnified for a close-up group's ``swd_*_mag`` is cut to at most this many
#: pixels a side (its centre; for a partial style the crop inside its mask nearest the
#: centre, :func:`~.texture_metrics.crop_origin`): the
#: deep VGG's cost grows with the area, and 4× of a 384 px painting is 1536 px.
MAGNIFIED_SIDE = 768
#: Groups that magnify the texture at least this much (the close-ups; *texel 1:1* where the
#: texture is that much denser than the training renders) get ``swd_*_mag``.
MAGNIFIED_FROM = 1.5


def _magnified_deep(image: np.ndarray, mask: np.ndarray | None, magnification: float,
                    device: str) -> dict[str, torch.Tensor]:
    """:func:`_style_deep_features` of the style image (H, W, 3) as the loss sees it, magnified
    by ``magnification`` as the render magnifies the texture (bilinear,
    :func:`~.texture_metrics.magnified_style`), its centre cut to :data:`MAGNIFIED_SIDE`."""
    big = magnified_style(image, magnification)
    h, w = big.shape[:2]
    m = None if mask is None else resize_image(np.asarray(mask, np.float32), (h, w)) > 0.5
    y, x = crop_origin((h, w), MAGNIFIED_SIDE, m)  # as closeup.png crops the painting
    cut = (slice(y, y + MAGNIFIED_SIDE), slice(x, x + MAGNIFIED_SIDE))
    return _style_deep_features(big[cut], None if m is None else m[cut], device)


def _resolve(p: str | None, run_dir: Path) -> str | None:
    """A path from run.json: as given (relative to the cwd), else relative to the run folder."""
    if p is None:
        return None
    if Path(p).exists() or Path(p).is_absolute():
        return p
    alt = run_dir / p
    return str(alt) if alt.exists() else p


def run_scene(run_dir: Path, info: dict):
    """The :class:`~sb_mitsuba.scene.scene.SceneInput` a finished run in ``run_dir`` was made
    from (``info``: its run.json): the invocation's scene or mesh, texture, guide and unwrap,
    each path as :func:`_resolve` finds it. Raises InputError when run.json names no scene."""
    inv = info.get("invocation", {})
    scene_path = _resolve(inv.get("scene") or inv.get("mesh") or info.get("scene"), run_dir)
    if scene_path is None:
        raise InputError(f"{run_dir / 'run.json'} names no scene")
    return load_scene(scene_path, texture=_resolve(inv.get("texture"), run_dir),
                      guide=_resolve(inv.get("guide"), run_dir),
                      unwrap=bool(inv.get("unwrap", False)))


def run_styles(run_dir: Path, info: dict) -> list:
    """The :class:`~sb_mitsuba.style.style.Style` images (and partial-style masks) a finished
    run in ``run_dir`` was made with (``info``: its run.json), each path as :func:`_resolve`
    finds it; [] when run.json names none."""
    inv = info.get("invocation", {})
    paths = inv.get("style") or info.get("styles") or []
    masks = inv.get("style_image_mask") or []
    return [load_style(_resolve(sp, run_dir), _resolve(masks[k], run_dir) if k < len(masks)
                       else None) for k, sp in enumerate(paths)]


def evaluate_run(run_dir: str | Path, n_views: int = 16, *, train_views: int = 8,
                 device: str | None = None, region: np.ndarray | None = None) -> dict[str, Any]:
    """Evaluate a finished run folder and store the metrics in its ``run.json``.

    run_dir: a ``stylebrush run`` output folder (``run.json``, ``texture.png``, optionally
    ``texture_color_matched.png``). n_views: held-out views
    (:func:`sb_mitsuba.scene.views.heldout_view_groups`). train_views: how many of the run's own
    views (evenly spaced) are also measured (0: none).

    Returns ``{"heldout": {...}, "groups": [...], "train": {...}, "n_views", "render_size",
    "heldout_min_angle_deg", "heldout_max_angle_deg", "optimized_by", "seconds"}``:
    ``heldout`` over all ``n_views`` held-out views, ``groups`` per held-out group (name, n,
    distance, fov_deg, magnification, roll_deg, each camera's ``nearest_train_deg``, its
    ``metrics``), the last the group *texel 1:1* (``scene.views.TEXEL_GROUP``; empty, so left
    out, when ``n_views`` < 5): the 4× close-ups' cameras magnifying the texture by the
    training views' texels of ``texture.png`` per rendered pixel ``m``
    (``texture.texels_per_pixel``), so one of its texels covers about one pixel, against the
    painting magnified by ``m`` (``swd_*_mag``, where ``m`` ≥ :data:`MAGNIFIED_FROM`; below it
    the texture is no denser than the renders and the group gets none, and ``"note"`` says
    so); its entry names the group it ``repeats``, and its views are not pooled again into
    ``heldout``;
    with the metrics of the module docstring (``align_*`` in degrees, ``nnfm``/``gram``/``swd_*``
    averaged over the styles and per style as ``nnfm_<name>``, ``content`` against the original
    texture, ``content_cm*`` against the colour-matched one); ``optimized_by`` is
    :data:`OPTIMIZED_BY`. The same dict is written under ``"metrics"`` in ``run.json``
    (atomically); nothing is printed. ``region`` (H, W) bool texels: the alignment metrics only
    where the views see them (a touch-up's region), written under ``"metrics_region"``.

    Raises:
        InputError: the folder is not a finished run, or its inputs moved.
    """
    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    rj = run_dir / "run.json"
    if not rj.exists() or not (run_dir / "texture.png").exists():
        raise InputError(f"{run_dir} is not a finished run folder (needs run.json and "
                         "texture.png); run `stylebrush run ... --out DIR` first")
    try:
        info = json.loads(rj.read_text())
    except ValueError as e:
        raise InputError(f"{rj} is not valid JSON: {e}") from None
    choose_variant()
    dev = device or torch_device()
    inv = info.get("invocation", {})
    cfg = Config(**info["config"])
    scene = run_scene(run_dir, info)
    written = load_image(run_dir / "texture.png", what="stylized texture")
    shape = scene.texture.shape[:2]
    stylized = written if written.shape[:2] == shape else resize_image(written, shape)
    textures = {"stylized": stylized, "original": scene.texture}
    if (run_dir / "texture_color_matched.png").exists():
        cmt = load_image(run_dir / "texture_color_matched.png", what="colour-matched texture")
        textures["color_matched"] = cmt if cmt.shape[:2] == shape else resize_image(cmt, shape)

    extractor = get_extractor(dev, cfg.feature_downsample)
    cache = Path(inv.get("cache") or default_cache_dir())
    styles = []
    for st in run_styles(run_dir, info):
        st, scaled = prepare_style(st, cfg)
        img_s, mask_s = scaled[-1]
        dictionary = build_or_load(img_s, mask_s, cache_dir=cache, tau=180.0,
                                   etf_radius=cfg.style_etf_radius,
                                   etf_iterations=cfg.style_etf_iterations, extractor=extractor)
        grams = style_layer_grams(extractor, img_s, mask_s, GRAM_LAYERS)
        styles.append({"name": st.name, "dictionary": dictionary, "grams": grams,
                       "deep": _style_deep_features(img_s, mask_s, dev), "image": st.image,
                       "scaled": (img_s, mask_s),
                       "mask": st.mask})
    if not styles:
        raise InputError(f"{rj} names no style image")

    train = make_views(scene.mesh.vertices, cfg.n_views, cfg.render_size)

    def train_fragments(n: int):
        pick = np.unique(np.linspace(0, len(train) - 1, min(n, len(train))).round().astype(int))
        return render_fragments(scene.mesh, train.subset(pick), cache_dir=cache)

    # Texel noise of the texture as written, against the painting at its magnification on the
    # texture: the texel density of the *training* views (always; a held-out close-up group's
    # density would magnify the reference 2-4x too little). That density of texture.png's
    # texels (``texels_per_pixel``; not the input texture's: the renders resample texture.png
    # resized to the input's shape where the run wrote another) is also the magnification of
    # the held-out group that shows texture.png at one texel per pixel.
    frags_d = train_fragments(TEXEL_DENSITY_VIEWS)
    quality = texture_quality(scene.mesh, written, [st["image"] for st in styles], frags_d,
                              cfg.style_size, [st["mask"] for st in styles],
                              stride=cfg.feature_downsample, upscale=cfg.style_upscale)
    groups = heldout_view_groups(scene.mesh.vertices, train, n_views,
                                 texel_magnification=quality["texels_per_pixel"])
    near = np.concatenate([g.nearest_train_deg for g in groups if g.repeats is None])
    out: dict[str, Any] = {"n_views": n_views, "render_size": train.resolution,
                           "heldout_min_angle_deg": float(near.min()),
                           "heldout_max_angle_deg": float(near.max()),
                           "optimized_by": OPTIMIZED_BY, "groups": []}
    accs = []
    region_t = None if region is None else torch.from_numpy(np.repeat(resize_image(
        np.asarray(region, np.float32), shape, nearest=True)[..., None], 3, -1)).to(dev)
    for g in groups:
        frags = render_fragments(scene.mesh, g.views, cache_dir=cache)
        acc = _view_metrics(scene, frags, textures, styles, cfg, extractor, dev, region_t)
        if g.repeats is None:  # the texel group's directions are already the 4x close-ups'
            accs.append(acc)
        entry = {
            "name": g.name, "n": len(g), "distance": g.distance, "fov_deg": g.views.fov,
            "magnification": g.magnification, "roll_deg": [float(r) for r in g.roll_deg],
            "nearest_train_deg": [round(float(a), 2) for a in g.nearest_train_deg],
            "metrics": _summarize(acc, styles, None if g.magnification < MAGNIFIED_FROM else [
                _magnified_deep(*st["scaled"], g.magnification, dev) for st in styles])}
        if g.repeats is not None:
            entry["repeats"] = g.repeats
            if g.magnification < MAGNIFIED_FROM:
                entry["note"] = (f"texture no denser than the renders ({g.magnification:.2f} "
                                 f"texels per pixel < {MAGNIFIED_FROM}): no swd_*_mag")
        out["groups"].append(entry)
    out["heldout"] = _summarize(_merge(accs), styles)
    if train_views > 0:
        frags_t = frags_d if train_views == TEXEL_DENSITY_VIEWS else train_fragments(train_views)
        out["train"] = _summarize(_view_metrics(scene, frags_t, textures, styles, cfg, extractor,
                                                dev, region_t), styles)
    out["texture"] = quality
    # The two sides of the UV seams, one texel in (seams.py), beside the colour-matched start's.
    out["texture"]["seam_rms"] = seam_difference(written, scene.mesh, **scene.sampling)
    if (run_dir / "texture_color_matched.png").is_file():
        out["texture"]["seam_rms_start"] = seam_difference(
            load_image(run_dir / "texture_color_matched.png"), scene.mesh, **scene.sampling)
    out["seconds"] = round(time.perf_counter() - t0, 3)
    info = json.loads(rj.read_text())  # re-read: keep anything written meanwhile
    info["metrics" if region is None else "metrics_region"] = out
    atomic_write_text(rj, json.dumps(info, indent=2, default=str) + "\n")
    return out
