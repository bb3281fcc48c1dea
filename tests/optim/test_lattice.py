"""The feature grid and a lattice of dots (docs/notes/2026-12-21-lattice.md).

The loss reads VGG hypercolumns every ``feature_downsample`` (d) pixels from the corner of a
view's crop, and the crops of the fixed views never move, so each draw of a view puts the grid
on the same surface points. ``grid_jitter`` moves the crop by a sub-stride offset per draw,
seeded from the step. Measured (the note): neither a short run nor a ``preview`` run on spot
showed a lattice that the jitter removed (periodicity 20.0 without, 23.3 with, the painting
14.6), so the jitter is off by default and these tests pin what holds: the jitter draws every
phase of the grid, reproducibly; a short run leaves no lattice (texture_metrics.periodicity at
most the painting's at the same magnification), and a faint lattice d pixels apart added to
the same texture would break that bound.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb_mitsuba.config import make_config
from sb_mitsuba.evaluate import texture_metrics as tm
from sb_mitsuba.optim.optimize import view_loss
from sb_mitsuba.optim.precompute import prepare
from sb_mitsuba.render.window import foreground_window
from sb_mitsuba.scene.imageio import load_image
from sb_mitsuba.style.style import Style

STYLE = "scenes/styles/starry_night.jpg"
#: test_texel_noise's short run: the optimised texture is 168² (one texel per pixel), written
#: at 1024² (6.1 texels per pixel)
RUN = dict(texture_size=384, iterations=30, scales=1, n_views=8, render_size=96)
#: Bound on the periodicity ratio (result ÷ painting at the same magnification). This run:
#: 0.68 with the fixed grid, 0.61 with grid_jitter; 3.5 with a lattice of 2×2-texel dots 4 px
#: apart at 30 % contrast added to its optimised texture (single-texel dots at 15 % stay
#: hidden in the strokes' own power at that period: about 1).
BOUND = 1.0


def test_grid_jitter_draws_every_phase_reproducibly(spot, tmp_path):
    cfg = make_config("tiny", scales=1, render_size=128)
    data = prepare(spot, [Style(load_image(STYLE))], cfg, cache_dir=tmp_path)[0][-1]
    d = cfg.feature_downsample
    seen = []

    def record(img, view, win):  # an objective that only notes the crop it was given
        seen.append(win)
        return img.sum(), {}

    tex = torch.tensor(np.asarray(data.original, np.float32))
    windows = {v: foreground_window(data.fragments.mask(v), d) for v in range(len(data.views))}
    runs = {}
    for jitter in (False, True, True):
        c = cfg.replace(grid_jitter=jitter)
        seen = []
        for step in range(64):
            view_loss(c, data, tex, 1, step, None, record, windows, {})
        runs.setdefault(jitter, []).append(seen)
    assert runs[False][0] == [windows[1]] * 64  # the fixed grid: one crop for every draw
    phases = {(w[0].start % d, w[1].start % d) for w in runs[True][0]}
    assert phases == {(a, b) for a in range(d) for b in range(d)}  # every sub-stride offset
    assert runs[True][0] == runs[True][1]  # seeded from (seed, step, view): a rerun's crops


def short_run(spot, cache, **over):
    """The short run's texture_quality, a function measuring another optimised texture of it,
    and its Result."""
    from sb_mitsuba.optim.optimize import stylize
    from sb_mitsuba.outputs.outputs import final_texture
    from sb_mitsuba.render.fragments import render_fragments

    cfg = make_config("tiny", **{**RUN, **over})
    style = load_image(STYLE)
    res = stylize(spot, [Style(style)], cfg, cache_dir=cache)
    frags = render_fragments(spot.mesh, res.views, cache_dir=cache)

    def measure(texture: np.ndarray) -> dict:
        tex = final_texture(texture, res.used, spot.texture.shape[:2])
        return tm.texture_quality(spot.mesh, tex, [style], frags, cfg.style_size,
                                  stride=cfg.feature_downsample)

    return measure(res.texture), measure, res


def test_a_short_run_prints_no_lattice(spot, tmp_path):
    q, measure, res = short_run(spot, tmp_path)
    assert q["periodicity_ratio"] < BOUND, q
    # the bound sees a lattice: 2×2-texel dots every 4 optimised texels (4 px apart)
    h, w = res.texture.shape[:2]
    dots = np.zeros((h, w, 1), np.float32)
    for dy in (0, 1):
        for dx in (0, 1):
            dots[dy::4, dx::4] = 0.3
    lat = measure(np.clip(res.texture + dots - dots.mean(), 0, 1))
    assert lat["periodicity_ratio"] > 2 * BOUND, lat


@pytest.mark.slow
def test_a_short_run_with_grid_jitter_prints_no_lattice(spot, tmp_path):
    q, _, _ = short_run(spot, tmp_path, grid_jitter=True)
    assert q["periodicity_ratio"] < BOUND, q
