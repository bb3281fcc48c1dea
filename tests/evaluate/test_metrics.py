"""Metrics (issue #6): direction alignment on synthetic stripes, and evaluate_run on a tiny run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from sb_mitsuba.evaluate.metrics import direction_alignment
from sb_mitsuba.flow.orientation import orientation_field

SCENES = Path(__file__).resolve().parents[2] / "scenes"


def stripes(theta: float, size: int = 128, period: float = 8.0) -> np.ndarray:
    """(size, size, 3) sinusoidal stripes running along angle ``theta`` (ETF convention)."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    phase = (-x * math.sin(theta) + y * math.cos(theta)) * 2 * math.pi / period
    v = (0.5 + 0.5 * np.sin(phase)).astype(np.float32)
    return np.repeat(v[..., None], 3, axis=-1)


@pytest.mark.parametrize("theta", [0.0, 0.4, math.pi / 2, 2.5])
def test_stripes_along_the_guide_align(theta):
    img, mask = stripes(theta), np.ones((128, 128), bool)
    same = direction_alignment(img, np.full((128, 128), theta), mask)
    perp = direction_alignment(img, np.full((128, 128), (theta + math.pi / 2) % math.pi), mask)
    assert same["mean_deg"] < 2.0 and same["median_deg"] < 2.0
    assert perp["mean_deg"] > 88.0 and perp["median_deg"] > 88.0
    assert same["coherence"] > 0.95


def test_axial_error_ignores_the_sign_of_the_direction():
    img, mask = stripes(0.3), np.ones((96, 96), bool)[:96, :96]
    img = img[:96, :96]
    a = direction_alignment(img, np.full((96, 96), 0.3), mask)
    b = direction_alignment(img, np.full((96, 96), 0.3 + math.pi - 1e-4), mask)
    assert abs(a["mean_deg"] - b["mean_deg"]) < 0.1


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_noise_is_45_degrees_off(seed):
    rng = np.random.default_rng(seed)
    img = rng.random((256, 256, 3)).astype(np.float32)
    r = direction_alignment(img, np.full((256, 256), 0.3), np.ones((256, 256), bool), sigma=2.0)
    assert abs(r["mean_deg"] - 45) < 5 and abs(r["median_deg"] - 45) < 5
    assert r["coherence"] < 0.5


def test_silhouette_is_not_a_pattern():
    """A flat disc on white: its outline must not be scored as an orientation."""
    y, x = np.mgrid[0:128, 0:128]
    mask = (x - 64) ** 2 + (y - 64) ** 2 < 50 ** 2
    img = np.where(mask[..., None], stripes(0.0), 1.0).astype(np.float32)
    r = direction_alignment(img, np.zeros((128, 128)), mask)
    assert r["mean_deg"] < 2.0 and r["pixels"] > 0.8 * mask.sum()


def test_orientation_field_is_differentiable():
    img = torch.tensor(stripes(0.7)[..., 0], dtype=torch.float64, requires_grad=True)
    vec, coh, _ = orientation_field(img, None, 2.0)
    assert vec.shape == (128, 128, 2) and coh.shape == (128, 128)
    target = torch.tensor([math.cos(0.0), math.sin(0.0)], dtype=torch.float64)
    (vec - target).square().mean().backward()
    assert img.grad is not None and torch.isfinite(img.grad).all() and img.grad.abs().sum() > 0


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

    m = evaluate_run(tiny_run, n_views=4, train_views=2)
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
    assert sum(g["n"] for g in m["groups"]) == 4
    near = [a for g in m["groups"] for a in g["nearest_train_deg"]]
    assert len(near) == 4 and min(near) == pytest.approx(m["heldout_min_angle_deg"], abs=0.01)
    assert m["heldout_min_angle_deg"] > 10.0  # tiny: 8 training views, far apart
    assert {g["name"] for g in m["groups"]} <= {"far", "wide", "close-up 2x", "close-up 3x",
                                                 "close-up 4x"}
    assert all(k in m["optimized_by"] for k in ("swd_relu4_1", "nnfm", "align_dt_mean_deg"))
    # The UV seams of the texture as written and of the colour-matched start (0 = continuous).
    assert 0 <= m["texture"]["seam_rms_start"] < m["texture"]["seam_rms"] <= 3 ** 0.5
    # The lattice figure beside the painting's at the same magnification (texture_metrics).
    t = m["texture"]
    assert t["periodicity"] >= 1 and t["ref_periodicity"] >= 1
    assert t["periodicity_ratio"] == pytest.approx(t["periodicity"] / t["ref_periodicity"])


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


def test_etf_alignment_of_stripes_against_analytic_guides():
    """The ETF-based estimator: stripes along the guide ~0°, across it ~90°."""
    import math

    from sb_mitsuba.evaluate.metrics import etf_alignment

    h = w = 96
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    theta = math.radians(30.0)
    # Stripes whose lines run at 30° (image x right, y down, as the ETF measures angles).
    phase = -xx * math.sin(theta) + yy * math.cos(theta)
    img = np.repeat((0.5 + 0.5 * np.sin(2 * math.pi * phase / 8))[..., None], 3, -1)
    mask = np.zeros((h, w), bool)
    mask[8:-8, 8:-8] = True
    along = etf_alignment(img, np.full((h, w), theta, np.float32), mask)
    across = etf_alignment(img, np.full((h, w), theta + math.pi / 2, np.float32), mask)
    assert along["pixels"] > 1000
    assert along["mean_deg"] < 5.0
    assert across["mean_deg"] > 85.0


# ------------------------------------------------------------------------------------------
# Metrics no method optimizes (issue #12)
# ------------------------------------------------------------------------------------------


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


def _axial_deg(a, b):
    d = np.remainder(np.asarray(a) - np.asarray(b), np.pi)
    return np.degrees(np.minimum(d, np.pi - d))


@pytest.mark.parametrize("theta", [0.0, 0.5, 1.2, 2.6])
def test_guide_field_of_parallel_lines_is_their_direction(theta):
    from sb_mitsuba.evaluate.metrics import guide_field_structure

    h = w = 160
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    across = -x * math.sin(theta) + y * math.cos(theta)  # distance across the lines
    guide = np.where(np.abs((across / 14 + 0.5) % 1 - 0.5) * 14 < 1.2, 0.0, 1.0)
    angle, valid = guide_field_structure(guide, np.ones((h, w), bool))
    assert valid.all()
    err = _axial_deg(angle.numpy(), theta)[10:-10, 10:-10]
    assert err.mean() < 1.0 and np.percentile(err, 99) < 3.0


def test_guide_field_of_circles_is_tangent():
    """Concentric rings: the field is tangent to the circle through each pixel (analytic
    angle atan2(y, x) + 90°), away from the centre and the image border."""
    from sb_mitsuba.evaluate.metrics import guide_field_structure

    h = w = 160
    cy, cx = 79.6, 80.3
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    r = np.hypot(x - cx, y - cy)
    guide = np.where(np.abs((r / 12 + 0.5) % 1 - 0.5) * 12 < 1.2, 0.0, 1.0)
    mask = np.ones((h, w), bool)
    angle, _ = guide_field_structure(guide, mask)
    true = np.remainder(np.arctan2(y - cy, x - cx) + np.pi / 2, np.pi)
    keep = (r > 15) & (r < 70)
    err = _axial_deg(angle.numpy(), true)[keep]
    assert err.mean() < 2.0 and np.percentile(err, 99) < 5.0
    # Not the same answer for the perpendicular (radial) field.
    assert _axial_deg(angle.numpy(), true + np.pi / 2)[keep].mean() > 85.0
    # No lines: nothing is valid.
    assert not guide_field_structure(np.ones((h, w)), mask)[1].any()
