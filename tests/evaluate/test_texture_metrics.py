"""Texel noise, structure and UV orientation against hand-computed values and known answers."""

import math

import numpy as np

from sb_mitsuba.evaluate import texture_metrics as tm
from sb_mitsuba.render.footprint import pixel_texel_density
from sb_mitsuba.scene import synthetic


def test_texel_noise_hand_computed():
    img = np.zeros((5, 5, 3), np.float32)
    img[2, 2] = 1.0  # one isolated bright texel: its 3x3 median is 0, everyone else's too
    assert tm.texel_noise(img) == np.float32(1.0 / 25)
    m = np.zeros((5, 5), bool)
    m[2, 2] = True
    assert tm.texel_noise(img, m) == 1.0
    assert tm.texel_noise(np.full((6, 6, 3), 0.3, np.float32)) == 0.0


def test_structure_separates_noise_from_magnified_detail():
    g = np.random.default_rng(0)
    noise = g.random((128, 128, 3)).astype(np.float32)
    assert 0.4 < tm.structure(noise) < 0.6  # uncorrelated noise averages away
    # the same noise magnified 3x (each value spans 3x3 texels) concentrates under averaging
    big = noise[:43, :43].repeat(3, 0).repeat(3, 1)
    assert tm.structure(big) > 1.5


def test_box2_mask_keeps_only_whole_blocks():
    m = np.ones((4, 4), bool)
    m[0, 0] = False
    avg, m2 = tm.box2(np.arange(16, dtype=np.float32).reshape(4, 4), m)
    assert avg.shape == (2, 2, 1) and avg[0, 0, 0] == (0 + 1 + 4 + 5) / 4
    assert m2.tolist() == [[False, True], [True, True]]


def test_pixel_texel_density_of_an_affine_uv_map():
    # uv = (0.01 x + 0.02 y, 0.03 y) on a 100x200 (HxW) texture: det = 0.01*0.03*W*H
    y, x = np.mgrid[0:8, 0:8].astype(np.float64)
    uv = np.stack([0.01 * x + 0.02 * y, 0.03 * y], -1)
    d = pixel_texel_density(uv, np.ones((8, 8), bool), (100, 200))
    np.testing.assert_allclose(d, math.sqrt(0.01 * 0.03 * 100 * 200))
    assert len(d) == 49


def test_chart_mask_of_the_plane_is_the_square_minus_the_border():
    m = tm.chart_mask(synthetic.plane_mesh(2), (32, 32))
    assert m[2:30, 2:30].all() and not m[:2].any() and not m[:, 30:].any()


def test_alignment_of_synthetic_strokes_matches_their_angle():
    for deg in (0.0, 30.0, 120.0):
        st = synthetic.stroke_style((128, 128), deg, seed=1)
        mask = np.ones((128, 128), bool)
        r = tm.alignment_report(st, mask, math.radians(deg), sigma=4)
        assert r["error_deg"] < 8 and abs(r["offset_deg"]) < 3 and r["coherence"] > 0.8, r
        assert abs((r["dominant_deg"] - deg + 90) % 180 - 90) < 3
        # measured against the perpendicular direction: 90 deg off
        q = tm.alignment_report(st, mask, math.radians(deg + 90), sigma=4)
        assert abs(abs(q["offset_deg"]) - 90) < 3 and q["error_deg"] > 80, q
    noise = np.random.default_rng(0).random((128, 128, 3)).astype(np.float32)
    r = tm.alignment_report(noise, np.ones((128, 128), bool), 0.3, sigma=4)
    assert 40 < r["error_deg"] < 50 and r["coherence"] < 0.1


def test_guide_angles_from_image_match_the_analytic_ones():
    for deg in (0.0, 30.0, 150.0):
        th = tm.guide_angles_from_image(synthetic.line_guide(128, deg), sigma=8)
        assert np.median(tm.axial_difference_deg(th, math.radians(deg))) < 3
    th = tm.guide_angles_from_image(synthetic.circle_guide(128), sigma=6)
    err = tm.axial_difference_deg(th, synthetic.circle_angles(128))
    assert np.median(err) < 5


def test_noise_report_ratios():
    st = synthetic.stroke_style((64, 64), 0.0)
    m = np.zeros((64, 64), bool)
    m[2:-2, 2:-2] = True  # the reference's own 2-texel border erosion
    r = tm.noise_report(st, m, st)
    assert r["noise_ratio"] == 1.0 and r["structure_ratio"] == 1.0
    r = tm.noise_report(np.clip(st + 0.1 * (np.indices((64, 64)).sum(0) % 2)[..., None], 0, 1),
                        m, st)
    assert r["noise_ratio"] > 2 and r["structure_ratio"] < 0.5


def test_partial_style_reference_is_its_masked_part():
    # A painting that is flat paper on the left and strokes on the right, and a partial style
    # on the right half: the reference noise is that of the strokes, not diluted by the paper.
    st = synthetic.stroke_style((64, 64), 0.0)
    painting = st.copy()
    painting[:, :32] = 0.8
    right = np.zeros((64, 64), bool)
    right[:, 32:] = True
    m = tm.reference_mask((64, 64), right)
    assert not m[:, :34].any() and m[2:-2, 34:-2].all()  # eroded by CHART_EROSION on each side
    whole = tm.noise_report(st, right, painting)
    part = tm.noise_report(st, right, painting, m)
    assert part["ref_noise"] > 1.3 * whole["ref_noise"]
    assert part["noise_ratio"] < 0.8 * whole["noise_ratio"]
    # a mask of another shape is resampled to the reference's
    assert (tm.reference_mask((64, 64), right[::2, ::2]) == m).all()


def dot_lattice(n: int, period: float, angle_deg: float, amp: float, noise: float,
                seed: int = 0) -> np.ndarray:
    """(n, n, 3) grey 0.4 + Gaussian dots (σ = 0.15 period) on a square lattice of ``period``
    texels turned by ``angle_deg``, plus white noise of std ``noise``, clipped to [0, 1]."""
    g = np.random.default_rng(seed)
    y, x = np.mgrid[:n, :n].astype(np.float64)
    a = math.radians(angle_deg)
    u = (x * math.cos(a) + y * math.sin(a)) / period
    v = (-x * math.sin(a) + y * math.cos(a)) / period
    dots = np.exp(-((u - np.round(u)) ** 2 + (v - np.round(v)) ** 2) / (2 * 0.15 ** 2))
    img = 0.4 + amp * dots + noise * g.standard_normal((n, n))
    return np.clip(np.repeat(img[..., None], 3, -1), 0, 1).astype(np.float32)


def test_periodicity_finds_a_lattice_of_dots_not_noise_nor_a_painting():
    from sb_mitsuba.scene.imageio import load_image

    noise = tm.periodicity(np.random.default_rng(1).random((256, 256, 3)).astype(np.float32))
    painting = tm.periodicity(tm.style_as_seen(load_image("scenes/styles/starry_night.jpg"), 384))
    square = tm.periodicity(dot_lattice(256, 4.0, 0.0, 0.3, 0.05))  # the feature stride
    turned = tm.periodicity(dot_lattice(256, 4.5, 20.0, 0.2, 0.05))  # off the FFT's bins
    assert 1.0 <= noise < 6.0, noise  # white noise: ~3.9
    assert 6.0 < painting < 30.0, painting  # The Starry Night's strokes: ~14.6
    assert square > 20 * noise and square > 5 * painting, (square, noise, painting)  # ~143
    assert turned > 10 * noise and turned > 3 * painting, (turned, noise, painting)  # ~59
    # a lattice coarser than the band (20 texels > max_period 12) is no lattice of the grid
    assert tm.periodicity(dot_lattice(256, 20.0, 0.0, 0.3, 0.05)) < 6.0


def test_periodicity_counts_only_the_tiles_inside_the_mask():
    img = np.random.default_rng(2).random((256, 256, 3)).astype(np.float32)
    img[:, 128:] = dot_lattice(256, 4.0, 0.0, 0.3, 0.05)[:, 128:]
    left = np.zeros((256, 256), bool)
    left[:, :128] = True
    assert tm.periodicity(img, left) < 6.0
    assert tm.periodicity(img, ~left) > 100.0
    assert math.isnan(tm.periodicity(img, np.zeros((256, 256), bool)))
    assert math.isnan(tm.periodicity(img[:60, :60]))  # smaller than one tile
    # holes in the mask (a chart's gutter) are the tile's mean, not an edge
    flat = (0.6 + 0.01 * np.random.default_rng(3).standard_normal((256, 256))).astype(np.float32)
    holes = np.ones((256, 256), bool)
    holes[:, np.arange(256) % 32 < 3] = False  # 61 of every 64 texels: every tile is used
    assert tm.periodicity(flat, holes) < 6.0
