"""UV charts: the texels inside the mesh's UV triangles (scene/charts.py)."""

import dataclasses

from sb_mitsuba.scene.charts import chart_texels
from sb_mitsuba.scene.synthetic import plane_mesh


def test_plane_chart_is_every_texel_and_a_triangle_half():
    """The UV plane covers the whole texture; with every other triangle dropped, half."""
    mesh = plane_mesh(4)
    assert chart_texels(mesh, (32, 32)).all()
    half = dataclasses.replace(mesh, faces=mesh.faces[::2].copy())
    m = chart_texels(half, (32, 32))
    assert 0.4 < m.mean() < 0.6


def test_chart_is_remembered_per_mesh_and_shape(spot):
    """A second call returns the same mask as a new array (changing it does not change the
    next answer); another shape or another mesh is rasterised again."""
    a = chart_texels(spot.mesh, (128, 128))
    a[:] = False
    b = chart_texels(spot.mesh, (128, 128))
    assert 0.3 < b.mean() < 0.95 and b is not a
    wide = chart_texels(spot.mesh, (64, 128))
    assert wide.shape == (64, 128)
    moved = dataclasses.replace(spot.mesh, uvs=spot.mesh.uvs * 0.5)
    assert chart_texels(moved, (128, 128)).mean() < 0.5 * b.mean()


def test_the_chart_is_the_surface_points_mask(spot):
    """chart_texels rasterises a MeshData's UVs (v down) itself: the same texels as
    texel_surface_points of its trimesh (OBJ's v up), on a mesh whose charts are not
    symmetric, so a flipped v would show."""
    from sb_mitsuba.scene.charts import texel_surface_points

    _, want = texel_surface_points(spot.mesh.to_trimesh(), 200)
    got = chart_texels(dataclasses.replace(spot.mesh), (200, 200))
    assert got.shape == want.shape and (got == want).all()
    assert (want != want[::-1]).mean() > 0.05
