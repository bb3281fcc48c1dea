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

import numpy as np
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


def window_fraction(win: Window, shape: tuple[int, int]) -> float:
    """Share of the image's pixels inside ``win`` (0–1)."""
    ys, xs = win
    return (ys.stop - ys.start) * (xs.stop - xs.start) / float(shape[0] * shape[1])


# --- per-draw jitter of the feature grid (Config.grid_jitter) ----------------------------------


def _jittered_span(sl: slice, offset: int, n: int, stride: int) -> slice:
    """One axis of :func:`jittered`: ``sl`` grown by ``stride`` and placed so that it starts
    at ``sl.start + offset`` modulo ``stride``, as near ``sl.start − stride + offset`` as the
    axis ``[0, n)`` allows."""
    size = min(sl.stop - sl.start + stride, n - stride)
    if size < 1:  # an axis no longer than the stride: nothing to move
        return sl
    lo = sl.start - stride + offset
    if lo < 0:
        lo %= stride  # the same phase, moved up to the image's edge
    if lo > n - size:
        lo -= -(-(lo - (n - size)) // stride) * stride
    return slice(lo, lo + size)


def jittered(win: Window, dy: int, dx: int, shape: tuple[int, int], stride: int) -> Window:
    """``win`` with its feature grid moved by ``(dy, dx)`` pixels, each in ``[0, stride)``.

    The loss's feature cells lie every ``stride`` pixels from the crop's corner; a view drawn
    with the same crop every time puts them on the same surface points every time (a lattice of
    dots that far apart, docs/notes/2026-12-21-lattice.md). The crop returned starts at
    ``win``'s start + ``(dy, dx)`` modulo ``stride``, is grown by ``stride`` so that it covers
    ``win`` (it starts up to ``stride`` pixels before it and ends after it; at an image edge
    it may miss the last ``stride − 1`` pixels) and lies inside the ``(H, W)`` image ``shape``;
    where the image is narrower than ``win`` + 2 strides the crop is ``H − stride`` (or
    ``W − stride``) long, so every offset fits. ``dy = dx = 0`` on a window aligned to the
    stride keeps its grid.
    """
    ys, xs = win
    return (_jittered_span(ys, int(dy), int(shape[0]), int(stride)),
            _jittered_span(xs, int(dx), int(shape[1]), int(stride)))


def jitter_reach(win: Window, shape: tuple[int, int], stride: int) -> Window:
    """The smallest window holding every :func:`jittered` crop of ``win``."""
    spans = [jittered(win, o, o, shape, stride) for o in range(int(stride))]
    return (slice(min(s[0].start for s in spans), max(s[0].stop for s in spans)),
            slice(min(s[1].start for s in spans), max(s[1].stop for s in spans)))


def within(win: Window, outer: Window) -> Window:
    """``win``'s rows and columns counted from ``outer``'s corner (``win`` inside ``outer``)."""
    return (slice(win[0].start - outer[0].start, win[0].stop - outer[0].start),
            slice(win[1].start - outer[1].start, win[1].stop - outer[1].start))


def jitter_draw(win: Window, shape: tuple[int, int], stride: int,
                seed: tuple[int, ...] | None) -> tuple[Window, Window, Window]:
    """One draw's crop of a view whose window is ``win``: ``(crop, reach, inner)``, ``crop``
    :func:`jittered` by an offset in ``[0, stride)²`` from ``np.random.default_rng(seed)``
    (the same seed, the same crop: runs stay reproducible), ``reach`` its
    :func:`jitter_reach` (what a per-view cache must hold) and ``inner`` the crop within
    ``reach``. ``seed=None``: no jitter, ``(win, win, the whole of win)``."""
    if seed is None:
        return win, win, (slice(None), slice(None))
    dy, dx = np.random.default_rng(seed).integers(0, int(stride), 2)
    crop, reach = jittered(win, dy, dx, shape, stride), jitter_reach(win, shape, stride)
    return crop, reach, within(crop, reach)
