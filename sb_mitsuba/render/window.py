"""The window of a view that the loss needs: the object's bounding box plus VGG's reach.

On the bundled meshes the object covers only ~25 % of a Fibonacci view, and the VGG forward
and backward passes cost per pixel, background or not. The loss only reads feature cells that
lie wholly on the object (features.feature_grid_mask), and such a cell depends on the pixels
within :data:`RECEPTIVE_RADIUS` of it. So the render is cropped to the foreground's bounding
box grown by that radius, with the window's corner on the feature grid and on VGG's 2×2 pooling
grid (multiples of :func:`alignment`): every foreground cell then sees exactly the pixels, the
pooling cells and the resize taps it saw in the full render, and the loss, its value and its
gradient are those of the full render up to float rounding (tests/test_window.py).

Owns the crop arithmetic; it must not render or compute features.
"""

from __future__ import annotations

import math

import torch

#: Pixels around a feature cell that its hypercolumn reads: relu3_3's receptive field is
#: 40 px (±20 around the cell), relu2_2's 14 px plus the ×2 antialiased resize (±4) — ±20 in
#: all, rounded up to 24 for the margin.
RECEPTIVE_RADIUS = 24
#: VGG's two 2×2 max pools: a window must start on a multiple of 4 to keep their grid.
POOL_GRID = 4
#: Window sides are rounded up to multiples of this many pixels: every distinct input shape
#: makes oneDNN create (JIT-compile) and cache new convolution primitives, and makes glibc's
#: heap fragment; with exact boxes the 250 views of the paper preset gave ~250 shapes, and the
#: process grew to 8.5 GiB (benchmarks/paper_run_log_1_exact_windows.txt).
SIZE_BUCKET = 64

Window = tuple[slice, slice]


def alignment(downsample: int) -> int:
    """The grid a window's corner and size snap to: the feature grid and the pooling grid."""
    return math.lcm(POOL_GRID, int(downsample))


def full_window(shape: tuple[int, int]) -> Window:
    """The whole ``(H, W)`` image."""
    return slice(0, shape[0]), slice(0, shape[1])


def foreground_window(mask: torch.Tensor, downsample: int,
                      margin: int = RECEPTIVE_RADIUS) -> Window:
    """Rows and columns ``(ys, xs)`` of the crop of a view that the loss needs.

    mask: ``(H, W)`` bool coverage. The bounding box of the True pixels, grown by ``margin``,
    snapped outward to :func:`alignment` (``downsample`` d) and grown to a multiple of
    :data:`SIZE_BUCKET` (towards the far side, or the near one at the image's edge), inside
    the image. When H
    or W is not a multiple of the alignment the feature grid and the pooling floors of a crop
    would differ from the full image's, so the full image is returned; likewise for an empty
    mask.
    """
    h, w = mask.shape[-2:]
    a = alignment(downsample)
    if h % a or w % a or not bool(mask.any()):
        return full_window((h, w))
    rows = torch.nonzero(mask.any(1)).flatten()
    cols = torch.nonzero(mask.any(0)).flatten()

    bucket = max(a, SIZE_BUCKET // a * a)

    def span(lo: int, hi: int, n: int) -> slice:
        lo = max(0, (lo - margin) // a * a)
        hi = min(n, -(-(hi + 1 + margin) // a) * a)
        size = min(n, -(-(hi - lo) // bucket) * bucket)  # grown to the bucket, in the image
        hi = min(n, lo + size)
        return slice(hi - size, hi)

    return span(int(rows[0]), int(rows[-1]), h), span(int(cols[0]), int(cols[-1]), w)


def subpixel_window(win: Window, k: int) -> Window:
    """The same crop on a k·R film (k×k sub-pixels per pixel): ``(ys, xs)`` times ``k``."""
    ys, xs = win
    return slice(ys.start * k, ys.stop * k), slice(xs.start * k, xs.stop * k)


def window_part(focus: torch.Tensor, centre, side: int, grid: int) -> tuple[Window, torch.Tensor]:
    """The part of a view's window drawn in one step: at most ``side`` pixels a side (a
    multiple of ``grid``), its corner on the ``grid``, centred on pixel ``centre`` (y, x) where
    the window allows. ``focus``: the window's (h, w) bool cells with a style term. Returns the
    part's slices in the window and its focus: ``focus`` less the cells within VGG's reach
    (:data:`RECEPTIVE_RADIUS`) of a side of the part that cuts the window, which would read
    the part's border instead of the render. A pixel is in the focus of the part centred on
    it (a part's half side is over the reach)."""
    keep, spans, side = focus.clone(), [], side // grid * grid
    for axis, (c, n) in enumerate(zip(centre, focus.shape, strict=True)):
        size = min(side, n)
        lo = min(max(int(c) - size // 2, 0), n - size) // grid * grid
        spans.append(slice(lo, lo + size))
        inside = torch.zeros(n, dtype=torch.bool)
        inside[lo + (RECEPTIVE_RADIUS if lo > 0 else 0):
               lo + size - (RECEPTIVE_RADIUS if lo + size < n else 0)] = True
        keep &= inside[:, None] if axis == 0 else inside[None, :]
    return (spans[0], spans[1]), keep[spans[0], spans[1]]


def relative_window(win: Window, outer: Window) -> Window:
    """``win`` (inside ``outer``) in the coordinates of ``outer``'s crop."""
    (ys, xs), (oy, ox) = win, outer
    return (slice(ys.start - oy.start, ys.stop - oy.start),
            slice(xs.start - ox.start, xs.stop - ox.start))


def absolute_window(part: Window, outer: Window) -> Window:
    """``part``, given in the coordinates of ``outer``'s crop, in the view's (the inverse of
    :func:`relative_window`)."""
    (ys, xs), (oy, ox) = part, outer
    return (slice(oy.start + ys.start, oy.start + ys.stop),
            slice(ox.start + xs.start, ox.start + xs.stop))


def window_fraction(win: Window, shape: tuple[int, int]) -> float:
    """Share of the image's pixels inside ``win`` (0–1)."""
    ys, xs = win
    return (ys.stop - ys.start) * (xs.stop - xs.start) / float(shape[0] * shape[1])


class ViewParts:
    """The windows a run draws and their parts: each draw of a window with centres in
    ``points`` is a ``side``-sided part of it (:func:`window_part`) centred on a random one of
    them; the other windows are drawn whole. A full run's (:meth:`build`, config ``view_crop``)
    centres on the object's pixels; a touch-up's (``touchup.ScaleLimit``) on the pixels that
    see a changed texel, and its cells with a style term are ``focus``.

    windows: per view its window in the view; points: per view the (n, 2) int (y, x) centres
    in the window's coordinates; grid: the parts' corners and sides snap to it
    (:func:`alignment`); focus: per view the window's (h, w) bool pixels whose cells have a
    style term (default: all).
    """

    def __init__(self, windows: dict[int, Window], points: dict, side: int, grid: int,
                 focus: dict[int, torch.Tensor] | None = None) -> None:
        self.windows, self.points, self.side, self.grid = windows, points, side, grid
        self.focus = focus or {}

    @classmethod
    def build(cls, mask, n_views: int, side: int, downsample: int) -> ViewParts:
        """Each view's :func:`foreground_window` (``mask(view)``: its (H, W) bool coverage),
        cut into parts of ``side`` pixels around the object's pixels where it is larger (0:
        whole windows)."""
        windows = {v: foreground_window(mask(v), downsample) for v in range(n_views)}
        points = {}
        for v, w in windows.items() if side else ():
            m = mask(v)[w]
            if max(m.shape) > side and bool(m.any()):
                points[v] = torch.nonzero(m).numpy()
        return cls(windows, points, side, alignment(downsample))

    def window(self, view: int, rng) -> tuple[Window | None, torch.Tensor | None]:
        """(this draw's part of ``view``'s window in the view's coordinates or None for the
        whole window, the (h, w) bool focus of what is drawn or None for all of it)."""
        focus, points = self.focus.get(view), self.points.get(view)
        if points is None or not len(points):
            return None, focus
        win = self.windows[view]
        if focus is None:
            focus = torch.ones(win[0].stop - win[0].start, win[1].stop - win[1].start,
                               dtype=torch.bool)
        part, keep = window_part(focus, points[rng.integers(len(points))], self.side, self.grid)
        return absolute_window(part, win), keep
