"""Metrics (issue #6): direction alignment on synthetic stripes, and evaluate_run on a tiny run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

SCENES = Path(__file__).resolve().parents[2] / "scenes"


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory, variant):
    from sb_mitsuba.cli import main

    tmp = tmp_path_factory.mktemp("run")
    cache = tmp_path_factory.mktemp("cache")
    rc = main(["run", str(SCENES / "spot" / "spot.xml"), "--style",
               str(SCENES / "styles" / "starry_night.jpg"), "--preset", "tiny", "--out",
               str(tmp), "--no-previews", "--cache", str(cache), "--force",
               "--iterations", "2", "--scales", "1"])
    assert rc == 0
    return tmp


def test_evaluate_run_writes_metrics(tiny_run):
    from sb_mitsuba.evaluate.metrics import evaluate_run
    from sb_mitsuba.outputs.outputs import metrics_lines

    m = evaluate_run(tiny_run, n_views=5, train_views=2)
    saved = json.loads((tiny_run / "run.json").read_text())
    assert saved["metrics"]["heldout"] == pytest.approx(m["heldout"], nan_ok=True)
    assert saved["status"] == "done"  # the rest of run.json is kept
    h = m["heldout"]
    for k in ("align_mean_deg", "align_median_deg", "align_mean_deg_before", "nnfm", "gram",
              "content", "content_cm", "align_dt_mean_deg", "align_dt_mean_deg_before",
              "swd_relu4_1", "swd_relu4_1_before", "content_cm_relu4_1"):
        assert k in h and math.isfinite(h[k]), k
    assert 0 <= h["align_mean_deg"] <= 90 and 0 <= h["align_median_deg"] <= 90
    assert 0 <= h["align_dt_mean_deg"] <= 90
    assert 0 < h["nnfm"] <= 2 and h["gram"] > 0 and h["swd_relu4_1"] > 0
    assert 0 <= h["content_cm"] <= 1 and 0 <= h["content"] <= 1
    assert 0 <= h["content_cm_relu4_1"] <= 1
    assert "train" in m
    # Held-out groups: each camera's angle to the nearest training camera is reported.
    own = [g for g in m["groups"] if "repeats" not in g]
    assert sum(g["n"] for g in own) == 5
    near = [a for g in own for a in g["nearest_train_deg"]]
    assert len(near) == 5 and min(near) == pytest.approx(m["heldout_min_angle_deg"], abs=0.01)
    assert m["heldout_min_angle_deg"] > 10.0  # tiny: 8 training views, far apart
    assert [g["name"] for g in own] == ["far", "wide", "close-up 2x", "close-up 3x",
                                        "close-up 4x"]
    # texel 1:1, last: the 4x cameras at the training views' texels of texture.png per pixel.
    t, four = m["groups"][-1], own[-1]
    assert t["name"] == "texel 1:1" and t["repeats"] == "close-up 4x"
    assert t["magnification"] == pytest.approx(m["texture"]["texels_per_pixel"], rel=1e-9)
    for k in ("n", "distance", "roll_deg", "nearest_train_deg"):
        assert t[k] == four[k], k
    assert math.tan(math.radians(t["fov_deg"] / 2)) * t["magnification"] == pytest.approx(
        math.tan(math.radians(four["fov_deg"] / 2)) * 4.0, rel=1e-9)
    # tiny: a 1024² texture.png seen at 96 px, ~6 texels per pixel: against the painting
    # magnified as much, printed under the group's line as for the close-ups.
    assert t["magnification"] > 1.5 and "note" not in t
    for k in ("swd_relu4_1", "swd_relu4_1_mag", "swd_relu5_1_mag", "swd_relu4_1_mag_before"):
        assert math.isfinite(t["metrics"][k]), k
    lines = metrics_lines(m)
    i = next(i for i, ln in enumerate(lines) if ln.strip().startswith("texel 1:1:"))
    assert f"magnification {t['magnification']:.2f}" in lines[i]
    assert "(the close-up 4x cameras)" in lines[i]
    assert "against the painting magnified as much" in lines[i + 1]
    # Its view repeats a 4x direction: the pooled held-out figures are over the 5 others only.
    assert h["content"] == pytest.approx(np.mean([g["metrics"]["content"] for g in own]))
    assert all(k in m["optimized_by"] for k in ("swd_relu4_1", "nnfm", "align_dt_mean_deg"))
    # Close-ups are also compared with the painting magnified as much; the others are not.
    for g in m["groups"]:
        if g["magnification"] >= 1.5:
            assert math.isfinite(g["metrics"]["swd_relu4_1_mag"]), g["name"]
        else:
            assert "swd_relu4_1_mag" not in g["metrics"], g["name"]
    # The UV seams of the texture as written and of the colour-matched start (0 = continuous).
    assert 0 <= m["texture"]["seam_rms_start"] < m["texture"]["seam_rms"] <= 3 ** 0.5
    # The lattice figure beside the painting's at the same magnification (texture_metrics).
    t = m["texture"]
    assert t["periodicity"] >= 1 and t["ref_periodicity"] >= 1
    assert t["periodicity_ratio"] == pytest.approx(t["periodicity"] / t["ref_periodicity"])


def test_closeup_swd_is_against_the_painting_magnified_as_much():
    """A close-up whose renders showed exactly the painting magnified 3× scores about 0 on
    ``swd_*_mag`` and clearly more against the painting at its own scale; the painting at its
    own scale the other way round."""
    from sb_mitsuba.evaluate.metrics import _magnified_deep, _style_deep_features, _summarize
    from sb_mitsuba.scene.imageio import load_image, resize_image
    from sb_mitsuba.style.features import DEEP_LAYERS

    img = resize_image(load_image(SCENES / "styles" / "starry_night.jpg"), (96, 152))
    at1, at3 = _style_deep_features(img, None, "cpu"), _magnified_deep(img, None, 3.0, "cpu")
    style = [{"name": "s", "deep": at1}]
    for shown, near, far in ((at3, "swd_relu4_1_mag", "swd_relu4_1"),
                             (at1, "swd_relu4_1", "swd_relu4_1_mag")):
        acc = {f"deep_{n}_stylized": [shown[n]] for n in DEEP_LAYERS}
        out = _summarize(acc, style, [at3])
        assert out[near] < 1e-6 < 0.2 * out[far], (near, out[near], out[far])
        assert out[f"{near}_s"] == out[near]


def test_cli_eval_prints_and_stores(tiny_run, capsys):
    from sb_mitsuba.cli import main

    assert main(["eval", str(tiny_run), "--views", "2", "--train-views", "0"]) == 0
    out = capsys.readouterr().out
    assert "align_mean_deg" in out and "nnfm" in out and "held-out groups:" in out
    assert "periodicity_ratio" in out
    saved = json.loads((tiny_run / "run.json").read_text())["metrics"]
    assert saved["n_views"] == 2 and "train" not in saved


def test_texel_noise_reference_is_magnified_by_the_training_views(tiny_run):
    """The texel-noise reference is the painting magnified by the *training* views' texel
    density, whatever ``train_views`` is: with ``train_views=0`` it used to take the last
    held-out group's (a 4x close-up's) density, 4-5x too small, so the ratio read 6x low."""
    from sb_mitsuba.config import Config
    from sb_mitsuba.evaluate.metrics import TEXEL_DENSITY_VIEWS, evaluate_run
    from sb_mitsuba.evaluate.texture_metrics import texels_per_pixel
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.scene import load_scene
    from sb_mitsuba.scene.views import make_views

    info = json.loads((tiny_run / "run.json").read_text())
    cfg = Config(**info["config"])
    scene = load_scene(SCENES / "spot" / "spot.xml")
    train = make_views(scene.mesh.vertices, cfg.n_views, cfg.render_size)
    pick = np.unique(np.linspace(0, len(train) - 1, min(TEXEL_DENSITY_VIEWS, len(train)))
                     .round().astype(int))
    want = texels_per_pixel(render_fragments(scene.mesh, train.subset(pick)),
                            scene.texture.shape[:2])
    for train_views in (0, 2):
        m = evaluate_run(tiny_run, n_views=2, train_views=train_views)
        assert m["texture"]["texels_per_pixel"] == pytest.approx(want, rel=1e-6), train_views


def test_evaluate_run_refuses_a_non_run(tmp_path):
    from sb_mitsuba.errors import InputError
    from sb_mitsuba.evaluate.metrics import evaluate_run

    with pytest.raises(InputError, match="not a finished run"):
        evaluate_run(tmp_path)


@pytest.mark.parametrize("shift,sa,sb", [(0.0, 1.0, 1.0), (1.0, 1.0, 1.0), (0.0, 1.0, 2.0),
                                         (2.0, 0.5, 1.5)])
def test_sliced_wasserstein_of_gaussians(shift, sa, sb):
    """Isotropic Gaussians in C dims, means μ_a, μ_b, deviations σ_a, σ_b: every 1-D
    projection is N(μ·θ, σ²), W2² = (Δμ·θ)² + (σ_a − σ_b)², whose mean over directions is
    |Δμ|²/C + (σ_a − σ_b)². Here Δμ = shift · (1, …, 1), so |Δμ|²/C = shift²."""
    from sb_mitsuba.evaluate.metrics import sliced_wasserstein

    g = torch.Generator().manual_seed(1)
    c = 12
    a = torch.randn(20000, c, generator=g) * sa
    b = torch.randn(14000, c, generator=g) * sb + shift
    expected = math.sqrt(shift ** 2 + (sa - sb) ** 2)
    got = sliced_wasserstein(a, b, n_proj=256)
    assert abs(got - expected) < 0.04 + 0.03 * expected, (got, expected)
    assert sliced_wasserstein(b, a, n_proj=256) == pytest.approx(got, rel=1e-9)  # symmetric


def test_sliced_wasserstein_sees_direction_not_just_moments():
    """Same mean and per-axis variance, different shapes: a uniform and a two-point
    distribution along each axis are told apart; permuting the samples changes nothing."""
    from sb_mitsuba.evaluate.metrics import sliced_wasserstein

    g = torch.Generator().manual_seed(2)
    u = (torch.rand(8000, 4, generator=g) * 2 - 1) * math.sqrt(3)  # var 1 per axis
    two = torch.randint(0, 2, (8000, 4), generator=g).float() * 2 - 1  # ±1: var 1
    assert sliced_wasserstein(u, two) > 0.1
    assert sliced_wasserstein(u, u[torch.randperm(8000, generator=g)]) < 1e-9


def test_texel_group_below_1_5_texels_per_pixel_says_so(tiny_run, monkeypatch):
    """Training views at m = 1.2 texels per pixel (a texture no denser than the renders):
    *texel 1:1* is still there, magnifying 1.2x (the 4x cameras with a wider field of view),
    without ``swd_*_mag``, and its ``note`` (printed) says why."""
    import sb_mitsuba.evaluate.metrics as metrics
    import sb_mitsuba.evaluate.texture_metrics as texture_metrics
    from sb_mitsuba.outputs.outputs import metrics_lines

    # the group takes texture_quality's density (its texels_per_pixel)
    monkeypatch.setattr(texture_metrics, "texels_per_pixel", lambda frags, shape: 1.2)
    m = metrics.evaluate_run(tiny_run, n_views=5, train_views=0)
    t, four = m["groups"][-1], m["groups"][-2]
    assert (t["name"], t["magnification"], four["name"]) == ("texel 1:1", 1.2, "close-up 4x")
    assert t["nearest_train_deg"] == four["nearest_train_deg"] and t["n"] == four["n"] == 1
    assert math.tan(math.radians(t["fov_deg"] / 2)) * 1.2 == pytest.approx(
        math.tan(math.radians(four["fov_deg"] / 2)) * 4.0, rel=1e-9)
    assert not any(k.startswith(("swd_relu4_1_mag", "swd_relu5_1_mag")) for k in t["metrics"])
    assert math.isfinite(t["metrics"]["swd_relu4_1"])
    assert "no denser than the renders" in t["note"]
    lines = metrics_lines(m)
    i = next(i for i, ln in enumerate(lines) if ln.strip().startswith("texel 1:1:"))
    assert "magnification 1.20" in lines[i] and lines[i + 1].strip() == t["note"]
