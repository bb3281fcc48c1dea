"""Tests of sb_mitsuba.optim.touchup and ``stylebrush touchup``: the region follows the guide's
change, only the region's texels move (the optimized texture, not just the composed output),
outside region + band the output is the previous texture bit for bit, and bad input gets a
message with nothing lost."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sb_mitsuba.config import make_config
from sb_mitsuba.optim.touchup import compose, guide_change, plan_region
from sb_mitsuba.scene.imageio import load_image, resize_image, save_image

ROOT = Path(__file__).resolve().parents[2]
SCENE = ROOT / "scenes" / "spot" / "spot.xml"
STYLE = str(ROOT / "scenes" / "styles" / "starry_night.jpg")
GUIDE = ROOT / "scenes" / "spot" / "spot_guidance_contours.png"


def stripes(n: int, angle_deg: float, period: int = 12) -> np.ndarray:
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
    a = np.radians(angle_deg)
    d = xx * np.cos(a) + yy * np.sin(a)
    return np.where(np.mod(d, period) < 2, 0.0, 1.0).astype(np.float32)


def test_an_unchanged_guide_changes_nothing():
    g = stripes(128, 0)
    assert not guide_change(g, g.copy(), make_config("tiny")).any()


def test_the_region_is_where_the_lines_turned():
    old = stripes(256, 0)
    new = old.copy()
    new[96:160, 96:160] = stripes(256, 90)[96:160, 96:160]
    ch = guide_change(old, new, make_config("tiny", tau=5.0))
    assert ch[110:146, 110:146].mean() > 0.9  # inside the repainted square
    assert not ch[:48].any() and not ch[-48:].any()  # far from it: the field is the same
    with pytest.raises(Exception, match="same size"):
        guide_change(old, new[:128], make_config("tiny"))


def test_plan_region_grows_by_the_reach_then_blends():
    changed = np.zeros((200, 200), bool)
    changed[90:110, 90:110] = True
    chart = np.ones_like(changed)
    r = plan_region(changed, chart, reach=20.0, band=0.5)
    assert (r.weight[changed] == 1).all()
    assert r.weight[100, 128] == 1  # within the reach
    assert 0 < r.weight[100, 135] < 1  # in the band (reach 20 + band 10)
    assert r.weight[100, 145] == 0 and r.weight[0, 0] == 0
    row = r.weight[100, 110:150]
    assert (np.diff(row) <= 1e-6).all()  # falls monotonically across the band
    assert 0 < r.share < 1


def test_a_touchups_seam_pairs_give_the_whole_terms_gradient_on_its_region(spot, rng):
    """A touch-up's seam term keeps only the pairs that can move a region texel, weighted by
    their share: on the region its gradient is the whole term's, from far fewer pairs."""
    from types import SimpleNamespace

    import torch

    from sb_mitsuba.optim.touchup import ScaleLimit
    from sb_mitsuba.render.seams import seam_loss, seam_points
    from sb_mitsuba.scene.charts import chart_texels

    shape = (96, 96)
    seams = seam_points(spot.mesh, shape, 1.0)
    r, c = int(seams[0][0, 1] * 96), int(seams[0][0, 0] * 96)  # a box around a seam point
    changed = np.zeros(shape, bool)
    changed[max(0, r - 4):r + 4, max(0, c - 4):c + 4] = True
    region = plan_region(changed, chart_texels(spot.mesh, shape), 3.0, 1.0)
    data = SimpleNamespace(tex_shape=shape, original=rng.random((*shape, 3)), seams=seams,
                           sampling={"wrap_mode": "repeat"})
    lim = ScaleLimit(data, region, rng.random((*shape, 3)).astype(np.float32),
                     (np.zeros(0, np.int64), {}, {}, {}))
    assert 0 < len(lim.seams[0]) < 0.2 * len(seams[0])
    tex = torch.rand(*shape, 3, requires_grad=True)
    seam_loss(tex, *seams).backward()
    whole, tex.grad = tex.grad.clone(), None
    (lim.seam_share * seam_loss(tex, *lim.seams)).backward()
    m = lim.movable[..., 0]
    assert float(whole[m].abs().sum()) > 0  # the region has a seam gradient to keep
    torch.testing.assert_close(tex.grad[m], whole[m])


def test_compose_keeps_the_previous_texture_where_the_weight_is_zero(rng):
    prev = rng.random((64, 64, 3), dtype=np.float32)
    new = rng.random((64, 64, 3), dtype=np.float32)
    changed = np.zeros((64, 64), bool)
    changed[20:30, 20:30] = True
    reg = plan_region(changed, np.ones_like(changed), reach=4.0, band=1.0)
    out = compose(prev, new, reg)
    zero = reg.weight == 0
    assert np.array_equal(out[zero], prev[zero]) and np.allclose(out[changed], new[changed])


def edited_guide(path: Path, frac: float = 0.04) -> np.ndarray:
    """The bundled guide with a square of chart repainted with 45° lines (``frac`` of it)."""
    from sb_mitsuba.scene.charts import chart_texels
    from sb_mitsuba.scene.scene import load_scene

    g = load_image(GUIDE, mode="gray")
    h = g.shape[0]
    s = int(np.sqrt(frac) * h)
    y0, x0 = int(0.35 * h), int(0.30 * h)
    chart = chart_texels(load_scene(SCENE).mesh, g.shape)
    new = g.copy()
    patch = stripes(s, 45, period=max(8, h // 40))
    new[y0:y0 + s, x0:x0 + s] = np.where(chart[y0:y0 + s, x0:x0 + s], patch,
                                         g[y0:y0 + s, x0:x0 + s])
    save_image(path, new)
    return new


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    from sb_mitsuba.cli import main

    d = tmp_path_factory.mktemp("touchup")
    out = d / "run"
    assert main(["run", str(SCENE), "--style", STYLE, "--preset", "tiny", "--out", str(out),
                 "--cache", str(d / "cache"), "--no-previews", "--iterations", "4"]) == 0
    return out


def test_only_the_region_moves(finished_run, tmp_path, spot, monkeypatch):
    """The API: every texel of the optimized texture outside the region stays its start value
    (the previous result at that scale): remove ScaleLimit.keep and this fails. A touch-up runs
    the finest ``touchup_scales`` scales of the run's, so both end at the same (finest) shape;
    with ``touchup_crop`` it draws parts of the windows wider than the crop."""
    import dataclasses

    from sb_mitsuba.optim.touchup import touchup
    from sb_mitsuba.render.window import ViewParts
    from sb_mitsuba.style.style import load_style

    new_guide = edited_guide(tmp_path / "g.png")
    previous = load_image(finished_run / "texture.png")
    old_guide = load_image(finished_run / "guide.png", mode="gray")
    scene = dataclasses.replace(spot, guide=new_guide)
    parts, window = [], ViewParts.window

    def spy(self, view, rng):
        out = window(self, view, rng)
        parts.append(out[0] is not None)  # a part of the window, not all of it
        return out

    monkeypatch.setattr(ViewParts, "window", spy)
    shapes = []
    for scales, crop in ((1, 0), (2, 0), (1, 64)):
        cfg = make_config("tiny", iterations=4, touchup_steps=1.0, touchup_scales=scales,
                          touchup_crop=crop)
        tu = touchup(scene, [load_style(STYLE)], previous, cfg, old_guide=old_guide,
                     cache_dir=finished_run.parent / "cache")
        assert [h["scale"] for h in tu.result.history] == [s for s in range(scales)
                                                          for _ in range(4)]
        tex = tu.result.texture
        shapes.append(tex.shape)
        frozen = resize_image(tu.region.weight, tex.shape[:2]) == 0
        start = resize_image(previous, tex.shape[:2])
        assert frozen.any() and (~frozen).any()
        assert np.array_equal(tex[frozen], start[frozen])
        assert not np.allclose(tex[~frozen], start[~frozen], atol=1e-3)  # the region did move
        assert 0 < tu.region.share < 0.9 and tu.views
        assert any(parts) == (crop > 0)
        parts.clear()
    assert len(set(shapes)) == 1


def test_cli_touchup_writes_a_run_outside_the_region_unchanged(finished_run, tmp_path):
    from sb_mitsuba.cli import main

    edited_guide(tmp_path / "g.png")
    out = tmp_path / "t"
    assert main(["touchup", str(finished_run), "--guide", str(tmp_path / "g.png"), "--out",
                 str(out), "--no-previews", "--live-every", "1"]) == 0
    for name in ("texture.png", "region.png", "stylized.glb", "views.png", "run.json",
                 "guide.png", "live.png", "config.toml"):
        assert (out / name).exists(), name
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "done" and info["touchup_of"] == str(finished_run.resolve())
    assert 0 < info["region"]["share"] < 0.9
    prev = np.asarray(load_image(finished_run / "texture.png"))
    now = np.asarray(load_image(out / "texture.png"))
    region = load_image(out / "region.png", mode="gray") > 0
    assert np.array_equal(now[~region], prev[~region])
    assert (np.abs(now - prev).max(-1) > 0)[region].mean() > 0.2
    # A touch-up of the touch-up: the same guide again changes nothing (exit 0, no folder).
    again = tmp_path / "t2"
    assert main(["touchup", str(out), "--guide", str(tmp_path / "g.png"), "--out",
                 str(again)]) == 0
    assert not again.exists()


def test_a_touchups_own_options_are_not_the_runs(finished_run, tmp_path, monkeypatch):
    """The touchup_* fields a run's config.toml holds (every field is there) never acted on the
    run: a touch-up takes its own flags or the defaults, and the run's other fields."""
    import shutil

    from sb_mitsuba import runs
    from sb_mitsuba.cli import main
    from sb_mitsuba.config import Config
    from sb_mitsuba.optim.touchup import NothingToDo

    run = tmp_path / "run"
    shutil.copytree(finished_run, run)
    toml = (run / "config.toml").read_text()
    assert "touchup_steps = " in toml and "touchup_scales = " in toml
    (run / "config.toml").write_text(toml.replace("touchup_steps = ", "touchup_steps = 0.3 #")
                                     .replace("touchup_scales = ", "touchup_scales = 2 #"))
    seen = []

    def fake_touchup(scene, styles, previous, cfg, **kw):  # the config only, no optimization
        seen.append(cfg)
        raise NothingToDo("recorded")

    monkeypatch.setattr(runs, "touchup", fake_touchup)
    edited_guide(tmp_path / "g.png")
    assert main(["touchup", str(run), "--guide", str(tmp_path / "g.png"), "--out",
                 str(tmp_path / "t"), "--no-previews", "--touchup-band", "0.25"]) == 0
    (cfg,) = seen
    assert cfg.touchup_steps == Config().touchup_steps
    assert cfg.touchup_scales == Config().touchup_scales
    assert cfg.touchup_band == 0.25 and cfg.iterations == 4  # a flag; the run's own


def test_touchup_refuses_bad_input(finished_run, tmp_path, capsys):
    from sb_mitsuba.cli import main

    assert main(["touchup", str(tmp_path), "--guide", str(GUIDE), "--out",
                 str(tmp_path / "o")]) == 2
    assert "not a run folder" in capsys.readouterr().err
    small = tmp_path / "small.png"
    save_image(small, np.ones((100, 100), np.float32))
    assert main(["touchup", str(finished_run), "--guide", str(small), "--out",
                 str(tmp_path / "o")]) == 2
    assert "100x100" in capsys.readouterr().err
    assert main(["touchup", str(finished_run), "--out", str(tmp_path / "o")]) == 2
    assert "--guide" in capsys.readouterr().err
    whole = tmp_path / "whole.png"
    save_image(whole, np.ones((1024, 1024), bool))
    assert main(["touchup", str(finished_run), "--region", str(whole), "--out",
                 str(tmp_path / "o")]) == 2
    assert "full run" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing was left behind


def test_each_views_focus_is_the_reach_of_its_region_pixels(spot, tmp_path):
    """region_views: a view's focus (the cells with a style term) holds every window pixel
    within the loss's reach of the region's pixels in that view, and none beyond it."""
    import torch
    from scipy.ndimage import distance_transform_edt

    from sb_mitsuba.optim.touchup import region_views
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.render.render import sample_nearest
    from sb_mitsuba.render.window import RECEPTIVE_RADIUS
    from sb_mitsuba.scene.charts import chart_texels
    from sb_mitsuba.scene.views import make_views

    frags = render_fragments(spot.mesh, make_views(spot.mesh.vertices, 8, 128),
                             cache_dir=tmp_path)
    chart = chart_texels(spot.mesh, (256, 256))
    ys, xs = np.nonzero(chart)
    cy, cx = int(ys.mean()), int(xs.mean())
    box = np.zeros_like(chart)
    box[cy - 12:cy + 12, cx - 12:cx + 12] = True
    movable = torch.from_numpy(box & chart)
    views, windows, focus, _ = region_views(frags, movable, movable, 4, spot.wrap_mode)
    assert len(views) and set(windows) == set(focus) == {int(v) for v in views}
    beyond = 0
    for v in map(int, views):
        m = frags.mask(v)
        hit = (sample_nearest(movable.to(torch.int64), frags.uv(v), m, fill=0,
                              wrap_mode=spot.wrap_mode).bool() & m).numpy()
        wy, wx = windows[v]
        dist = distance_transform_edt(~hit)[wy, wx]
        f = focus[v].numpy()
        assert f.shape == dist.shape
        assert f[dist <= RECEPTIVE_RADIUS].all() and not f[dist > RECEPTIVE_RADIUS].any()
        beyond += int((dist > RECEPTIVE_RADIUS).sum())
    assert beyond > 0  # the windows hold pixels beyond the reach: the focus drops cells


def test_a_cut_windows_parts_are_centred_where_the_guide_changed(spot, tmp_path):
    """A window wider than the crop is drawn as parts centred on pixels that see a changed
    texel: every part's focus holds such a pixel, though the window's focus holds many that
    see none (centred on any focus pixel, most parts miss the changed corner)."""
    from types import SimpleNamespace

    import torch

    from sb_mitsuba.optim.touchup import Region, ScaleLimit, region_views
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.render.render import sample_nearest
    from sb_mitsuba.scene.charts import chart_texels
    from sb_mitsuba.scene.views import make_views

    shape = (256, 256)
    frags = render_fragments(spot.mesh, make_views(spot.mesh.vertices, 8, 256),
                             cache_dir=tmp_path)
    chart = chart_texels(spot.mesh, shape)
    ys, xs = np.nonzero(chart)
    cy, cx = int(ys.mean()), int(xs.mean())
    box = np.zeros(shape, bool)
    box[cy - 40:cy + 40, cx - 40:cx + 40] = True
    changed = np.zeros(shape, bool)
    changed[cy - 40:cy - 30, cx - 40:cx - 30] = True
    changed &= chart
    region = Region(changed, (box & chart).astype(np.float32), 0.2, 8.0)
    picked = region_views(frags, torch.from_numpy(box & chart), torch.from_numpy(changed), 4,
                          spot.wrap_mode)
    data = SimpleNamespace(tex_shape=shape, original=np.zeros((*shape, 3), np.float32),
                           seams=None, sampling={"wrap_mode": spot.wrap_mode})
    lim = ScaleLimit(data, region, np.zeros((*shape, 3), np.float32), picked, crop=64)
    rng = np.random.default_rng(0)
    cut = 0
    for v in lim.parts.points:
        sees = sample_nearest(torch.from_numpy(changed).to(torch.int64), frags.uv(v),
                              frags.mask(v), fill=0, wrap_mode=spot.wrap_mode).bool()
        if not sees.any():
            continue
        cut += 1
        (wy, wx), focus = lim.windows[v], lim.focus[v]
        assert (focus & ~sees[wy, wx]).sum() > 4 * (focus & sees[wy, wx]).sum()
        for _ in range(20):
            (py, px), keep = lim.parts.window(v, rng)
            assert (keep & sees[py, px]).any()
    assert cut  # some window was cut and saw the change


def test_the_start_mixes_into_the_previous_result_without_a_step(rng):
    """A touch-up starts from the colour-matched original on the changed texels and from the
    previous result elsewhere in the region, mixed smoothly across the changed texels' edge
    (a hard switch left a visible step where few views look); outside the region it is the
    previous result exactly."""
    from types import SimpleNamespace

    from sb_mitsuba.optim.touchup import ScaleLimit

    shape = (96, 96)
    changed = np.zeros(shape, bool)
    changed[40:56, 40:56] = True
    region = plan_region(changed, np.ones(shape, bool), 16.0, 0.5)
    data = SimpleNamespace(tex_shape=shape, original=np.zeros((*shape, 3), np.float32),
                           seams=None, sampling={"wrap_mode": "repeat"})
    previous = 0.5 + 0.5 * rng.random((*shape, 3)).astype(np.float32)
    lim = ScaleLimit(data, region, previous, (np.zeros(0, np.int64), {}, {}, {}))
    start = lim.start(None, 0.25)
    assert np.array_equal(start[changed], np.zeros_like(start[changed]))
    outside = region.weight == 0
    assert np.array_equal(start[outside], previous[outside])
    share = 1 - start[..., 0] / previous[..., 0]  # how much of the start is the original
    assert share.max() == 1 and np.abs(np.diff(share, axis=1)).max() < 0.4
    assert ((share > 0.05) & (share < 0.95)).sum() > changed.sum() // 4  # a band, not a line
