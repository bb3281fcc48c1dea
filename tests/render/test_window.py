"""The view window (window.py): the loss, its value and its gradient to the texture, are those
of the whole view when the render is cropped to the object's window."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb_mitsuba.config import make_config
from sb_mitsuba.optim.objectives import objective_for
from sb_mitsuba.optim.precompute import prepare
from sb_mitsuba.render.render import BACKGROUND, render_from_fragments
from sb_mitsuba.render.window import (
    RECEPTIVE_RADIUS,
    SIZE_BUCKET,
    ViewParts,
    absolute_window,
    alignment,
    foreground_window,
    full_window,
    relative_window,
    window_part,
)
from sb_mitsuba.scene.imageio import load_image
from sb_mitsuba.style.style import Style

STYLE = "scenes/styles/starry_night.jpg"


def test_window_covers_the_object_plus_the_margin_on_the_grid():
    m = torch.zeros(256, 320, dtype=torch.bool)
    m[100:103, 150:152] = True
    ys, xs = foreground_window(m, 4, margin=8)
    for sl in (ys, xs):
        assert sl.start % 4 == 0 and sl.stop % 4 == 0
        assert (sl.stop - sl.start) % SIZE_BUCKET == 0  # few distinct shapes
    assert ys.start <= 100 - 8 and ys.stop >= 103 + 8 and xs.start <= 150 - 8 and xs.stop >= 152 + 8
    assert ys.start > 100 - 8 - 4 and ys.stop - ys.start == SIZE_BUCKET  # not grown further
    m[250, 310] = True  # the far edge: grown towards the near side, inside the image
    ys, xs = foreground_window(m, 4, margin=8)
    assert ys.stop == 256 and xs.stop == 320 and (ys.stop - ys.start) % SIZE_BUCKET == 0
    assert alignment(3) == 12
    assert foreground_window(torch.zeros(64, 96, dtype=torch.bool), 4) == full_window((64, 96))
    assert foreground_window(m[:62], 4) == full_window((62, 320))  # off the pooling grid


@pytest.fixture(scope="module")
def scale(spot):
    cfg = make_config("tiny", render_size=256, scales=1, vgg_precision="fp32",
                      search_precision="fp32")
    return cfg, prepare(spot, [Style(load_image(STYLE))], cfg)[0][-1]


@pytest.mark.parametrize("method", ["stylebrush", "wu2019"])
def test_cropped_loss_and_gradient_equal_the_whole_views(spot, scale, method):
    cfg, data = scale
    cfg = cfg.replace(method=method)
    objective = objective_for(cfg, data)
    tex0 = torch.tensor(np.asarray(data.original, np.float32))
    r = data.fragments.resolution
    checked = 0
    for v in range(len(data.views)):
        mask = data.fragments.mask(v)
        win = foreground_window(mask, cfg.feature_downsample)
        if win == full_window((r, r)):
            continue
        out = []
        for w in (full_window((r, r)), win):
            tex = tex0.clone().requires_grad_(True)
            img = render_from_fragments(tex, data.fragments.uv(v)[w], mask[w], BACKGROUND)
            loss, _ = objective(img, v, w)
            loss.backward()
            out.append((float(loss.detach()), tex.grad))
        (l_full, g_full), (l_win, g_win) = out
        assert l_win == pytest.approx(l_full, rel=1e-5, abs=1e-7)
        scale_g = float(g_full.abs().max())
        assert scale_g > 0
        assert float((g_win - g_full).abs().max()) < 1e-4 * scale_g, v
        checked += 1
    assert checked >= 2  # the windows really were crops


def test_a_margin_below_vggs_reach_changes_the_loss(scale):
    """The check above can fail: a window without VGG's margin gives another loss."""
    cfg, data = scale
    objective = objective_for(cfg, data)
    tex = torch.tensor(np.asarray(data.original, np.float32))
    r = data.fragments.resolution
    diffs = []
    for v in range(len(data.views)):
        mask = data.fragments.mask(v)
        tight = foreground_window(mask, cfg.feature_downsample, margin=0)
        if tight == full_window((r, r)):
            continue
        full = objective(render_from_fragments(tex, data.fragments.uv(v), mask, BACKGROUND), v)
        cut = objective(render_from_fragments(tex, data.fragments.uv(v)[tight], mask[tight],
                                              BACKGROUND), v, tight)
        diffs.append(abs(full[1]["style"] - cut[1]["style"]))
    assert diffs and max(diffs) > 1e-4
    assert RECEPTIVE_RADIUS >= 20


def test_a_window_part_keeps_the_cells_that_read_only_the_part():
    """window_part: inside the window, on the grid, at most the side; every focus pixel is in
    the focus of the part centred on it; no kept cell lies within VGG's reach of a side that
    cuts the window."""
    focus = torch.zeros(192, 256, dtype=torch.bool)
    focus[10:150, 30:250] = True
    for y, x in torch.nonzero(focus)[::97].tolist():
        (sy, sx), keep = window_part(focus, (y, x), 128, 4)
        assert keep.shape == (sy.stop - sy.start, sx.stop - sx.start) == (128, 128)
        assert sy.start % 4 == 0 and sx.start % 4 == 0 and sy.stop <= 192 and sx.stop <= 256
        assert keep[y - sy.start, x - sx.start]
        assert not (keep & ~focus[sy, sx]).any()
        for sl, n, axis in ((sy, 192, 0), (sx, 256, 1)):
            rows = torch.nonzero(keep.any(1 - axis)).flatten()
            if sl.start > 0:
                assert rows.min() >= RECEPTIVE_RADIUS
            if sl.stop < n:
                assert rows.max() < sl.stop - sl.start - RECEPTIVE_RADIUS
    (sy, sx), keep = window_part(focus[:100, :120], (50, 60), 128, 4)  # it fits: all of it
    assert (sy, sx) == (slice(0, 100), slice(0, 120)) and torch.equal(keep, focus[:100, :120])


def test_a_part_in_the_view_and_in_its_window_are_the_same_pixels():
    """absolute_window and relative_window undo each other, and the view's pixels of a part
    are the window's pixels of it."""
    view = torch.arange(200 * 180).view(200, 180)
    outer = (slice(30, 190), slice(12, 170))
    part = (slice(8, 136), slice(20, 148))
    inside = absolute_window(part, outer)
    assert inside == (slice(38, 166), slice(32, 160))
    assert relative_window(inside, outer) == part
    assert torch.equal(view[inside], view[outer][part])


def test_a_window_parts_style_term_is_the_windows_on_the_same_cells(scale):
    """The style term of a part (window_part) equals the whole window's on the part's cells:
    they read the same pixels. With no margin at the part's cut sides it does not."""
    import sb_mitsuba.render.window as window

    cfg, data = scale
    objective = objective_for(cfg, data)
    tex = torch.tensor(np.asarray(data.original, np.float32))
    checked, cut = 0, []
    for v in range(len(data.views)):
        mask = data.fragments.mask(v)
        win = foreground_window(mask, cfg.feature_downsample)
        h, w = win[0].stop - win[0].start, win[1].stop - win[1].start
        if max(h, w) <= 96:
            continue
        img = render_from_fragments(tex, data.fragments.uv(v)[win], mask[win], BACKGROUND)
        focus = torch.ones(h, w, dtype=torch.bool)
        for r in (RECEPTIVE_RADIUS, 0):
            window.RECEPTIVE_RADIUS = r
            try:
                (sy, sx), keep = window_part(focus, (h // 2, w // 2), 96, 4)
            finally:
                window.RECEPTIVE_RADIUS = RECEPTIVE_RADIUS
            whole = torch.zeros(h, w, dtype=torch.bool)
            whole[sy, sx] = keep
            part = (slice(win[0].start + sy.start, win[0].start + sy.stop),
                    slice(win[1].start + sx.start, win[1].start + sx.stop))
            a = objective(img, v, win, focus=whole)[1]["style"]
            b = objective(img[sy, sx], v, part, focus=keep)[1]["style"]
            if r:
                assert b == pytest.approx(a, rel=1e-5, abs=1e-7), v
                checked += 1
            else:
                cut.append(abs(a - b))
    assert checked >= 2 and max(cut) > 1e-4


def test_view_parts_cut_large_windows_around_the_object_and_leave_small_ones_whole():
    """ViewParts: with side 0 every window is drawn whole; with a side, a window larger than it
    is drawn as a part of at most that side, on the grid, inside the window, centred on a pixel
    of the object (which is in the part's focus); a window that fits is drawn whole."""
    masks = [torch.zeros(256, 256, dtype=torch.bool) for _ in range(2)]
    masks[0][40:220, 30:200] = True  # a window of ~230 px: cut
    masks[1][100:140, 100:150] = True  # ~100 px: whole
    whole = ViewParts.build(lambda v: masks[v], 2, 0, 4)
    assert [whole.window(v, np.random.default_rng(0)) for v in (0, 1)] == [(None, None)] * 2
    assert whole.windows == {v: foreground_window(masks[v], 4) for v in (0, 1)}
    parts = ViewParts.build(lambda v: masks[v], 2, 128, 4)
    assert parts.windows == whole.windows and parts.window(1, np.random.default_rng(0)) == (
        None, None)
    rng, win = np.random.default_rng(3), parts.windows[0]
    centres = set()
    for _ in range(20):
        (sy, sx), keep = parts.window(0, rng)
        assert sy.stop - sy.start <= 128 and sx.stop - sx.start <= 128
        assert keep.shape == (sy.stop - sy.start, sx.stop - sx.start)
        assert sy.start % 4 == 0 and sx.start % 4 == 0
        assert win[0].start <= sy.start and sy.stop <= win[0].stop
        assert win[1].start <= sx.start and sx.stop <= win[1].stop
        assert (keep & masks[0][sy, sx]).any()  # the object is in the part's focus
        centres.add((sy.start, sx.start))
    assert len(centres) > 5  # the parts move from draw to draw
