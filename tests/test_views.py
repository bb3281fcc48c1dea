import numpy as np

from sb_mitsuba.views import bounding_sphere, fibonacci_sphere, is_elongated, make_views


def test_fibonacci_sphere_is_unit_and_uniform():
    d = fibonacci_sphere(250)
    assert d.shape == (250, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    # Uniform: the mean is near the centre and each octant holds ~1/8 of the points.
    assert np.linalg.norm(d.mean(0)) < 0.02
    octant = (d[:, 0] > 0) * 4 + (d[:, 1] > 0) * 2 + (d[:, 2] > 0)
    counts = np.bincount(octant, minlength=8)
    assert counts.min() > 250 / 8 * 0.75 and counts.max() < 250 / 8 * 1.25
    # Nearest-neighbour spacing is even (no clumps), as on a Fibonacci lattice.
    dots = d @ d.T
    np.fill_diagonal(dots, -1)
    nn = np.arccos(np.clip(dots.max(1), -1, 1))
    assert nn.max() / nn.min() < 2.0


def test_views_look_at_centre_and_contain_the_object():
    rng = np.random.default_rng(1)
    verts = rng.normal(size=(500, 3)) * [1.0, 0.5, 0.3] + [2.0, -1.0, 0.5]
    v = make_views(verts, n=20, resolution=64)
    center, radius = bounding_sphere(verts)
    np.testing.assert_allclose(v.center, center)
    dist = np.linalg.norm(v.origins - center, axis=1)
    np.testing.assert_allclose(dist, dist[0])
    # The half field of view covers the bounding sphere's angular radius from every view.
    assert np.radians(v.fov / 2) >= np.arcsin(radius / dist[0])
    # Up vectors are never parallel to the view direction.
    fwd = (center - v.origins) / dist[:, None]
    assert np.abs((fwd * v.ups).sum(1)).max() < 0.995


def test_resolution_follows_the_papers_elongation_rule():
    cube = np.array([[0, 0, 0], [1, 1, 1]], float)
    stick = np.array([[0, 0, 0], [3, 1, 1]], float)
    assert not is_elongated(cube) and is_elongated(stick)
    assert make_views(cube, n=3).resolution == 512
    assert make_views(stick, n=3).resolution == 1024
    assert make_views(stick, n=3, resolution=200).resolution == 200
