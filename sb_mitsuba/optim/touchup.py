"""The brush: re-stylize only the texels a guidance edit changed, warm-started from a finished
result (``stylebrush touchup``).

1. **Region** (:func:`guide_change`): the texels whose texture-space contour field
   (``guidance.texture_contour_field``, the same ETF radius and iterations as the run) turned by
   more than the angle-set width τ, or where one guide has lines and the other none — moving a
   line changes the field up to halfway to its neighbours, and the field's difference says how
   far. Or a painted ``--region`` mask. The region is grown by the loss's reach on the surface
   (:data:`~sb_mitsuba.render.window.RECEPTIVE_RADIUS` rendered pixels, in texels at the views'
   median density), then by a blend band of ``touchup_band`` × that reach (:func:`plan_region`).
2. **Only those texels move**: a touch-up runs the finest ``touchup_scales`` scales of the
   run's pyramid (default 1: the finest alone, with more steps, was better aligned at the same
   cost than both scales, config.py). Every scale starts from the previous result resized to
   it, except the texels whose guide changed, which start from the colour-matched original as
   in a full run (their old strokes otherwise held: see :data:`MAX_VIEWS`), mixed into the
   previous result across :data:`FRESH_RAMP` × the reach around them; a coarser scale's
   result is blended in with β as a full run does. After each Adam step every texel outside
   region + band is put back (:class:`ScaleLimit`), so nothing outside them can drift.
3. **Compute only where the region is**: only the ``MAX_VIEWS`` views that see the region
   most are drawn (a view with under ``MIN_VIEW_SHARE`` of the best one's region pixels never),
   their contour sets alone are computed for the new guide (in their windows), each view's
   window is the box of its region pixels plus the loss's reach (a window wider or taller than
   ``touchup_crop`` is drawn as one ``touchup_crop``-sided part of it per draw, centred on a
   random pixel that sees a changed texel: ``ScaleLimit.parts``, a ``window.ViewParts``), only
   the cells within that reach of a region pixel have a style term (the others have no gradient
   on the region), the seam term keeps the pairs that can reach a region texel, and each scale runs
   ``touchup_steps`` × ``iterations`` steps.
4. The caller composes the output (:func:`compose`): the new texture inside the region, blended
   across the band (a smooth ramp of the distance), the previous texture — bit for bit —
   outside.

Owns the region, the per-scale limits and :func:`touchup`; it must not read run folders or write
outputs (the CLI does).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt, maximum_filter

from ..config import Config
from ..errors import InputError
from ..guidance.guidance import LINE_THRESHOLD, texture_contour_field
from ..progress import Callback
from ..render.footprint import scale_sizes, texels_per_pixel
from ..render.fragments import render_fragments
from ..render.render import sample_nearest
from ..render.variant import choose_variant, torch_device
from ..render.window import (
    RECEPTIVE_RADIUS,
    ViewParts,
    Window,
    alignment,
    foreground_window,
)
from ..scene.charts import chart_texels
from ..scene.imageio import resize_image
from ..scene.scene import SceneInput
from ..scene.views import make_views
from ..style.style import Style
from .optimize import Result, optimize
from .precompute import ScaleData, prepare

#: The contour fields compared for the region are computed at most this many texels on a side
#: (texture_contour_field's min-filter reduction): the region is grown by the loss's reach,
#: tens of texels, anyway; at 1024 the two fields took ~8 s on 2 cores, at 256 a 16th.
REGION_FIELD_SIZE = 256
#: A view whose region pixels are fewer than this share of the best view's is not drawn.
MIN_VIEW_SHARE = 0.1
#: At most this many views are drawn (those with the most region pixels). With the 16 that saw
#: it most, the strokes of a repainted square turned too little: held-out alignment 36° against
#: a full rerun's 18° (64: 18°, with the fresh start below; benchmarks/touchup.py).
MAX_VIEWS = 64
#: A region covering at least this share of the chart is a full run, not a touch-up.
FULL_RUN_SHARE = 0.9
#: The start mixes from the colour-matched original (changed texels) to the previous result
#: across this share of the loss's reach: the hard switch left a step at the changed texels'
#: edge where few views look; over 8 seeds on a 21 % region alignment moved by 0.15°.
FRESH_RAMP = 0.25


class NothingToDo(InputError):
    """The touch-up's region is empty: nothing to do (the CLI says so and exits 0)."""


def guide_change(old: np.ndarray, new: np.ndarray, cfg: Config) -> np.ndarray:
    """(H, W) bool: where the contour field of guide ``new`` differs from ``old``'s by more
    than τ, or where only one of them has a line. ``old``, ``new``: (H, W) float grey in
    [0, 1] at the same shape (dark lines)."""
    if old.shape != new.shape:
        raise InputError(f"the new guide is {new.shape[1]}x{new.shape[0]}, the run's was "
                         f"{old.shape[1]}x{old.shape[0]}; expected the same size")
    lines = (old < LINE_THRESHOLD) != (new < LINE_THRESHOLD)
    fa, fb = (texture_contour_field(g, cfg.contour_etf_radius, cfg.contour_etf_iterations,
                                    max_size=REGION_FIELD_SIZE) for g in (old, new))
    if fa is None or fb is None:
        turned = np.full(old.shape, (fa is None) != (fb is None))
    else:
        d = torch.remainder(fa - fb, math.pi)
        d = torch.minimum(d, math.pi - d).numpy() > math.radians(cfg.tau)
        turned = resize_image(d, old.shape, nearest=True) if d.shape != old.shape else d
    return lines | turned


@dataclass
class Region:
    """A touch-up's region at the output texture's resolution ``(H, W)``.

    changed: bool, the texels whose guidance changed (or the painted mask). weight: float32
    in [0, 1]: 1 on ``changed`` grown by the loss's reach, falling to 0 across the band; 0
    elsewhere. ``optimized`` = weight > 0. ``share``: optimized chart texels / chart texels.
    """

    changed: np.ndarray
    weight: np.ndarray
    share: float
    reach: float  # texels (output resolution)

    @property
    def optimized(self) -> np.ndarray:
        return self.weight > 0


def falloff(mask: np.ndarray, reach: float, width: float) -> np.ndarray:
    """(H, W) float32 in [0, 1]: 1 within ``reach`` texels of ``mask`` ((H, W) bool, not
    empty), falling to 0 across ``width`` texels more as a cosine (smooth at both ends)."""
    w = np.clip(1.0 - (distance_transform_edt(~mask) - reach) / width, 0.0, 1.0)
    return (0.5 - 0.5 * np.cos(np.pi * w)).astype(np.float32)


def plan_region(changed: np.ndarray, chart: np.ndarray, reach: float, band: float) -> Region:
    """:class:`Region` of ``changed`` (H, W) bool, grown by ``reach`` texels and blended across
    ``band`` × reach more; ``chart`` (H, W) bool: the texels inside the UV triangles."""
    if not changed.any():
        return Region(changed, np.zeros(changed.shape, np.float32), 0.0, reach)
    w = falloff(changed, reach, max(1.0, band * reach))
    share = float((w > 0)[chart].mean()) if chart.any() else 0.0
    return Region(changed, w, share, reach)


#: :func:`region_views`' answer: the views drawn and, per view, its window, focus and centres.
Picked = tuple[np.ndarray, dict[int, Window], dict[int, torch.Tensor], dict[int, torch.Tensor]]


def region_views(frags, movable: torch.Tensor, changed: torch.Tensor, downsample: int,
                 wrap_mode: str) -> Picked:
    """The views of ``frags`` that see the ``movable`` texels ((H, W) bool at a scale's
    texture shape) most — at most ``MAX_VIEWS``, each with at least ``MIN_VIEW_SHARE`` of the
    best view's region pixels, sorted — each one's window (the box of its region pixels plus
    the loss's reach), its focus: the window's (h, w) bool pixels within the loss's reach
    of a region pixel, the only cells whose style term has a gradient on the region, and its
    centres: the focus pixels that see a ``changed`` texel ((H, W) bool, inside ``movable``)."""
    counts, hits = [], {}
    for v in range(len(frags)):
        m = frags.mask(v)
        hit = sample_nearest(movable.to(torch.int64), frags.uv(v), m, fill=0,
                             wrap_mode=wrap_mode).bool() & m
        counts.append(int(hit.sum()))
        if counts[-1]:
            hits[v] = hit
    counts = np.asarray(counts)
    best = counts.max() if len(counts) else 0
    order = np.argsort(-counts, kind="stable")[:MAX_VIEWS]
    views = np.sort(order[counts[order] >= max(1, MIN_VIEW_SHARE * best)])
    windows, focus, centres = {}, {}, {}
    for v in map(int, views):  # only the views drawn: the distance transforms cost
        windows[v] = ys, xs = foreground_window(hits[v], downsample)
        # every region pixel lies in the window, so the distances inside it are the view's
        near = distance_transform_edt(~hits[v][ys, xs].numpy()) <= RECEPTIVE_RADIUS
        focus[v] = torch.from_numpy(near)
        seen = sample_nearest(changed.to(torch.int64), frags.uv(v), frags.mask(v), fill=0,
                              wrap_mode=wrap_mode).bool()
        centres[v] = focus[v] & seen[ys, xs]
    return views, windows, focus, centres


def movable_texels(region: Region, shape: tuple[int, int]) -> torch.Tensor:
    """(H, W) bool: the texels of a scale's texture ``shape`` that a touch-up may move."""
    return torch.from_numpy(resize_image(region.weight, shape) > 0)


def changed_texels(region: Region, shape: tuple[int, int]) -> torch.Tensor:
    """(H, W) bool: the texels of a scale's texture ``shape`` whose guide changed."""
    return torch.from_numpy(resize_image(region.changed.astype(np.float32), shape) > 0)


def fresh_weight(changed: np.ndarray, ramp: float) -> np.ndarray:
    """(H, W) float32 in [0, 1]: 1 on the ``changed`` texels ((H, W) bool), falling smoothly
    to 0 at ``ramp`` texels from them (a hard 0/1 for ``ramp`` <= 0): how much of a touch-up's
    start is the colour-matched original rather than the previous result."""
    if ramp <= 0 or not changed.any():
        return changed.astype(np.float32)
    return falloff(changed, 0.0, ramp)


class ScaleLimit:
    """One scale of a touch-up: the views to draw, their windows, the warm start and the texels
    that may move (``optimize``'s ``limits``)."""

    def __init__(self, data: ScaleData, region: Region, previous: np.ndarray,
                 picked: Picked, crop: int = 0, grid: int = 4) -> None:
        self.movable = movable_texels(region, data.tex_shape)[..., None]
        self.previous = resize_image(previous, data.tex_shape).astype(np.float32)
        self.views, self.windows, self.focus, centres = picked
        # The parts' centres, only where windows are cut: the pixels that see a changed texel
        # (a view that sees none: its focus pixels). Those texels start afresh (below) and have
        # the most to learn; centred on any focus pixel, parts on a 21 % region were 3.6° less
        # aligned than a full rerun over 8 seeds, centred on them 1.0°
        # (docs/notes/2026-12-25-part-centres.md).
        points = {v: torch.nonzero(centres[v] if centres[v].any() else f).numpy()
                  for v, f in self.focus.items() if crop > 0 and max(f.shape) > crop}
        self.parts = ViewParts(self.windows, points, crop, grid, self.focus)
        # Where the guide changed, the previous strokes run the old way and the warm start held
        # them (29° against 18° with all views): those texels start from the colour-matched
        # original, as a full run does; the rest of the region from the previous result,
        # mixed across FRESH_RAMP × the reach outside them (a hard switch stayed as a step
        # where few views look; docs/notes/2026-12-25-part-centres.md).
        self.fresh = fresh_weight(changed_texels(region, data.tex_shape).numpy(),
                                  FRESH_RAMP * region.reach * data.tex_shape[0]
                                  / region.changed.shape[0])[..., None] * self.movable.numpy()
        self.original = np.asarray(data.original, np.float32)
        # The seam term's pairs that can move a region texel (a bilinear lookup's taps lie
        # within a texel of its nearest one) and their share of all pairs: the term is a mean,
        # so share × the mean over these pairs has the whole term's gradient on the region.
        self.seams, self.seam_share = data.seams, 1.0
        if data.seams is not None:
            near = torch.from_numpy(maximum_filter(self.movable[..., 0].numpy(), size=3,
                                                   mode="wrap"))
            every = torch.ones(len(data.seams[0]), dtype=torch.bool)
            hit = [sample_nearest(near, uv, every, fill=0, wrap_mode=data.sampling["wrap_mode"])
                   for uv in data.seams]  # the texel nearest each end of a pair
            hit = hit[0] | hit[1]
            self.seams = (data.seams[0][hit], data.seams[1][hit])
            self.seam_share = float(hit.float().mean())

    def start(self, up: np.ndarray | None, beta: float) -> np.ndarray:
        """The start: the previous result (the colour-matched original where the guide
        changed, mixed across the ramp of :func:`fresh_weight`), blended where the region is
        with the coarser scale's result ``up`` (at this scale's shape) as a full run blends:
        (1 − β)·up + β·start."""
        base = self.fresh * self.original + (1 - self.fresh) * self.previous
        if up is None:
            return base.astype(np.float32)
        blend = (1 - beta) * up + beta * base
        return np.where(self.movable.numpy(), blend, self.previous).astype(np.float32)

    def box(self, margin: int) -> tuple[slice, slice]:
        """(rows, cols): the bounding box of the texels that may move, grown by ``margin``
        texels, inside the texture."""
        m = self.movable[..., 0].numpy()
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        if len(rows) == 0:
            return slice(0, 0), slice(0, 0)
        h, w = m.shape
        return (slice(max(0, rows[0] - margin), min(h, rows[-1] + 1 + margin)),
                slice(max(0, cols[0] - margin), min(w, cols[-1] + 1 + margin)))

    def draw(self, rng: np.random.Generator, k: int) -> np.ndarray:
        return rng.choice(self.views, size=min(k, len(self.views)), replace=False)

    def keep(self, tex: torch.Tensor, start: torch.Tensor) -> None:
        """Put every texel outside the region back to the start."""
        with torch.no_grad():
            tex.copy_(torch.where(self.movable.to(tex.device), tex, start))


def compose(previous: np.ndarray, new: np.ndarray, region: Region) -> np.ndarray:
    """The touch-up's texture: ``new`` (H, W, 3) inside the region, blended across the band,
    and ``previous`` (H, W, 3) unchanged (the same values) wherever the weight is 0."""
    w = region.weight[..., None]
    mixed = w * new + (1 - w) * previous
    return np.where(w > 0, mixed, previous).astype(np.float32)


@dataclass
class TouchupResult:
    """Outcome of :func:`touchup`: the optimization's :class:`Result` (at the finest optimized
    resolution; compose it at the output's with :func:`compose`) and the :class:`Region`."""

    result: Result
    region: Region
    views: list[int]


def touchup(scene: SceneInput, styles: list[Style], previous: np.ndarray,
            config: Config | None = None, *, old_guide: np.ndarray | None = None,
            region: np.ndarray | None = None, callback: Callback | None = None,
            cache_dir: str | Path | None = None,
            should_stop: Callable[[], bool] | None = None,
            checkpoint_path: str | Path | None = None, resume: dict | None = None,
            live: tuple[int, Callable[[int, np.ndarray], None]] | None = None,
            device: str | None = None) -> TouchupResult:
    """Re-stylize the texels of ``scene`` (with its new guide) that the guide edit changed.

    Args:
        previous: the finished result, (H, W, 3) float32 in [0, 1] at the texture's shape.
        old_guide: the guide the previous result was made with ((H, W) float), to find the
            region; or ``region``: (H, W) bool texels to redo (restricts the guide's change to
            it when both are given).
        live: ``(N, fn)``: ``fn(scale, texture, region)`` every N steps (see
            :func:`~sb_mitsuba.optim.optimize.optimize`; compose with :func:`compose`).
        Others as :func:`~sb_mitsuba.optim.optimize.stylize`.

    Raises:
        InputError: neither a region nor an old guide, shapes that differ from the texture's,
            an empty region (``InputError.nothing_to_do``) or one that is a full run.
    """
    cfg = (config or Config()).validate()
    shape = scene.texture.shape[:2]
    if previous.shape[:2] != shape:
        raise InputError(f"the previous texture is {previous.shape[1]}x{previous.shape[0]}, "
                         f"the scene's {shape[1]}x{shape[0]}; expected the run's texture.png")
    changed = None
    if old_guide is not None and scene.guide is not None:
        changed = guide_change(old_guide, scene.guide, cfg)
    if region is not None:
        if region.shape != shape:
            region = resize_image(region, shape, nearest=True)
        changed = region if changed is None else changed & region
    if changed is None:
        raise InputError("a touch-up needs the run's guide and the new one, or --region MASK")
    chart = chart_texels(scene.mesh, shape)
    changed = changed & chart
    if not changed.any():
        raise NothingToDo("the new guide changes no texel's contour field by more than "
                          f"tau = {cfg.tau:g} degrees: nothing to do")
    choose_variant()
    dev = device or torch_device()
    torch.manual_seed(cfg.seed)
    t0 = time.perf_counter()
    # The region's reach: the loss's receptive field at the finest scale's texel density.
    views = make_views(scene.mesh.vertices, cfg.n_views, cfg.render_size)
    res, _ = scale_sizes(views.resolution, shape, 1.0, cfg.texture_size)
    fine = render_fragments(scene.mesh, views.with_resolution(res), cache_dir=cache_dir)
    plan = plan_region(changed, chart, RECEPTIVE_RADIUS * texels_per_pixel(fine, shape),
                       cfg.touchup_band)
    if plan.share >= FULL_RUN_SHARE:
        raise InputError(f"the change reaches {plan.share:.0%} of the chart: that is a full "
                         "run; run `stylebrush run` with the new guide instead")
    picked: dict[int, Picked] = {}

    def only_views(s: int, frags, tex_shape: tuple[int, int]) -> dict[int, Window]:
        picked[s] = region_views(frags, movable_texels(plan, tex_shape),
                                 changed_texels(plan, tex_shape), cfg.feature_downsample,
                                 scene.wrap_mode)
        return picked[s][1]

    # The finest touchup_scales scales of the run's pyramid (config.py says why).
    run_cfg = dataclasses.replace(cfg, scales=min(cfg.scales, cfg.touchup_scales),
                                  iterations=max(1, round(cfg.iterations * cfg.touchup_steps)))
    scales, timings, notices = prepare(scene, styles, run_cfg, cache_dir=cache_dir,
                                       callback=callback, device=dev, only_views=only_views)
    limits = [ScaleLimit(d, plan, previous, picked[s], cfg.touchup_crop,
                         alignment(cfg.feature_downsample))
              for s, d in enumerate(scales)]
    timings["precompute"] = time.perf_counter() - t0
    result = optimize(run_cfg, scales, callback=callback, should_stop=should_stop,
                      checkpoint_path=checkpoint_path, resume=resume, device=dev,
                      mesh=scene.mesh, release=True, limits=limits,
                      live=live and (live[0], lambda s, t: live[1](s, t, plan)))
    result.timings = {**timings, **result.timings}
    result.notices = notices + result.notices
    return TouchupResult(result, plan, [int(v) for v in limits[-1].views])
