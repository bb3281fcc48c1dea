import numpy as np
import pytest

from sb_mitsuba.scene.views import bounding_sphere, fibonacci_sphere, is_elongated, make_views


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


# ------------------------------------------------------------------------------------------
# Held-out views (issue 12 item 2)
# ------------------------------------------------------------------------------------------


def _spot_like_vertices():
    rng = np.random.default_rng(3)
    return rng.normal(size=(400, 3)) * [0.6, 0.4, 0.9] + [0.1, 0.3, -0.2]


def test_heldout_cameras_sit_in_the_gaps_of_the_training_set():
    from sb_mitsuba.scene.views import heldout_view_groups, view_directions

    verts = _spot_like_vertices()
    for n_train in (8, 64, 250):
        train = make_views(verts, n_train, 64)
        for n in (4, 16):
            # Mean spacing of training and held-out cameras together: half of it is as far
            # from every training camera as n more cameras can all be (preview, 64 + 16
            # views: 11.4 deg; paper, 250 + 16: 6.2 deg).
            spacing = np.degrees(np.sqrt(4 * np.pi / (n_train + n)))
            groups = heldout_view_groups(verts, train, n)
            assert sum(len(g) for g in groups) == n
            for g in groups:
                # Reported angles are the real ones, and none is near a training camera.
                d = view_directions(g.views)
                cos = np.clip(d @ view_directions(train).T, -1, 1)
                np.testing.assert_allclose(g.nearest_train_deg,
                                           np.degrees(np.arccos(cos.max(1))), atol=1e-9)
                assert g.nearest_train_deg.min() > 0.5 * spacing, (n_train, n, g.name)
            # The held-out cameras are spread too: no two share a direction.
            all_d = np.concatenate([view_directions(g.views) for g in groups])
            dots = all_d @ all_d.T
            np.fill_diagonal(dots, -1)
            assert np.degrees(np.arccos(dots.max())) > 0.3 * spacing


def test_heldout_groups_differ_in_distance_field_of_view_and_up():
    from sb_mitsuba.scene.views import heldout_view_groups

    verts = _spot_like_vertices()
    train = make_views(verts, 64, 64)
    center, radius = bounding_sphere(verts)
    groups = heldout_view_groups(verts, train, 16)
    names = [g.name for g in groups]
    assert names == ["far", "wide", "close-up 2x", "close-up 3x", "close-up 4x"]
    d_train = np.linalg.norm(train.origins - center, axis=1) / radius
    for g in groups:
        dist = np.linalg.norm(g.views.origins - center, axis=1) / radius
        np.testing.assert_allclose(dist, g.distance)
        assert np.abs(dist - d_train[0]).min() > 0.5  # another distance
        assert abs(g.views.fov - train.fov) > 5.0  # another field of view
        assert g.views.resolution == train.resolution
        # Every camera sees the whole bounding sphere unless it is a close-up.
        if g.magnification < 1.5:
            assert np.radians(g.views.fov / 2) >= np.arcsin(1.0 / g.distance)
        # Up vectors: unit, perpendicular to the view axis, rolled by the stated angle away
        # from the training convention (world y projected on the image plane).
        fwd = (center - g.views.origins) / np.linalg.norm(center - g.views.origins, axis=1,
                                                          keepdims=True)
        ups = g.views.ups
        np.testing.assert_allclose(np.linalg.norm(ups, axis=1), 1.0, atol=1e-12)
        assert np.abs((ups * fwd).sum(1)).max() < 1e-9
        y = np.array([0.0, 1.0, 0.0]) - fwd[:, 1:2] * fwd
        y /= np.linalg.norm(y, axis=1, keepdims=True)
        roll = np.degrees(np.arccos(np.clip((ups * y).sum(1), -1, 1)))
        np.testing.assert_allclose(roll, np.abs(g.roll_deg), atol=1e-6)
        assert np.abs(g.roll_deg).min() > 10.0
    assert [g.magnification for g in groups[2:]] == [2.0, 3.0, 4.0]


def test_closeup_magnification_is_measured_on_a_render(variant):
    """A square through the centre, facing a close-up camera (or a *texel 1:1* one, here at
    m = 2.5): its UVs change m times slower per pixel than from a training camera (same
    direction, same resolution)."""
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.scene import MeshData
    from sb_mitsuba.scene.views import TEXEL_GROUP, Views, heldout_view_groups, view_directions

    res = 96
    corners = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    train = make_views(corners, 8, res)
    groups = heldout_view_groups(corners, train, 10, texel_magnification=2.5)
    assert groups[-1].name == TEXEL_GROUP and groups[-1].magnification == 2.5
    for g in groups:
        if not (g.name.startswith("close-up") or g.name == TEXEL_GROUP):
            continue
        dirv, up = view_directions(g.views)[0], g.views.ups[0]
        side = np.cross(up, dirv)
        # The same square (same bounding sphere), turned to face this camera.
        verts = corners[:, :1] * side + corners[:, 1:2] * up
        mesh = MeshData(verts.astype(np.float32), np.array([[0, 1, 2], [0, 2, 3]], np.int32),
                        ((corners[:, :2] + 1) / 2).astype(np.float32))
        center, radius = bounding_sphere(verts)
        ref = Views((center + dirv * radius * 2.5)[None], up[None], center, train.fov, res)
        close = g.views.subset([0])
        steps = []
        for v in (ref, close):
            fr = render_fragments(mesh, v)
            uv, m = fr.uv(0).numpy().astype(np.float64), fr.mask(0).numpy()
            c = slice(res // 2 - 8, res // 2 + 8)
            assert m[c, c].all()
            du = np.abs(np.diff(uv[c, c, 0], axis=1)).mean() + np.abs(
                np.diff(uv[c, c, 1], axis=1)).mean()
            dv = np.abs(np.diff(uv[c, c, 0], axis=0)).mean() + np.abs(
                np.diff(uv[c, c, 1], axis=0)).mean()
            steps.append(du + dv)
        assert abs(steps[0] / steps[1] - g.magnification) < 0.05 * g.magnification, (
            g.name, steps[0] / steps[1])


def test_texel_group_repeats_the_4x_cameras_at_the_given_magnification():
    """``texel_magnification=m`` appends *texel 1:1*: the 4× close-ups' directions, rolls and
    distance, with the field of view that magnifies the centre plane m times (the relation
    of ViewGroup.magnification), and leaves the five groups as they were."""
    from sb_mitsuba.scene.views import (
        TEXEL_GROUP,
        TEXEL_GROUP_REPEATS,
        heldout_view_groups,
        view_directions,
    )

    verts = _spot_like_vertices()
    train = make_views(verts, 64, 64)
    center, radius = bounding_sphere(verts)
    d_t = np.linalg.norm(train.origins[0] - center) / radius
    base = heldout_view_groups(verts, train, 16)
    for m in (2.37, 1.2, 0.8, 6.0):
        groups = heldout_view_groups(verts, train, 16, texel_magnification=m)
        assert [g.name for g in groups] == [g.name for g in base] + [TEXEL_GROUP]
        for a, b in zip(base, groups[:-1], strict=True):  # the five groups are untouched
            assert (a.name, a.distance, a.magnification, a.views.fov, a.views.resolution,
                    a.repeats) == (b.name, b.distance, b.magnification, b.views.fov,
                                   b.views.resolution, None)
            for x, y in ((a.views.origins, b.views.origins), (a.views.ups, b.views.ups),
                         (a.roll_deg, b.roll_deg), (a.nearest_train_deg, b.nearest_train_deg)):
                np.testing.assert_array_equal(x, y)
        t, four = groups[-1], next(g for g in groups if g.name == "close-up 4x")
        assert t.repeats == TEXEL_GROUP_REPEATS == four.name
        assert t.magnification == m and t.distance == four.distance == 1.8
        np.testing.assert_allclose(view_directions(t.views), view_directions(four.views),
                                   atol=1e-12)
        np.testing.assert_allclose(t.views.origins, four.views.origins, atol=1e-12)
        np.testing.assert_allclose(t.views.ups, four.views.ups, atol=1e-12)
        np.testing.assert_array_equal(t.roll_deg, four.roll_deg)
        np.testing.assert_array_equal(t.nearest_train_deg, four.nearest_train_deg)
        assert t.views.resolution == train.resolution
        # Its field of view magnifies the centre plane m times, as the 4x one does 4 times.
        half, half_t = np.radians(t.views.fov / 2), np.radians(train.fov / 2)
        assert d_t * np.tan(half_t) / (t.distance * np.tan(half)) == pytest.approx(m, rel=1e-9)
        assert np.tan(np.radians(four.views.fov / 2)) * 4.0 == pytest.approx(
            np.tan(half) * m, rel=1e-9)
    # No magnification (or none measurable): no group; no 4x cameras (n < 5): none either.
    for m in (None, float("nan"), 0.0):
        assert [g.name for g in heldout_view_groups(verts, train, 16, texel_magnification=m)] \
            == [g.name for g in base]
    assert TEXEL_GROUP not in [g.name for g in heldout_view_groups(verts, train, 4,
                                                                   texel_magnification=2.0)]
