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


def random_texture(shape: tuple[int, int], seed: int) -> np.ndarray:
    """Uniform noise in [0, 1] (the paper's "random initial texture" ablation)."""
    g = np.random.default_rng(seed)
    return g.random((*shape, 3), dtype=np.float32)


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


def _contour_sets(scene: SceneInput, frags: Fragments, cfg: Config, cache_dir: Path | None,
                  progress: Callable[[int, int], None] | None) -> torch.Tensor:
    """(V, R, R) int8 angle sets of the guidance rendered from every view (−1 = none)."""
    import hashlib

    from .guidance import contour_fields
    from .render import sample_texture

    v, r = len(frags), frags.resolution
    if scene.guide is None or cfg.method == "nnfm":
        return torch.where(frags.masks(), 0, -1).to(torch.int8)
    path = None
    if cache_dir is not None:
        h = hashlib.sha256()
        h.update(frags.uv_q.tobytes()[:: 97])  # strided: the fragments' own key covers them
        h.update(frags.mask_bits.tobytes())
        h.update(np.ascontiguousarray(scene.guide).tobytes())
        h.update(f"{cfg.contour_etf_radius}/{cfg.contour_etf_iterations}/{cfg.tau}".encode())
        path = cache_dir / f"contours-{h.hexdigest()[:24]}.npy"
        if path.exists():
            try:
                sets = np.load(path, allow_pickle=False)
                if sets.shape == (v, r, r):
                    if progress:
                        progress(v, v)
                    return torch.from_numpy(sets)
            except (OSError, ValueError):
                pass
    guide = torch.from_numpy(np.asarray(scene.guide, np.float32))[..., None]
    guides = torch.zeros(v, r, r)
    for i in range(v):
        guides[i] = sample_texture(guide, frags.uv(i))[..., 0]
    masks = frags.masks()
    guides = torch.where(masks, guides, torch.ones(()))
    _, sets = contour_fields(guides, masks, radius=cfg.contour_etf_radius,
                             iterations=cfg.contour_etf_iterations, tau_deg=cfg.tau,
                             progress=progress)
    sets = torch.as_tensor(sets).to(torch.int8)
    if path is not None:
        from .imageio import atomic_path

        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.save(fh, sets.numpy())
    return sets


def prepare(scene: SceneInput, styles: list[Style], cfg: Config, *,
            cache_dir: str | Path | None = None, callback: Callback | None = None,
            device: str = "cpu") -> tuple[list[ScaleData], dict[str, float], list[str]]:
    """Precompute every scale: views, fragments, contour sets, dictionaries, colour matching."""
    from .color import match_colors, match_colors_regions
    from .dictionary import build_or_load
    from .features import get_extractor

    cache = Path(cache_dir) if cache_dir is not None else None
    timings: dict[str, float] = {}
    notices: list[str] = []

    def report(phase):
        if callback is None:
            return None
        return lambda done, total: callback(Event(phase, done, total))

    if not styles:
        raise InputError("no style image given; pass at least one --style")
    multi = len(styles) > 1
    if multi and scene.style_mask is None:
        raise InputError(f"{len(styles)} styles need a style-mask texture saying which goes "
                         "where; pass --style-mask-texture M.png (one flat colour per style)")
    if not multi and scene.style_mask is not None:
        notices.append("a style-mask texture was given but only one style: the mask is unused")
    if cfg.method == "stylebrush" and scene.guide is None:
        raise InputError("method stylebrush needs a guidance texture (--guide G.png, or a bitmap "
                         "with id 'guide' in the scene); use --method nnfm for undirected style")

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
        dicts = []
        for k, st in enumerate(styles):
            img = st.image
            shape = scaled_size(img.shape[:2], min(max(img.shape[:2]),
                                                   max(16, int(round(cfg.style_size * f)))))
            img_s = resize_image(img, shape)
            mask_s = (resize_image(st.mask.astype(np.float32), shape) > 0.5
                      if st.mask is not None else None)
            d = build_or_load(img_s, mask_s, cache_dir=cache or Path(".cache/sb_mitsuba"),
                              tau=tau, etf_radius=cfg.style_etf_radius,
                              etf_iterations=cfg.style_etf_iterations, extractor=extractor,
                              progress=report(f"dictionary {k + 1}/{len(styles)}{tag}"),
                              max_bytes=MAX_DICTIONARY_BYTES)
            dicts.append(d)
        timings[f"dictionary{tag}"] = time.perf_counter() - t0

        # Colour matching on the used texels (paper §3.4), per style region if several.
        t0 = time.perf_counter()
        used = frags.used_texels(*tex_shape)
        content = resize_image(scene.texture, tex_shape)
        if cfg.init == "random":
            content = random_texture(tex_shape, cfg.seed)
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
                             np.asarray(content, np.float32), used))
    return out, timings, notices


# ------------------------------------------------------------------------------------------
# The optimization
# ------------------------------------------------------------------------------------------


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
            if data.regions is not None:
                style = multi_style_nnfm_loss(fr, sr, reg[keep], data.dictionaries)
            else:
                style = nnfm_loss(fr, sr, data.dictionaries[0])
        tv = tv_loss(x[0], mask)
        terms["style"] = float(style.detach())
        terms["tv"] = float(tv.detach())
        loss = style + cfg.tv_weight * tv
        terms["total"] = float(loss.detach())
        return loss, terms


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
        opt = torch.optim.Adam([tex], lr=cfg.lr)
        if resume is not None and s == start_scale:
            opt.load_state_dict(resume["optimizer"])
        renderer = None
        if cfg.renderer == "mitsuba":
            from .render import TextureRenderer

            if mesh is None:
                raise ValueError("renderer='mitsuba' needs the mesh")
            renderer = TextureRenderer(mesh, data.views, data.original)
        objective = Objective(cfg, data, device)
        good = tex.detach().clone()
        good_opt = opt.state_dict()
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
                opt.load_state_dict(good_opt)
                if callback is not None:
                    callback(Event(phase, it + 1, cfg.iterations,
                                   message=f"non-finite loss at step {it + 1}: restored the "
                                           "last good state and skipped the step"))
                continue
            opt.step()
            with torch.no_grad():
                tex.clamp_(0.0, 1.0)
            if (it + 1) % cfg.checkpoint_every == 0:
                good = tex.detach().clone()
                good_opt = opt.state_dict()
            history.append({"scale": s, "iteration": it, **terms_sum})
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
