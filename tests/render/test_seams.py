"""UV seams (seams.py): which edges are seams, the seam term's value and gradient, and that a
run with it on leaves the two sides of spot's seams closer in colour than a run without."""

import numpy as np
import pytest
import torch

from sb_mitsuba.render.seams import (
    continue_across,
    gutter_map,
    seam_difference,
    seam_edges,
    seam_loss,
    seam_samples,
)
from sb_mitsuba.scene.scene import MeshData
from sb_mitsuba.scene.synthetic import plane_mesh


def two_islands() -> MeshData:
    """Two unit quads side by side in 3D (x ∈ [0, 1] and [1, 2]) sharing the edge x = 1, the
    left one at u ∈ [0, 0.4] of the texture, the right one at u ∈ [0.6, 1] (its copy of the
    shared edge at u = 0.6): one seam, two surface points long."""
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],  # left island
                      [1, 0, 0], [2, 0, 0], [2, 1, 0], [1, 1, 0]], np.float32)  # right
    uvs = np.array([[0, 1], [0.4, 1], [0.4, 0], [0, 0],
                    [0.6, 1], [1, 1], [1, 0], [0.6, 0]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], np.int32)
    normals = np.tile(np.array([0, 0, 1], np.float32), (8, 1))
    return MeshData(verts, faces, uvs, normals)


def test_a_mesh_without_split_vertices_has_no_seam():
    ua, ub, _, _ = seam_edges(plane_mesh(4))
    assert ua.shape == (0, 2, 2) and ub.shape == (0, 2, 2)


def test_the_shared_edge_of_two_islands_is_the_one_seam_with_its_ends_paired():
    ua, ub, ia, ib = seam_edges(two_islands())
    assert ua.shape == (1, 2, 2)
    assert np.allclose(ia, [[0.0, 1.0]]) or np.allclose(ia, [[0.0, 0.0]])  # left's 3rd corner
    assert np.allclose(ib, [[1.0, 1.0]]) or np.allclose(ib, [[1.0, 0.0]])
    # the same surface points, in the same order, in each island: (1, 0, 0) then (1, 1, 0)
    got = sorted(np.round(np.concatenate([ua[0], ub[0]], axis=1), 6).tolist())
    assert got == [[0.4, 0.0, 0.6, 0.0], [0.4, 1.0, 0.6, 1.0]]


def test_samples_run_along_the_seam_at_the_texel_spacing_asked_for():
    pa, pb = seam_samples(two_islands(), (10, 10), per_texel=2.0, inset=0.0)
    assert len(pa) == 20  # the edge is 10 texels long
    assert np.allclose(pa[:, 0], 0.4) and np.allclose(pb[:, 0], 0.6)
    assert np.allclose(pa[:, 1], pb[:, 1])  # v is shared by the two copies here
    assert np.allclose(np.sort(pa[:, 1]), (np.arange(20) + 0.5) / 20, atol=1e-6)


def test_inset_samples_move_into_their_own_island():
    """1.5 texels of a 10-wide texture: the left copy to u = 0.25, the right one to 0.75."""
    pa, pb = seam_samples(two_islands(), (10, 10), inset=1.5)
    assert np.allclose(pa[:, 0], 0.25, atol=1e-6) and np.allclose(pb[:, 0], 0.75, atol=1e-6)


def test_the_seam_term_of_two_flat_islands_is_their_squared_colour_difference():
    tex = np.zeros((10, 10, 3), np.float32)
    tex[:, :5] = [0.2, 0.4, 0.6]  # the left island and everything its bilinear taps read
    tex[:, 5:] = [0.5, 0.4, 0.1]
    pa, pb = seam_samples(two_islands(), (10, 10), inset=0.0)
    got = float(seam_loss(torch.from_numpy(tex), torch.from_numpy(pa), torch.from_numpy(pb)))
    assert got == pytest.approx(0.3 ** 2 + 0.0 + 0.5 ** 2, rel=1e-5)
    assert seam_difference(tex, two_islands()) == pytest.approx(np.sqrt(0.34), rel=1e-5)


def test_the_seam_term_gradient_matches_central_differences(central_difference, rng):
    tex = rng.uniform(0, 1, (10, 10, 3)).astype(np.float32)
    pa, pb = (torch.from_numpy(x) for x in seam_samples(two_islands(), (10, 10), inset=0.0))
    t = torch.tensor(tex, dtype=torch.float64, requires_grad=True)
    seam_loss(t, pa, pb).backward()
    for r, c, ch in [(3, 3, 0), (7, 4, 1), (2, 6, 2), (5, 5, 0)]:
        fd = central_difference(lambda x: seam_loss(x.double(), pa, pb), tex.astype(np.float64),
                                r, c, ch, 1e-4)
        assert float(t.grad[r, c, ch]) == pytest.approx(fd, rel=1e-4, abs=1e-9)
    assert float(t.grad[:, :3].abs().sum()) == 0.0  # texels no seam point reads


def test_the_gutter_beyond_a_seam_continues_the_other_island():
    """Two islands of one surface x ∈ [0, 2], the texture a ramp in x painted on each (left at
    u ∈ [0, 0.4], right at [0.6, 1]) and the gutter between them a wrong colour: after
    continue_across the gutter texels next to each island hold the ramp continued across the
    seam (the other island's values), and a lookup on the border agrees on both sides."""
    n = 20
    mesh = two_islands()
    u = (np.arange(n) + 0.5) / n
    x = np.where(u < 0.5, u / 0.4, 1 + (u - 0.6) / 0.4)  # surface x of each column's centre
    tex = np.repeat(np.stack([x / 2, 1 - x / 2, np.full(n, 0.5)], 1)[None], n, 0)
    tex = tex.astype(np.float32)
    tex[:, 8:10] = [1.0, 0.0, 1.0]  # the gutter, u ∈ [0.4, 0.6]: each half a wrong colour
    tex[:, 10:12] = [0.0, 1.0, 0.0]
    out = continue_across(tex, mesh, band=2)
    np.testing.assert_array_equal(out[:, :8], tex[:, :8])  # the islands are kept
    np.testing.assert_array_equal(out[:, 12:], tex[:, 12:])
    # columns 8, 9 lie 0.5, 1.5 texels beyond the left island: x = 1 + 0.5/8, 1 + 1.5/8
    np.testing.assert_allclose(out[:, 8:10, 0], np.tile([(1 + 0.5 / 8) / 2,
                                                         (1 + 1.5 / 8) / 2], (n, 1)), atol=1e-5)
    np.testing.assert_allclose(out[:, 10:12, 0], np.tile([(1 - 1.5 / 8) / 2,
                                                          (1 - 0.5 / 8) / 2], (n, 1)), atol=1e-5)
    assert seam_difference(tex, mesh, inset=0.0) > 0.5
    assert seam_difference(out, mesh, inset=0.0) < 0.02
    # One gutter map serves every texture of that shape: the same result for another texture.
    gm = gutter_map(mesh, (n, n), band=2)
    assert set(np.unique(gm.cols)) == {8, 9, 10, 11}
    other = tex[:, ::-1].copy()
    np.testing.assert_array_equal(continue_across(other, gutter=gm),
                                  continue_across(other, mesh, band=2))
    with pytest.raises(ValueError, match="expected 40x20"):
        continue_across(np.zeros((n, 2 * n, 3), np.float32), gutter=gm)


def test_gutter_map_cached_is_the_map_built(spot, tmp_path):
    """The cached gutter map is the one built, for this mesh and shape only; a damaged entry
    is built again."""
    built = gutter_map(spot.mesh, (256, 256))
    first = gutter_map(spot.mesh, (256, 256), cache_dir=tmp_path)
    (entry,) = tmp_path.glob("gutter-*.npz")
    again = gutter_map(spot.mesh, (256, 256), cache_dir=tmp_path)  # loaded
    for g in (first, again):
        assert g.shape == built.shape
        np.testing.assert_array_equal(g.rows, built.rows)
        np.testing.assert_array_equal(g.cols, built.cols)
        np.testing.assert_array_equal(g.uv, built.uv)
    other = gutter_map(spot.mesh, (128, 128), cache_dir=tmp_path)
    assert len(list(tmp_path.glob("gutter-*.npz"))) == 2
    np.testing.assert_array_equal(other.rows, gutter_map(spot.mesh, (128, 128)).rows)
    entry.write_bytes(entry.read_bytes()[:100])
    np.testing.assert_array_equal(gutter_map(spot.mesh, (256, 256), cache_dir=tmp_path).uv,
                                  built.uv)


def test_spots_texture_is_continuous_across_its_seams(spot):
    """The input's two sides of each seam agree (the pairing is right): an RMS difference far
    below that of a result without the seam term (0.20 for `make demo`, docs/DESIGN.md)."""
    assert len(seam_edges(spot.mesh)[0]) > 100
    assert seam_difference(spot.texture, spot.mesh, inset=0.0) < 0.01


#: Bound on the RMS seam difference of the written texture, one texel into each island, for
#: the run below: 0.230 without the seam term, 0.102 with it (AMD EPYC, AVX2).
SEAM_BOUND = 0.15
#: On the border itself (inset 0) of the same run's texture written at 512²: 0.092 with the
#: gutter padded from its own island, 0.034 continued across the seams from the other island
#: (``final_texture(..., scene)``, ``seams.continue_across``).
BORDER_BOUND = 0.06


@pytest.mark.parametrize("weight", [0.0, 1.0])
def test_a_run_with_the_seam_term_closes_spots_seams(spot, tmp_path, weight):
    from sb_mitsuba.config import make_config
    from sb_mitsuba.optim.optimize import Style, stylize
    from sb_mitsuba.outputs.outputs import final_texture
    from sb_mitsuba.scene.imageio import load_image

    cfg = make_config("tiny", iterations=30, scales=1, n_views=24, render_size=128,
                      seam_weight=weight)
    res = stylize(spot, [Style(load_image("scenes/styles/starry_night.jpg"))], cfg,
                  cache_dir=tmp_path)
    written = final_texture(res.texture, res.used, (cfg.texture_size,) * 2, spot)
    diff = seam_difference(written, spot.mesh)
    if weight == 0:
        assert diff > SEAM_BOUND  # the break the term is there for
    else:
        assert diff < SEAM_BOUND
        # Written at 512² as a run writes at the input's resolution, above the optimized one.
        bare = final_texture(res.texture, res.used, (512, 512))
        continued = final_texture(res.texture, res.used, (512, 512), spot)
        assert seam_difference(bare, spot.mesh, inset=0.0) > BORDER_BOUND
        assert seam_difference(continued, spot.mesh, inset=0.0) < BORDER_BOUND
