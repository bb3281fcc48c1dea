"""Tests of sb_mitsuba.scene.scene: scene XML with bitmap references, bare meshes, missing UVs and
several shapes (the inputs a user can get wrong, each refused with one clear message)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from sb_mitsuba.errors import InputError
from sb_mitsuba.scene.scene import load_scene

QUAD_OBJ = """v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
{vt}f {f1}
f {f2}
"""


def write_quad(path, uvs: bool = True, mtl: str | None = None) -> None:
    vt = "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n" if uvs else ""
    f1, f2 = ("1/1 2/2 3/3", "1/1 3/3 4/4") if uvs else ("1 2 3", "1 3 4")
    head = f"mtllib {mtl}\nusemtl M\n" if mtl else ""
    path.write_text(head + QUAD_OBJ.format(vt=vt, f1=f1, f2=f2))


def write_png(path, rgb, size=(8, 8)) -> None:
    Image.fromarray(np.full((*size, 3), rgb, np.uint8)).save(path)


@pytest.fixture()
def assets(tmp_path):
    write_quad(tmp_path / "quad.obj")
    write_png(tmp_path / "tex.png", (255, 0, 0))
    write_png(tmp_path / "guide.png", (0, 0, 0), size=(4, 4))  # resampled to the texture
    write_png(tmp_path / "mask.png", (255, 255, 255))
    return tmp_path


def shape_xml(name: str = "quad.obj", reflectance: str = "") -> str:
    return (f'<shape type="obj"><string name="filename" value="{name}"/>'
            f'<bsdf type="diffuse">{reflectance}</bsdf></shape>')


BITMAP = ('<texture type="bitmap" name="reflectance">'
          '<string name="filename" value="tex.png"/></texture>')


def test_xml_with_bitmap_references(assets, variant):
    (assets / "s.xml").write_text(
        '<scene version="3.0.0">'
        '<texture type="bitmap" id="albedo"><string name="filename" value="tex.png"/></texture>'
        '<texture type="bitmap" id="guide"><string name="filename" value="guide.png"/></texture>'
        '<texture type="bitmap" id="style_mask"><string name="filename" value="mask.png"/>'
        '</texture>' + shape_xml(reflectance='<ref name="reflectance" id="albedo"/>')
        + "</scene>")
    sc = load_scene(assets / "s.xml")
    assert sc.texture.shape == (8, 8, 3)
    np.testing.assert_allclose(sc.texture[0, 0], [1.0, 0.0, 0.0])
    assert sc.guide.shape == (8, 8) and float(sc.guide.max()) == 0.0  # resampled, still black
    assert sc.style_mask.shape == (8, 8, 3)
    assert any("guidance texture" in n and "resampled" in n for n in sc.notices)
    assert sc.mesh.faces.shape == (2, 3) and sc.mesh.uvs.shape[1] == 2
    assert set(sc.hashes) == {"texture", "guide", "style_mask"}


def test_xml_with_inline_bitmap_and_texture_override(assets, variant):
    (assets / "s.xml").write_text('<scene version="3.0.0">' + shape_xml(reflectance=BITMAP)
                                  + "</scene>")
    sc = load_scene(assets / "s.xml")
    assert sc.guide is None and sc.style_mask is None
    np.testing.assert_allclose(sc.texture[0, 0], [1.0, 0.0, 0.0])
    write_png(assets / "blue.png", (0, 0, 255))
    sc = load_scene(assets / "s.xml", texture=assets / "blue.png")
    np.testing.assert_allclose(sc.texture[0, 0], [0.0, 0.0, 1.0])


def test_bare_mesh_finds_its_mtl_texture(assets, variant):
    (assets / "m.mtl").write_text("newmtl M\nmap_Kd tex.png\n")
    write_quad(assets / "withmtl.obj", mtl="m.mtl")
    sc = load_scene(assets / "withmtl.obj")
    np.testing.assert_allclose(sc.texture[0, 0], [1.0, 0.0, 0.0])
    with pytest.raises(InputError, match="--texture"):
        load_scene(assets / "quad.obj")  # no material, no texture: says how to give one
    assert load_scene(assets / "quad.obj", texture=assets / "tex.png").texture.shape == (8, 8, 3)


def test_mesh_without_uvs_is_refused(assets, variant):
    write_quad(assets / "nouv.obj", uvs=False)
    with pytest.raises(InputError, match="(?i)uv") as e:
        load_scene(assets / "nouv.obj", texture=assets / "tex.png")
    assert "--unwrap" in str(e.value)
    (assets / "s.xml").write_text('<scene version="3.0.0">'
                                  + shape_xml("nouv.obj", BITMAP) + "</scene>")
    with pytest.raises(InputError, match="(?i)uv"):
        load_scene(assets / "s.xml")


def test_two_shapes_sharing_a_texture_are_stylized_together(assets, variant):
    """Two shapes with the same texture file: one texture, both meshes, nothing packed."""
    write_quad(assets / "quad2.obj")
    (assets / "s.xml").write_text('<scene version="3.0.0">' + shape_xml("quad.obj", BITMAP)
                                  + shape_xml("quad2.obj", BITMAP) + "</scene>")
    scene = load_scene(assets / "s.xml")
    single = load_scene(assets / "quad.obj", texture=assets / "tex.png")
    assert len(scene.parts) == 1 and scene.parts[0].shapes == ("shape0", "shape1")
    assert np.array_equal(scene.texture, single.texture)
    assert len(scene.mesh.faces) == 2 * len(single.mesh.faces)
    assert np.allclose(scene.mesh.uvs, np.concatenate([single.mesh.uvs] * 2))
    assert scene.mesh.occluders is None


def test_bitmap_filter_and_wrap_are_read_and_checked(assets, variant):
    """The reflectance bitmap's ``filter_type``/``wrap_mode`` (inline, by reference, through
    a ``$`` default) are read once; Mitsuba's defaults where absent; a value Mitsuba does not
    know is refused with expected-vs-actual before Mitsuba sees it."""
    def bitmap(*settings: str) -> str:
        return BITMAP.replace("</texture>", "".join(
            f'<string name="{k}" value="{v}"/>' for k, v in zip(settings[::2], settings[1::2],
                                                                 strict=True)) + "</texture>")

    def scene(body: str, head: str = ""):
        (assets / "s.xml").write_text(f'<scene version="3.0.0">{head}{body}</scene>')
        return load_scene(assets / "s.xml")

    assert scene(shape_xml(reflectance=BITMAP)).sampling == {"filter_type": "bilinear",
                                                             "wrap_mode": "repeat"}
    assert load_scene(assets / "quad.obj", texture=assets / "tex.png").wrap_mode == "repeat"
    sc = scene(shape_xml(reflectance=bitmap("filter_type", "nearest", "wrap_mode", "mirror")))
    assert (sc.filter_type, sc.wrap_mode) == ("nearest", "mirror")
    ref = ('<texture type="bitmap" id="albedo"><string name="filename" value="tex.png"/>'
           '<string name="wrap_mode" value="$wrap"/></texture>'
           + shape_xml(reflectance='<ref name="reflectance" id="albedo"/>'))
    sc = scene(ref, head='<default name="wrap" value="clamp"/>')
    assert sc.sampling == {"filter_type": "bilinear", "wrap_mode": "clamp"}
    with pytest.raises(InputError) as e:
        scene(shape_xml(reflectance=bitmap("filter_type", "linear")))
    assert "filter_type is 'linear'; expected one of 'bilinear', 'nearest'" in str(e.value)
    with pytest.raises(InputError, match="wrap_mode is 'clamp_to_edge'; expected one of "
                                         "'repeat', 'mirror', 'clamp'"):
        scene(shape_xml(reflectance=bitmap("wrap_mode", "clamp_to_edge")))


# --- normals: one per position where Mitsuba computed them (welded_normals) ------------------

#: Two triangles folded 90° about their shared edge on the y axis (one in z = 0, one in x = 0),
#: each with its own UVs for the shared corners: the edge is a UV seam, as on an island border.
FOLD_OBJ = """v 0 0 0
v 0 1 0
v 1 0 0
v 0 0 1
vt 0 0
vt 0 0.5
vt 0.4 0
vt 0.6 0
vt 0.6 0.5
vt 1 0
{vn}f 1/1{n1} 3/3{n1} 2/2{n1}
f 1/4{n2} 2/5{n2} 4/6{n2}
"""


def test_normals_mitsuba_computes_are_welded_across_uv_seams(tmp_path, variant):
    """Without ``vn`` the two copies of each seam vertex share one normal, the mean of the two
    faces' (Mitsuba alone gives each copy its own face's normal: a crease in a lit render)."""
    (tmp_path / "fold.obj").write_text(FOLD_OBJ.format(vn="", n1="", n2=""))
    write_png(tmp_path / "tex.png", (255, 0, 0))
    mesh = load_scene(tmp_path / "fold.obj", texture=tmp_path / "tex.png").mesh
    assert len(mesh.vertices) == 6  # the shared corners are split by their UVs
    origin = np.flatnonzero(np.all(mesh.vertices == [0, 0, 0], axis=1))
    assert len(origin) == 2
    n = mesh.normals[origin]
    assert np.allclose(n[0], n[1], atol=1e-6)
    assert np.allclose(np.abs(n[0]), [1 / np.sqrt(2), 0, 1 / np.sqrt(2)], atol=1e-6)


def test_normals_the_obj_gives_are_kept(tmp_path, variant):
    """Authored normals (a hard edge on purpose) are not welded."""
    obj = FOLD_OBJ.format(vn="vn 0 0 1\nvn 0 -1 0\n", n1="/1", n2="/2")
    (tmp_path / "fold.obj").write_text(obj)
    write_png(tmp_path / "tex.png", (255, 0, 0))
    mesh = load_scene(tmp_path / "fold.obj", texture=tmp_path / "tex.png").mesh
    origin = np.flatnonzero(np.all(mesh.vertices == [0, 0, 0], axis=1))
    got = sorted(np.round(np.abs(mesh.normals[origin]), 6).tolist())
    assert got == [[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]


def test_spots_seam_vertices_share_their_normals(spot):
    pos = np.round(spot.mesh.vertices, 6)
    _, point = np.unique(pos, axis=0, return_inverse=True)
    point = point.reshape(-1)
    order = np.argsort(point, kind="stable")
    twin = np.flatnonzero(point[order][1:] == point[order][:-1])
    assert len(twin) > 100  # spot's UV seams
    a, b = order[twin], order[twin + 1]
    assert np.abs(spot.mesh.normals[a] - spot.mesh.normals[b]).max() < 1e-6


# ------------------------------------------------------------------------------------------
# Meshes as artists export them (issue 33): quads, n-gons, PLY/GLB textures, no faces
# ------------------------------------------------------------------------------------------

QUADS = """mtllib m.mtl
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 2 0 0
v 2 1 0
v 2.5 0.5 0
vt 0 0
vt 0.5 0
vt 0.5 1
vt 0 1
vt 0.9 0
vt 0.9 1
vt 1 0.5
vn 0 0 1
usemtl M
f 1/1/1 2/2/1 3/3/1 4/4/1
f 2/2/1 5/5/1 7/7/1 6/6/1 3/3/1
"""


def test_quads_and_ngons_are_triangulated_with_their_uvs(assets, variant):
    (assets / "q.obj").write_text(QUADS)
    (assets / "m.mtl").write_text("newmtl M\nmap_Kd tex.png\n")
    sc = load_scene(assets / "q.obj")
    assert sc.mesh.faces.shape == (2 + 3, 3)  # a quad and a pentagon, fanned
    assert any("triangulated 2 polygons" in n for n in sc.notices), sc.notices
    # Every corner keeps its own UV (v flipped to Mitsuba's convention) and normal.
    vt = {(0, 0): (0, 0), (1, 0): (0.5, 0), (1, 1): (0.5, 1), (0, 1): (0, 1), (2, 0): (0.9, 0),
          (2, 1): (0.9, 1), (2.5, 0.5): (1, 0.5)}
    for p, uv in zip(sc.mesh.vertices, sc.mesh.uvs, strict=True):
        u, v = vt[(float(p[0]), float(p[1]))]
        assert np.allclose(uv, (u, 1 - v)), (p, uv)
    assert np.allclose(sc.mesh.normals, (0, 0, 1))
    area = np.cross(*(sc.mesh.vertices[sc.mesh.faces][:, 1:] - sc.mesh.vertices[sc.mesh.faces][
        :, :1]).transpose(1, 0, 2))[:, 2]
    assert (area > 0).all() and np.isclose(area.sum() / 2, 1 + 1 * 1 + 0.5 * 0.5)


def test_a_concave_polygon_a_fan_would_fold_is_refused(assets, variant):
    (assets / "c.obj").write_text("v 0 0 0\nv 2 0 0\nv 2 2 0\nv 1 0.5 0\nv 0 2 0\n"
                                  "vt 0 0\nvt 1 0\nvt 1 1\nvt 0.5 0.25\nvt 0 1\n"
                                  "f 1/1 2/2 3/3 4/4 5/5\n")
    with pytest.raises(InputError, match=r"c\.obj:11 has a concave face with 5 vertices.*"
                                         "Triangulate"):
        load_scene(assets / "c.obj", texture=assets / "tex.png")


@pytest.mark.parametrize("kind", ["obj", "ply", "xml"])
def test_a_mesh_without_faces_says_so(assets, variant, kind):
    (assets / "nof.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n")
    (assets / "nof.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                                    "property float y\nproperty float z\nproperty float u\n"
                                    "property float v\nend_header\n0 0 0 0 0\n1 0 0 1 0\n"
                                    "0 1 0 0 1\n")
    (assets / "nof.xml").write_text(f'<scene version="3.0.0">{shape_xml("nof.obj", BITMAP)}'
                                    "</scene>")
    with pytest.raises(InputError, match=rf"nof\.{kind[:3] if kind != 'xml' else 'obj'} has no "
                                         r"faces \(3 vertices.*export the mesh itself") as e:
        load_scene(assets / f"nof.{kind}", texture=assets / "tex.png")
    assert "texture coordinates" not in str(e.value)


def _textured_trimesh(rgb=(200, 10, 10)):
    import trimesh

    img = Image.fromarray(np.full((8, 8, 3), rgb, np.uint8))
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    m = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]],
                        process=False)
    m.visual = trimesh.visual.TextureVisuals(uv=uv, image=img)
    return m


def test_glb_brings_its_base_colour_texture(tmp_path, variant):
    _textured_trimesh().export(tmp_path / "q.glb")
    sc = load_scene(tmp_path / "q.glb")
    assert sc.texture.shape == (8, 8, 3)
    assert np.allclose(sc.texture[0, 0], np.array([200, 10, 10]) / 255)
    assert sc.texture_path == tmp_path / "q.glb" and sc.mesh.faces.shape == (2, 3)
    assert np.allclose(sorted(map(tuple, sc.mesh.uvs)), [(0, 0), (0, 1), (1, 0), (1, 1)])


def test_ply_names_its_texture_in_a_comment(assets, variant):
    (assets / "t.ply").write_text("ply\nformat ascii 1.0\ncomment TextureFile tex.png\n"
                                  "element vertex 3\nproperty float x\nproperty float y\n"
                                  "property float z\nproperty float u\nproperty float v\n"
                                  "element face 1\nproperty list uchar int vertex_indices\n"
                                  "end_header\n0 0 0 0 0\n1 0 0 1 0\n0 1 0 0 1\n3 0 1 2\n")
    sc = load_scene(assets / "t.ply")
    assert sc.texture_path == assets / "tex.png" and sc.mesh.faces.shape == (1, 3)


def test_glb_stylizes_the_nodes_with_its_base_colour_image(tmp_path, variant):
    """A GLB with a textured node and an untextured one: the mesh is the textured node (its
    transform applied, its own UVs), the texture its image itself, not an atlas (issue 33)."""
    import trimesh

    tf = trimesh.transformations
    parent, child = tf.translation_matrix([1, 2, 3]), tf.rotation_matrix(0.5, [0, 0, 1])
    plain = _textured_trimesh()
    plain.visual = trimesh.visual.TextureVisuals(
        material=trimesh.visual.material.PBRMaterial(baseColorFactor=[200, 50, 50, 255]))
    scene = trimesh.Scene()
    scene.graph.update(frame_to="rig", frame_from=scene.graph.base_frame, matrix=parent)
    scene.add_geometry(_textured_trimesh(), node_name="quad_node", parent_node_name="rig",
                       transform=child)
    scene.add_geometry(plain, node_name="plain_node")
    scene.export(tmp_path / "two.glb")
    sc = load_scene(tmp_path / "two.glb")
    assert sc.texture.shape == (8, 8, 3) and sc.mesh.faces.shape == (2, 3)
    corners = np.array([[0, 0, 0, 1], [1, 0, 0, 1], [1, 1, 0, 1], [0, 1, 0, 1]], float)
    np.testing.assert_allclose(sc.mesh.vertices, (corners @ (parent @ child).T)[:, :3],
                               atol=1e-5)
    np.testing.assert_allclose(sc.mesh.uvs, [[0, 1], [1, 1], [1, 0], [0, 0]], atol=1e-6)
    assert any("plain_node" in n and "not stylized" in n for n in sc.notices)
    # two nodes with the same image: both stylized, still the image itself
    scene.add_geometry(_textured_trimesh(), node_name="again", transform=parent)
    scene.export(tmp_path / "three.glb")
    sc = load_scene(tmp_path / "three.glb")
    assert sc.texture.shape == (8, 8, 3) and sc.mesh.faces.shape == (4, 3)
    assert np.allclose(sc.mesh.uvs[4:], sc.mesh.uvs[:4]) and sc.mesh.faces.max() == 7
