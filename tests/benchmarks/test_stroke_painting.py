"""benchmarks/stroke_painting.py: one painting at two resolutions, the larger with detail the
smaller cannot hold."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import stroke_painting  # noqa: E402

from sb_mitsuba.scene.imageio import load_image, resize_image  # noqa: E402


def high_pass(img: np.ndarray) -> float:
    """Mean |image - its 3x3 box blur| of the grey image: the detail at the pixel scale."""
    from scipy.ndimage import uniform_filter

    g = img.mean(2)
    return float(np.abs(g - uniform_filter(g, 3)).mean())


def test_the_large_painting_has_detail_its_small_copy_loses_and_is_reproducible():
    src = load_image("scenes/styles/starry_night.jpg")[::4, ::4]  # 128 x 80
    big = stroke_painting.paint(src, 512, 300)
    assert big.shape == (320, 512, 3) and big.dtype == np.float32
    assert 0.0 <= big.min() and big.max() <= 1.0
    assert np.array_equal(big, stroke_painting.paint(src, 512, 300))
    small = resize_image(big, (80, 128))
    blown_up = resize_image(small, big.shape[:2])
    # the strokes' edges and bristles: several times the pixel-scale detail of the copy 4x
    # smaller blown up again, and more than the ground they are painted on
    assert high_pass(big) > 3 * high_pass(blown_up)
    ground = resize_image(resize_image(resize_image(src, (320, 512)), (20, 32)), (320, 512))
    assert high_pass(big) > 3 * high_pass(ground)


def test_strokes_run_along_the_source_s_edges():
    yy, xx = np.mgrid[0:64, 0:64]
    stripes = np.repeat((0.5 + 0.4 * np.sin(xx / 3.0))[..., None], 3, 2)  # vertical edges
    theta = stroke_painting.flow_field(stripes.mean(2), sigma=2.0)
    # along the stripes: the angle is ±90° (rows), not 0 (across)
    assert np.median(np.abs(np.cos(theta[8:-8, 8:-8]))) < 0.1
