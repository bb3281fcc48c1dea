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

from ..config import Config
from ..memory import release_free_memory, take_peak
from ..precision import vgg_dtype
from ..progress import Callback, Event
from ..render.footprint import scale_gradient, view_weights
from ..render.render import BACKGROUND, TextureRenderer, render_from_fragments, render_supersampled
from ..render.seams import seam_loss
from ..render.variant import choose_variant, torch_device
from ..render.window import ViewParts, Window, full_window, relative_window, subpixel_window
from ..scene.imageio import resize_image
from ..scene.scene import SceneInput
from ..scene.views import Views
from ..style.features import get_extractor
from ..style.style import Style
from .checkpoint import check_resumable, save_checkpoint
from .objectives import jitter_scale, make_objective
from .precompute import ScaleData, prepare
from .pyramid import StepBlur, cosine_lr, make_optimizer, set_lr, smooth_gradient

__all__ = ["Callback", "Event", "Result", "Style", "optimize", "stylize"]

#: Steps between returns of the C heap's free pages to the OS (memory.release_free_memory):
#: untrimmed, the paper preset's RSS grew to 4.4 GiB; a trim costs ~0.1 s of page faults.
TRIM_EVERY = 25


@dataclass
class Result:
    """Outcome of :func:`stylize`: ``texture`` (H, W, 3) float32 in [0, 1] at the finest
    optimized resolution, ``original`` the colour-matched content texture and ``used`` (H, W)
    bool the used texels there; ``history`` one dict per step (scale, iteration, loss terms);
    ``timings`` seconds per phase; ``interrupted`` when ``should_stop`` ended it early."""

    texture: np.ndarray
    original: np.ndarray
    used: np.ndarray
    history: list[dict[str, Any]] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    interrupted: bool = False
    notices: list[str] = field(default_factory=list)
    views: Views | None = None
    #: peak resident memory (MiB) per phase, as ``timings`` (memory.py)
    peak_rss_mib: dict[str, float] = field(default_factory=dict)


def _render(cfg: Config, data: ScaleData, tex: torch.Tensor, view: int, step: int,
            renderer, win: Window | None = None) -> torch.Tensor:
    """The render of ``view`` cropped to ``win`` (default: the whole view): ``(h, w, 3)``."""
    win = win or full_window((data.fragments.resolution,) * 2)
    if cfg.renderer == "mitsuba":
        rgb, cov = renderer.render_mitsuba(tex, view, spp=data.spp, seed=step, window=win)
        return rgb + (1 - cov)[..., None] * BACKGROUND
    frags = data.fragments  # on the CPU: render_from_fragments moves them to tex's device
    if data.subpixel is not None:  # k×k sub-pixel taps per pixel (Config.supersample)
        sub = data.subpixel
        k = sub.resolution // data.fragments.resolution
        sw = subpixel_window(win, k)
        return render_supersampled(tex, sub.uv(view)[sw], sub.mask(view)[sw], k, BACKGROUND,
                                   **data.sampling)
    return render_from_fragments(tex, frags.uv(view)[win], frags.mask(view)[win], BACKGROUND,
                                 **data.sampling)


def view_loss(cfg: Config, data: ScaleData, tex: torch.Tensor, view: int, step: int, renderer,
              objective, windows: dict[int, Window], weights: dict[int, torch.Tensor],
              focus: torch.Tensor | None = None, crop: Window | None = None):
    """One view's (loss, terms): the render of its window (window.py) or of ``crop``, a part
    of the window (``focus`` at its shape; touchup.py), the gradient weighted per pixel
    (``weights``: a per-view cache of the windows'; footprint.py), the objective."""
    win = windows[view]
    part = win if crop is None else crop
    img = _render(cfg, data, tex, view, step, renderer, part)
    if cfg.view_weight_cos > 0:
        if view not in weights:
            weights[view] = view_weights(data.fragments, view, data.tex_shape,
                                         cfg.view_weight_cos)[win].to(tex.device)
        w = weights[view] if crop is None else weights[view][relative_window(crop, win)]
        img = scale_gradient(img, w)
    return objective(img, view, part, jitter_scale(cfg.scale_jitter, cfg.seed, step, view),
                     focus)


def optimize(cfg: Config, scales: list[ScaleData], *, callback: Callback | None = None,
             should_stop: Callable[[], bool] | None = None,
             checkpoint_path: str | Path | None = None, resume: dict | None = None,
             device: str = "cpu", mesh=None, release: bool = False,
             limits: list | None = None, live: tuple[int, Callable] | None = None) -> Result:
    """Multiscale Adam (paper §3.5) over the prepared scales; see the module docstring.

    Args:
        resume: a checkpoint dict (:func:`load_checkpoint`) to continue from.
        should_stop: polled every step; True saves a checkpoint and returns early.
        checkpoint_path: where checkpoints go every ``cfg.checkpoint_every`` steps.
        mesh: the :class:`~sb_mitsuba.scene.mesh.MeshData` (needed for ``renderer="mitsuba"``).
        release: free each finished scale but the last (set it to None in ``scales``).
        limits: a touch-up's :class:`~.touchup.ScaleLimit` per scale: its warm start, views,
            windows and their parts (``parts``), seam pairs and the texels that may move.
        live: ``(N, fn)``: ``fn(scale, texture (H, W, 3) float32)`` every N steps.
    """
    history: list[dict[str, Any]] = list(resume["history"]) if resume else []
    timings: dict[str, float] = {}
    memory: dict[str, float] = {}
    take_peak()
    rng = np.random.default_rng(cfg.seed)
    tex_np = scales[0].original
    start_scale, start_it = 0, 0
    if resume is not None:
        start_scale, start_it = int(resume["scale"]), int(resume["iteration"])
        rng.bit_generator.state = resume["rng"]
    interrupted, tex = False, None
    for s in range(start_scale, len(scales)):
        data, lim, t0 = scales[s], limits[s] if limits else None, time.perf_counter()
        phase = f"scale {s + 1}/{len(scales)}"
        if resume is not None and s == start_scale:
            tex = resume["texture"].to(device).clone().requires_grad_(True)
        else:
            if lim is not None:  # the previous result, and the coarser scale's where it moves
                init = lim.start(resize_image(tex_np, data.tex_shape) if s else None, cfg.beta)
            elif s == 0:
                init = data.original
            else:
                # Upsample the previous scale and blend with the colour-matched original (β).
                up = resize_image(tex_np, data.tex_shape)
                init = (1 - cfg.beta) * up + cfg.beta * data.original
                init = np.where(data.used[..., None], init, data.original)
            tex = torch.tensor(np.asarray(init, np.float32), device=device, requires_grad=True)
            start_it = 0
        opt = make_optimizer(cfg.optimizer, tex, cfg.lr)
        parts = lim.parts if lim is not None else ViewParts.build(  # the crops the loss needs
            data.fragments.mask, len(data.views), cfg.view_crop, cfg.feature_downsample)
        windows = parts.windows
        seen = np.flatnonzero(data.fragments.mask_bits.any(1))  # views occluders hide: none
        seen = None if len(seen) == len(data.views) else seen
        keep = torch.from_numpy(lim.start(None, cfg.beta)).to(device) if lim else None
        weights: dict[int, torch.Tensor] = {}
        seams, share = (lim.seams, lim.seam_share) if lim is not None else (data.seams, 1.0)
        if resume is not None and s == start_scale:
            opt.load_state_dict(resume["optimizer"])
        renderer = None
        if cfg.renderer == "mitsuba":
            if mesh is None:
                raise ValueError("renderer='mitsuba' needs the mesh")
            renderer = TextureRenderer(mesh, data.views, data.original, **data.sampling)
        extractor = get_extractor(device, cfg.feature_downsample,
                                  vgg_dtype(cfg.vgg_precision, device))  # cached: one per run
        objective = make_objective(cfg, data, extractor, device)
        used = torch.from_numpy(np.asarray(data.used, np.float32)[..., None]).to(device)
        blur = StepBlur.plan(data.step_sigma, data.used, device, step_mask=data.step_mask,
                             sigma_map=data.sigma_map, confidence=data.confidence,
                             gain=data.step_gain)
        if blur is not None and lim is not None:  # a touch-up blurs its region's box only
            blur = blur.crop(lim.box(blur.reach()))
        # The last good state, restored when a step goes non-finite. ``state_dict()`` holds
        # references to the live Adam moments, so the snapshot must be a deep copy.
        good = tex.detach().clone()
        good_opt = copy.deepcopy(opt.state_dict())
        good_len = len(history)
        for it in range(start_it, cfg.iterations):
            if should_stop is not None and should_stop():
                interrupted = True
                if checkpoint_path is not None:
                    save_checkpoint(checkpoint_path, s, it, tex, opt, rng, history, cfg)
                break
            views = (lim.draw(rng, cfg.views_per_iter) if lim is not None else
                     rng.choice(len(data.views), size=cfg.views_per_iter, replace=False)
                     if seen is None else
                     rng.choice(seen, size=min(cfg.views_per_iter, len(seen)), replace=False))
            opt.zero_grad(set_to_none=True)
            set_lr(opt, cosine_lr(cfg.lr, cfg.lr_end, it, cfg.iterations))
            terms_sum: dict[str, float] = {}
            finite = True
            for v in map(int, views):
                crop, focus = parts.window(v, rng)
                loss, terms = view_loss(cfg, data, tex, v, it + 1000 * s, renderer, objective,
                                        windows, weights, focus, crop)
                if not torch.isfinite(loss):
                    finite = False
                    break
                # One backward per view: the Mitsuba path requires it (render.py).
                (loss / len(views)).backward()
                for k, val in terms.items():
                    terms_sum[k] = terms_sum.get(k, 0.0) + val / len(views)
            if finite and seams is not None:  # the UV seams' two sides (seams.py)
                seam = cfg.seam_weight * share * seam_loss(tex, *seams, **data.sampling)
                seam.backward()
                terms_sum["seam"] = float(seam.detach())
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
            if cfg.grad_sigma > 0 and tex.grad is not None:
                # blurred, but kept off the texels no view sees (they stay the original's)
                tex.grad = smooth_gradient(tex.grad, cfg.grad_sigma) * used
            before = tex.detach().clone() if blur is not None else None
            opt.step()
            if before is not None:  # the step blurred, after Adam's per-texel scaling
                blur(tex, before)
            with torch.no_grad():
                tex.clamp_(0.0, 1.0)
            if lim is not None:  # the texels outside a touch-up's region do not move
                lim.keep(tex, keep)
            if live is not None and (it + 1) % live[0] == 0:
                live[1](s, tex.detach().cpu().numpy())
            history.append({"scale": s, "iteration": it, **terms_sum})
            if (it + 1) % cfg.checkpoint_every == 0:
                good = tex.detach().clone()
                good_opt = copy.deepcopy(opt.state_dict())
                good_len = len(history)
            if (it + 1) % TRIM_EVERY == 0:
                release_free_memory()
            if callback is not None:
                callback(Event(phase, it + 1, cfg.iterations, loss=terms_sum))
            if checkpoint_path is not None and (it + 1) % cfg.checkpoint_every == 0:
                save_checkpoint(checkpoint_path, s, it + 1, tex, opt, rng, history, cfg)
        timings[phase] = time.perf_counter() - t0
        for d in data.dictionaries:  # this scale's search keys are not needed again
            d.drop_search_cache()
        tex_np = tex.detach().cpu().numpy()
        if interrupted:
            memory[phase] = take_peak()
            break
        if release and s < len(scales) - 1:
            scales[s] = data = objective = renderer = None
            weights.clear()
        memory[phase] = take_peak()
        resume = None
    last = scales[-1] if not interrupted else scales[s]
    return Result(np.asarray(tex_np, np.float32), last.original, last.used, history, timings,
                  interrupted, views=last.views, peak_rss_mib=memory)


def stylize(scene: SceneInput, styles: list[Style], config: Config | None = None, *,
            callback: Callback | None = None, cache_dir: str | Path | None = None,
            should_stop: Callable[[], bool] | None = None,
            checkpoint_path: str | Path | None = None, resume: dict | None = None,
            live: tuple[int, Callable] | None = None, device: str | None = None) -> Result:
    """Stylize a scene's texture (Python API; the CLI's ``run`` calls this).

    Args:
        scene: from :func:`sb_mitsuba.scene.scene.load_scene`.
        styles: one or more :class:`Style`; several need ``scene.style_mask``.
        config: parameters (default: the paper's, :class:`~sb_mitsuba.config.Config`).
        callback: receives :class:`Event` progress reports.
        cache_dir: on-disk cache of fragments, contour fields and style dictionaries.
        should_stop, checkpoint_path, resume, live: see :func:`optimize`.

    Returns :class:`Result` with the texture at the finest optimized resolution.
    """
    cfg = (config or Config()).validate()
    choose_variant()
    dev = device or torch_device()
    torch.manual_seed(cfg.seed)
    t0 = time.perf_counter()
    memory: dict[str, float] = {}
    scales, timings, notices = prepare(scene, styles, cfg, cache_dir=cache_dir,
                                       callback=callback, device=dev, memory=memory)
    timings["precompute"] = time.perf_counter() - t0
    if resume is not None:
        check_resumable(resume, cfg)
    result = optimize(cfg, scales, callback=callback, should_stop=should_stop,
                      checkpoint_path=checkpoint_path, resume=resume, device=dev,
                      mesh=scene.mesh, release=True, live=live)
    result.timings = {**timings, **result.timings}
    result.peak_rss_mib = {**memory, **result.peak_rss_mib}
    result.notices = notices + result.notices
    if not math.isfinite(float(np.sum(result.texture))):
        raise RuntimeError("optimization produced a non-finite texture")
    return result
