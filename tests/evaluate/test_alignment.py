"""Alignment metrics (evaluate/alignment.py): stripes along a guide score near 0°, noise near
45°, and the guide field without the ETF follows parallel lines and circles."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sb_mitsuba.evaluate.alignment import (
    direction_alignment,
    etf_alignment,
    guide_field_structure,
)
from sb_mitsuba.flow.orientation import orientation_field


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


def test_etf_alignment_of_stripes_against_analytic_guides():
    """The ETF-based estimator: stripes along the guide ~0°, across it ~90°."""
    import math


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


def _axial_deg(a, b):
    d = np.remainder(np.asarray(a) - np.asarray(b), np.pi)
    return np.degrees(np.minimum(d, np.pi - d))


@pytest.mark.parametrize("theta", [0.0, 0.5, 1.2, 2.6])
def test_guide_field_of_parallel_lines_is_their_direction(theta):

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
