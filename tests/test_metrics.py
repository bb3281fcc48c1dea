"""Metrics (issue #6): direction alignment on synthetic stripes, and evaluate_run on a tiny run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from sb_mitsuba.metrics import direction_alignment
from sb_mitsuba.orientation import orientation_field
from sb_mitsuba.views import heldout_views

SCENES = Path(__file__).resolve().parents[1] / "scenes"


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


def test_heldout_views_differ_from_training_views(spot):
    from sb_mitsuba.metrics import _min_angle_deg
    from sb_mitsuba.views import make_views

    for n in (8, 16, 64):
        train = make_views(spot.mesh.vertices, n, 64)
        held = heldout_views(spot.mesh.vertices, 16, 64)
        assert _min_angle_deg(held, train) > 1.0
        assert np.allclose(np.linalg.norm(held.origins - held.center, axis=1),
                           np.linalg.norm(train.origins - train.center, axis=1)[0])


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
    from sb_mitsuba.metrics import evaluate_run

    m = evaluate_run(tiny_run, n_views=4, train_views=2)
    saved = json.loads((tiny_run / "run.json").read_text())
    assert saved["metrics"]["heldout"] == pytest.approx(m["heldout"], nan_ok=True)
    assert saved["status"] == "done"  # the rest of run.json is kept
    h = m["heldout"]
    for k in ("align_mean_deg", "align_median_deg", "align_mean_deg_before", "nnfm", "gram",
              "content", "content_cm"):
        assert k in h and math.isfinite(h[k]), k
    assert 0 <= h["align_mean_deg"] <= 90 and 0 <= h["align_median_deg"] <= 90
    assert 0 < h["nnfm"] <= 2 and h["gram"] > 0
    assert 0 <= h["content_cm"] <= 1 and 0 <= h["content"] <= 1
    assert "train" in m and m["heldout_min_angle_deg"] > 1.0


def test_cli_eval_prints_and_stores(tiny_run, capsys):
    from sb_mitsuba.cli import main

    assert main(["eval", str(tiny_run), "--views", "2"]) == 0
    out = capsys.readouterr().out
    assert "align_mean_deg" in out and "nnfm" in out
    assert json.loads((tiny_run / "run.json").read_text())["metrics"]["n_views"] == 2


def test_evaluate_run_refuses_a_non_run(tmp_path):
    from sb_mitsuba.errors import InputError
    from sb_mitsuba.metrics import evaluate_run

    with pytest.raises(InputError, match="not a finished run"):
        evaluate_run(tmp_path)


def test_etf_alignment_of_stripes_against_analytic_guides():
    """The ETF-based estimator: stripes along the guide ~0°, across it ~90°."""
    import math

    from sb_mitsuba.metrics import etf_alignment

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
