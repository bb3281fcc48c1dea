"""Tests of export: OBJ / GLB round-trips through trimesh (padding: test_outputs)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

from sb_mitsuba.errors import InputError
from sb_mitsuba.outputs.export import export_mesh, write_glb, write_obj

# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


QUADRANT_COLOURS = {  # (top/bottom, left/right) of the *image* -> colour
    ("top", "left"): (1.0, 0.0, 0.0),
    ("top", "right"): (0.0, 1.0, 0.0),
    ("bottom", "left"): (0.0, 0.0, 1.0),
    ("bottom", "right"): (1.0, 1.0, 0.0),
}


def _quadrant_texture(n: int = 16) -> np.ndarray:
    t = np.zeros((n, n, 3), np.float32)
    h = n // 2
    t[:h, :h] = QUADRANT_COLOURS["top", "left"]
    t[:h, h:] = QUADRANT_COLOURS["top", "right"]
    t[h:, :h] = QUADRANT_COLOURS["bottom", "left"]
    t[h:, h:] = QUADRANT_COLOURS["bottom", "right"]
    return t


def _sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest texel of ``image`` (H, W, C) at OBJ-convention ``uv`` (K, 2) (v up)."""
    H, W = image.shape[:2]
    col = np.clip((uv[:, 0] * W).astype(int), 0, W - 1)
    row = np.clip(((1.0 - uv[:, 1]) * H).astype(int), 0, H - 1)
    return image[row, col]


def _quad_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Four vertices of a unit square; each vertex's UV lies inside a different quadrant."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0.25, 0.25], [0.75, 0.25], [0.75, 0.75], [0.2, 0.8]])
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    return v, f, uv, n


# Vertex -> expected colour with OBJ's v-up convention (v = 0.25 is the bottom half of the image).
EXPECTED = np.array(
    [
        QUADRANT_COLOURS["bottom", "left"],
        QUADRANT_COLOURS["bottom", "right"],
        QUADRANT_COLOURS["top", "right"],
        QUADRANT_COLOURS["top", "left"],
    ]
)


def _material_image(mesh: trimesh.Trimesh) -> np.ndarray:
    mat = mesh.visual.material
    img = getattr(mat, "image", None)
    if img is None:
        img = mat.baseColorTexture
    return np.asarray(img.convert("RGB"), dtype=np.float64) / 255.0


def _glb_attribute(path: Path, name: str = "TEXCOORD_0", width: int = 2) -> np.ndarray:
    """A float32 vertex attribute of the first primitive, parsed straight from the GLB."""
    data = path.read_bytes()
    magic, _version, _length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF"
    json_len, json_type = struct.unpack_from("<I4s", data, 12)
    assert json_type == b"JSON"
    gltf = json.loads(data[20 : 20 + json_len])
    bin_off = 20 + json_len
    _bin_len, bin_type = struct.unpack_from("<I4s", data, bin_off)
    assert bin_type == b"BIN\x00"
    blob = data[bin_off + 8 :]
    acc = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["attributes"][name]]
    assert acc["componentType"] == 5126 and acc["type"] == f"VEC{width}"  # float32 vectors
    view = gltf["bufferViews"][acc["bufferView"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(blob, np.float32, acc["count"] * width, start).reshape(-1, width)


def _gltf_json(path: Path) -> dict:
    """The JSON chunk of a GLB."""
    data = path.read_bytes()
    (n,) = struct.unpack_from("<I", data, 12)
    return json.loads(data[20 : 20 + n])


def _glb_texcoords(path: Path) -> np.ndarray:
    """TEXCOORD_0 of the first primitive, parsed straight from the GLB container."""
    return _glb_attribute(path)


# --------------------------------------------------------------------------------------------
# OBJ / GLB
# --------------------------------------------------------------------------------------------


def test_obj_roundtrip_uv_orientation(tmp_path):
    v, f, uv, n = _quad_mesh()
    tex = _quadrant_texture()
    paths = write_obj(tmp_path / "out" / "bunny.obj", v, f, uv, n, tex)
    assert [p.name for p in paths] == ["bunny.obj", "bunny.mtl", "bunny_texture.png"]
    assert all(p.exists() for p in paths)
    assert "map_Kd bunny_texture.png" in paths[1].read_text()
    assert "mtllib bunny.mtl" in paths[0].read_text()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(p.name for p in paths)

    # Sampling our own texture at our own UVs gives the quadrant colours (sanity of EXPECTED).
    np.testing.assert_allclose(_sample(tex, uv), EXPECTED)
    m = trimesh.load(paths[0], force="mesh", process=False)
    assert len(m.vertices) == 4 and len(m.faces) == 2
    np.testing.assert_allclose(m.vertices, v)
    np.testing.assert_allclose(m.visual.uv, uv, atol=1e-7)
    np.testing.assert_allclose(m.vertex_normals, n, atol=1e-6)
    img = _material_image(m)
    np.testing.assert_allclose(_sample(img, np.asarray(m.visual.uv)), EXPECTED, atol=1 / 255)


def test_obj_without_normals_and_custom_names(tmp_path):
    v, f, uv, _ = _quad_mesh()
    paths = write_obj(
        tmp_path / "m.obj", v, f, uv, None, _quadrant_texture(), "paint", texture_name="albedo.jpg"
    )
    text = paths[0].read_text()
    assert "vn " not in text and "f 1/1 2/2 3/3" in text and "usemtl paint" in text
    assert paths[2].name == "albedo.jpg" and "map_Kd albedo.jpg" in paths[1].read_text()
    m = trimesh.load(paths[0], force="mesh", process=False)
    np.testing.assert_allclose(
        _sample(_material_image(m), np.asarray(m.visual.uv)), EXPECTED, atol=0.1
    )


def test_obj_rejects_bad_input(tmp_path):
    v, f, uv, n = _quad_mesh()
    tex = _quadrant_texture()
    with pytest.raises(ValueError, match="faces index"):
        write_obj(tmp_path / "a.obj", v, f + 2, uv, n, tex)
    with pytest.raises(ValueError, match="per-vertex"):
        write_obj(tmp_path / "a.obj", v, f, uv[:3], n, tex)
    with pytest.raises(ValueError, match="texture"):
        write_obj(tmp_path / "a.obj", v, f, uv, n, tex[..., 0])
    with pytest.raises(InputError, match=r"\.obj"):
        write_obj(tmp_path / "a.ply", v, f, uv, n, tex)
    with pytest.raises(InputError, match="spaces"):
        write_obj(tmp_path / "a.obj", v, f, uv, n, tex, texture_name="my tex.png")
    assert list(tmp_path.iterdir()) == []  # nothing written before validation failed


def test_glb_roundtrip_uv_orientation(tmp_path):
    v, f, uv, n = _quad_mesh()
    p = write_glb(tmp_path / "g" / "bunny.glb", v, f, uv, _quadrant_texture(), normals=n)
    assert p == tmp_path / "g" / "bunny.glb" and p.read_bytes()[:4] == b"glTF"
    assert [q.name for q in p.parent.iterdir()] == ["bunny.glb"]
    # glTF stores v downwards: the file itself holds 1 - v.
    np.testing.assert_allclose(_glb_texcoords(p), np.c_[uv[:, 0], 1 - uv[:, 1]], atol=1e-6)
    m = trimesh.load(p, force="mesh", process=False)
    assert len(m.vertices) == 4
    np.testing.assert_allclose(m.vertices, v, atol=1e-6)
    np.testing.assert_allclose(m.visual.uv, uv, atol=1e-6)
    np.testing.assert_allclose(_sample(_material_image(m), np.asarray(m.visual.uv)), EXPECTED)


def test_glb_material_is_the_texture_on_a_matte_surface(tmp_path):
    """The base colour is the texture as it is (no factor: glTF multiplies by it) on a
    dielectric (glTF's default metallicFactor is 1, a metal); the normals are unit length, and
    without normals given they are the faces'."""
    v, f, uv, n = _quad_mesh()
    p = write_glb(tmp_path / "m.glb", v, f, uv, _quadrant_texture(), normals=3 * n)
    (mat,) = _gltf_json(p)["materials"]
    pbr = mat["pbrMetallicRoughness"]
    assert pbr.get("baseColorFactor", [1, 1, 1, 1]) == [1, 1, 1, 1]
    assert pbr["metallicFactor"] == 0 and pbr["baseColorTexture"] == {"index": 0}
    np.testing.assert_allclose(_glb_attribute(p, "NORMAL", 3), n, atol=1e-6)
    q = write_glb(tmp_path / "flat.glb", v, f, uv, _quadrant_texture())
    np.testing.assert_allclose(_glb_attribute(q, "NORMAL", 3), n, atol=1e-6)


def test_export_of_a_run_mesh_needs_no_trimesh(tmp_path, spot):
    """``export_mesh`` of a :class:`MeshData` writes what it writes for the mesh's trimesh,
    without importing trimesh (a ~0.5 s import on every run); a fresh process checks it."""
    import subprocess
    import sys

    tex = _quadrant_texture(32)
    a = export_mesh(tmp_path / "a", "s", spot.mesh, tex)
    b = export_mesh(tmp_path / "b", "s", spot.mesh.to_trimesh(), tex)
    for key in ("obj", "glb"):
        assert a[key].read_bytes() == b[key].read_bytes(), key
    code = ("import sys, numpy as np\n"
            "from sb_mitsuba.scene.mesh import MeshData\n"
            "from sb_mitsuba.outputs.export import export_mesh\n"
            "v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)\n"
            "n = np.tile([0, 0, 1.0], (3, 1))\n"
            "m = MeshData(v, np.array([[0, 1, 2]]), v[:, :2].copy(), n)\n"
            f"export_mesh({str(tmp_path / 'c')!r}, 's', m, np.zeros((4, 4, 3)))\n"
            "print('trimesh' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "False" and (tmp_path / "c" / "s.glb").is_file()


def test_a_run_mesh_without_normals_is_exported_smooth_across_its_uv_seams(tmp_path):
    """A MeshData without normals gets welded_normals: the two copies of a vertex split at a
    UV seam get one normal (trimesh's per-copy normals differ there)."""
    import subprocess
    import sys

    code = ("import sys, json, numpy as np\n"
            "from sb_mitsuba.scene.mesh import MeshData\n"
            "from sb_mitsuba.outputs.export import export_mesh\n"
            # a fold along x = 1: vertices 1 and 2 are split into 4 and 5 (another UV chart)
            "v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [2, 0, 1], [1, 0, 0], [1, 1, 0]],"
            " np.float32)\n"
            "uv = np.array([[0, 0], [.4, 0], [.4, .4], [1, 0], [.6, 0], [.6, .4]], np.float32)\n"
            "m = MeshData(v, np.array([[0, 1, 2], [4, 3, 5]]), uv, None)\n"
            f"out = export_mesh({str(tmp_path)!r}, 's', m, np.zeros((4, 4, 3)))\n"
            "print(json.dumps('trimesh' in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    n = _glb_attribute(tmp_path / "s.glb", "NORMAL", 3)
    np.testing.assert_allclose(n[1], n[4], atol=1e-6)
    np.testing.assert_allclose(n[2], n[5], atol=1e-6)
    assert abs(float(n[0] @ n[3])) < 0.99  # the two faces do fold
    assert r.stdout.strip() == "false"


def test_export_mesh_writes_both(tmp_path):
    rng = np.random.default_rng(3)
    box = trimesh.creation.box()
    uv = rng.random((len(box.vertices), 2))
    mesh = trimesh.Trimesh(
        box.vertices, box.faces, visual=trimesh.visual.TextureVisuals(uv=uv), process=False
    )
    tex = _quadrant_texture(32)
    out = export_mesh(tmp_path / "run", "result", mesh, tex)
    assert set(out) == {"obj", "mtl", "texture", "glb"}
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == [
        "result.glb", "result.mtl", "result.obj", "result_texture.png"
    ]
    expected = _sample(tex, uv)
    for key in ("obj", "glb"):
        m = trimesh.load(out[key], force="mesh", process=False)
        assert len(m.vertices) == len(box.vertices)
        np.testing.assert_allclose(m.visual.uv, uv, atol=1e-6)
        np.testing.assert_allclose(_sample(_material_image(m), np.asarray(m.visual.uv)), expected)

    with pytest.raises(InputError, match="no per-vertex UVs"):
        export_mesh(tmp_path / "x", "bare", box, tex)


@pytest.mark.parametrize("filter_type,wrap_mode,gl", [("bilinear", "repeat", (9729, 10497)),
                                                      ("nearest", "mirror", (9728, 33648)),
                                                      ("nearest", "clamp", (9728, 33071))])
def test_glb_keeps_the_scene_bitmap_lookup(tmp_path, filter_type, wrap_mode, gl):
    """The GLB's texture sampler says the scene bitmap's filter and wrap (glTF constants), and
    the file stays a valid GLB that trimesh reads back with the same UVs."""
    v, f, uv, n = _quad_mesh()
    p = write_glb(tmp_path / "q.glb", v, f, uv, _quadrant_texture(), normals=n,
                  filter_type=filter_type, wrap_mode=wrap_mode)
    data = p.read_bytes()
    assert struct.unpack_from("<I", data, 8)[0] == len(data)
    json_len = struct.unpack_from("<I", data, 12)[0]
    assert json_len % 4 == 0
    gltf = json.loads(data[20 : 20 + json_len])
    assert gltf["samplers"] == [{"magFilter": gl[0], "minFilter": gl[0], "wrapS": gl[1],
                                 "wrapT": gl[1]}]
    assert gltf["textures"] and all(t["sampler"] == 0 for t in gltf["textures"])
    np.testing.assert_allclose(_glb_texcoords(p), np.c_[uv[:, 0], 1 - uv[:, 1]], atol=1e-6)
    m = trimesh.load(p, force="mesh", process=False)
    np.testing.assert_allclose(m.visual.uv, uv, atol=1e-6)


# --------------------------------------------------------------------------------------------
# a GLB in gives a GLB out (issue 33)
# --------------------------------------------------------------------------------------------


def _two_node_glb(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A GLB with a textured quad under a transformed parent node and an untextured quad (a
    base-colour factor only); returns the parent's and the textured node's transforms."""
    from PIL import Image

    rng = np.random.default_rng(0)
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    painted = trimesh.visual.material.PBRMaterial(
        name="painted", baseColorTexture=Image.fromarray(rng.integers(0, 256, (8, 8, 3), np.uint8)))
    plain = trimesh.visual.material.PBRMaterial(name="plain", baseColorFactor=[200, 50, 50, 255])
    quad = trimesh.Trimesh(v, f, visual=trimesh.visual.TextureVisuals(uv=uv, material=painted),
                           process=False)
    other = trimesh.Trimesh(v + [0, 0, 1], f, process=False,
                            visual=trimesh.visual.TextureVisuals(material=plain))
    tf = trimesh.transformations
    parent = tf.translation_matrix([1, 2, 3])
    child = tf.rotation_matrix(0.5, [0, 0, 1]) @ tf.scale_matrix(2.0)
    scene = trimesh.Scene()
    scene.graph.update(frame_to="rig", frame_from=scene.graph.base_frame, matrix=parent)
    scene.add_geometry(quad, node_name="quad_node", geom_name="quad", parent_node_name="rig",
                       transform=child)
    scene.add_geometry(other, node_name="plain_node", geom_name="plain")
    path.write_bytes(scene.export(file_type="glb"))
    return parent, child


def test_glb_in_gives_its_own_scene_out(tmp_path):
    """stylized.glb of a GLB input is that GLB's scene (nodes, transforms, meshes, materials,
    names) with the stylized texture as the textured material's base colour; the other
    material is unchanged (issue 33)."""
    src = tmp_path / "in.glb"
    parent, child = _two_node_glb(src)
    stylized = np.random.default_rng(1).integers(0, 256, (8, 8, 3)).astype(np.float32) / 255
    merged = trimesh.load(src, force="mesh", process=False)  # any UV-mapped mesh will do
    out = export_mesh(tmp_path / "out", "stylized", merged, stylized, source=src)

    before, after = _gltf_json(src), _gltf_json(out["glb"])
    assert sorted(n.get("name") for n in after["nodes"]) == sorted(
        n.get("name") for n in before["nodes"]) == ["plain_node", "quad_node", "rig"]
    assert len(after["meshes"]) == len(before["meshes"]) == 2
    assert len(after["materials"]) == len(before["materials"]) == 2
    assert len(after["images"]) == 1
    assert sorted(m["name"] for m in after["materials"]) == ["painted", "plain"]

    back = trimesh.load(out["glb"], force="scene", process=False)
    assert set(back.graph.nodes_geometry) == {"quad_node", "plain_node"}
    np.testing.assert_allclose(back.graph["rig"][0], parent, atol=1e-6)
    np.testing.assert_allclose(back.graph["quad_node"][0], parent @ child, atol=1e-6)
    np.testing.assert_allclose(back.graph["plain_node"][0], np.eye(4), atol=1e-6)
    quad = back.geometry[back.graph["quad_node"][1]]
    plain = back.geometry[back.graph["plain_node"][1]]
    assert quad.visual.material.name == "painted" and plain.visual.material.name == "plain"
    image = np.asarray(quad.visual.material.baseColorTexture.convert("RGB"))
    np.testing.assert_array_equal(image, np.round(stylized * 255).astype(np.uint8))
    np.testing.assert_allclose(quad.visual.uv, [[0, 0], [1, 0], [1, 1], [0, 1]], atol=1e-6)
    assert plain.visual.material.baseColorTexture is None
    np.testing.assert_array_equal(plain.visual.material.baseColorFactor, [200, 50, 50, 255])
    assert after["samplers"] and all(t["sampler"] == 0 for t in after["textures"])
    # the OBJ is still the merged mesh
    assert {p.name for p in (tmp_path / "out").iterdir()} == {
        "stylized.glb", "stylized.mtl", "stylized.obj", "stylized_texture.png"}


def test_glb_without_one_base_colour_image_gives_the_mesh(tmp_path):
    """An untextured GLB (its texture given with --texture) falls back to the mesh's GLB."""
    src = tmp_path / "bare.glb"
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False).export(src)
    mesh = trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)
    mesh.visual = trimesh.visual.TextureVisuals(uv=v[:, :2])
    out = export_mesh(tmp_path / "o", "s", mesh, _quadrant_texture(), source=src)
    back = trimesh.load(out["glb"], force="mesh", process=False)
    assert back.visual.material.baseColorTexture.size == (16, 16)
