"""Writing the stylized result: texture padding, OBJ (+MTL+PNG) and GLB export (a glTF/GLB
input's own scene with the stylized base colour, or the mesh).

UV convention
-------------
UVs passed here follow the OBJ / trimesh convention: ``u`` grows to the right, ``v`` grows
**upwards**, ``(0, 0)`` is the bottom-left corner of the image. A texture array's row 0 is the
top row of the image file, so ``uv`` lands on pixel ``(row, col) = ((1 - v) * H, u * W)``
(continuous coordinates, pixel centres at half-integers). OBJ stores these UVs unchanged; for
GLB (whose ``v`` points down) trimesh flips ``v`` on export and back on import.

Every file is written atomically (``scene.imageio``); in OBJ export the texture and
MTL are written before the OBJ, so an OBJ on disk never names a file that is not there.

Owns the mesh files (OBJ/MTL, GLB) and the gutter padding of their texture; it must not
know about runs or configs.
"""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy import ndimage

from ..cache import PathLike, atomic_write_bytes, atomic_write_text
from ..errors import InputError
from ..scene.imageio import resize_image, save_image, to_uint8
from ..scene.mesh import MeshData, welded_normals

if TYPE_CHECKING:
    import trimesh

__all__ = ["export_mesh", "pad_texture", "push_pull_fill", "write_glb", "write_gltf_like",
           "write_obj"]

# --------------------------------------------------------------------------------------------
# padding
# --------------------------------------------------------------------------------------------


#: Gutter texels within this many texels of a chart copy their nearest chart texel exactly
#: (what bilinear lookups and the first mip levels at a chart border read); beyond, the
#: gutter is filled smoothly (:func:`push_pull_fill`).
PAD_BAND = 2


def pad_texture(texture: np.ndarray, used: np.ndarray, band: int = PAD_BAND) -> np.ndarray:
    """Fill every texel outside the UV islands: a copy of its nearest island texel within
    ``band`` texels of an island, a smooth push-pull fill beyond.

    So bilinear lookups and mipmaps at island borders show no seams (the texels next to an
    island continue its edge), and the wide gutters hold no radial mosaic of nearest-texel
    copies (docs/DESIGN.md §7 optim): past the band each gutter texel is a smooth,
    convex blend of the nearby island colours.

    Args:
        texture: (H, W, C) or (H, W) float; values of unused texels are ignored.
        used: (H, W) bool, True on texels covered by a UV island (at least one must be True).
        band: width in texels of the nearest-copy band (the nearest in Euclidean distance,
            :func:`scipy.ndimage.distance_transform_edt`; ties broken by SciPy); 0 = none.

    Returns:
        float32 array of ``texture``'s shape; used texels are bit-for-bit ``texture``'s (as
        float32), every value is within the range of the used texels' values.
    """
    tex = np.asarray(texture, dtype=np.float32)
    used = np.asarray(used, dtype=bool)
    if tex.shape[:2] != used.shape or tex.ndim not in (2, 3):
        raise ValueError(
            f"pad_texture: texture {tex.shape} and used {used.shape} must share (H, W)"
        )
    if not used.any():
        raise ValueError("pad_texture: 'used' is all False; there is nothing to pad from")
    if used.all():
        return tex.copy()
    dist, (rows, cols) = ndimage.distance_transform_edt(~used, return_indices=True)
    near = np.ascontiguousarray(tex[rows, cols])
    return push_pull_fill(near, dist <= band)


def push_pull_fill(texture: np.ndarray, known: np.ndarray) -> np.ndarray:
    """Replace the texels outside ``known`` by a smooth fill from the known ones (push-pull,
    Gortler et al. 1996): pull = 2×2 coverage-weighted averages down to one texel, a level's
    coverage the sum of its children's clamped to 1; push = from the coarsest level up, each
    level's average blended by its coverage over the bilinear upsampling of the level below.

    texture (H, W, C) or (H, W) float32, known (H, W) bool with at least one True. Returns
    float32 of the same shape; known texels unchanged; each filled texel a convex combination
    of known texels.
    """
    x = np.asarray(texture, np.float32)
    flat = x[..., None] if x.ndim == 2 else x
    w = np.asarray(known, np.float32)[..., None]
    levels = [(flat, w)]  # (average of the known texels, coverage in [0, 1]) per level
    while max(levels[-1][1].shape[:2]) > 1:
        avg, cov = levels[-1]
        h, wd = avg.shape[:2]
        pad = ((0, h % 2), (0, wd % 2), (0, 0))
        avg, cov = np.pad(avg * cov, pad), np.pad(cov, pad)
        h2, w2 = avg.shape[0] // 2, avg.shape[1] // 2
        s = avg.reshape(h2, 2, w2, 2, -1).sum((1, 3))
        c = cov.reshape(h2, 2, w2, 2, -1).sum((1, 3))
        levels.append((s / np.maximum(c, 1e-12), np.minimum(c, 1.0)))
    fill = levels[-1][0]
    for avg, cov in reversed(levels[:-1]):
        h, wd = avg.shape[:2]
        up = resize_image(fill, (2 * fill.shape[0], 2 * fill.shape[1]))[:h, :wd]
        fill = cov * avg + (1.0 - cov) * up.reshape(h, wd, -1)
    out = np.where(np.asarray(known, bool)[..., None], flat, fill).astype(np.float32)
    return out[..., 0] if x.ndim == 2 else out


# --------------------------------------------------------------------------------------------
# mesh files
# --------------------------------------------------------------------------------------------


def _check_mesh_arrays(
    vertices: np.ndarray,
    faces: np.ndarray,
    uvs: np.ndarray,
    normals: np.ndarray | None,
    texture: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Validate and normalise the mesh arrays (float64 / int64); ValueError on bad input."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    uv = np.asarray(uvs, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must be (N, 3) with N > 0, got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"faces must be integer (F, 3) with F > 0, got {f.shape} {f.dtype}")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"faces index vertices 0..{len(v) - 1}, got {f.min()}..{f.max()}")
    if uv.shape != (len(v), 2):
        raise ValueError(f"uvs must be per-vertex ({len(v)}, 2), got {uv.shape}")
    n = None
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape != v.shape:
            raise ValueError(f"normals must be ({len(v)}, 3), got {n.shape}")
    for name, a in (("vertices", v), ("uvs", uv), ("normals", n)):
        if a is not None and not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contain NaN or infinite values")
    t = np.asarray(texture)
    if t.ndim != 3 or t.shape[2] != 3 or 0 in t.shape:
        raise ValueError(f"texture must be (H, W, 3), got {t.shape}")
    return v, f, uv, n, t


def _savetxt(arr: np.ndarray, fmt: str) -> str:
    buf = io.StringIO()
    np.savetxt(buf, arr, fmt=fmt)
    return buf.getvalue()


def write_obj(
    path_obj: PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    uvs: np.ndarray,
    normals: np.ndarray | None,
    texture: np.ndarray,
    material_name: str = "stylized",
    *,
    texture_name: str | None = None,
) -> list[Path]:
    """Write a textured mesh as OBJ + MTL + PNG (or JPEG) texture, each atomically.

    Args:
        path_obj: destination ``.obj``; the MTL is ``<stem>.mtl`` next to it.
        vertices: (N, 3) float positions.
        faces: (F, 3) integer triangle indices into ``vertices`` (0-based).
        uvs: (N, 2) float per-vertex UVs, OBJ convention (v = 0 is the bottom image row).
        normals: (N, 3) float per-vertex normals, or None to write none.
        texture: (H, W, 3) float in [0, 1] (or uint8); row 0 = top of the image.
        material_name: name of the single material (``newmtl`` / ``usemtl``).
        texture_name: file name of the texture, in the OBJ's folder; default
            ``<stem>_texture.png``. Must end in .png, .jpg or .jpeg and contain no whitespace
            (MTL readers split ``map_Kd`` on whitespace).

    Returns:
        ``[obj_path, mtl_path, texture_path]``.
    """
    v, f, uv, n, tex = _check_mesh_arrays(vertices, faces, uvs, normals, texture)
    obj = Path(path_obj)
    if obj.suffix.lower() != ".obj":
        raise InputError(f"OBJ output '{obj}' must end in .obj; got suffix '{obj.suffix}'")
    tex_name = texture_name or f"{obj.stem}_texture.png"
    if Path(tex_name).name != tex_name or any(c.isspace() for c in tex_name):
        raise InputError(
            f"texture name '{tex_name}' must be a plain file name without folders or spaces"
        )
    if any(c.isspace() for c in obj.stem + material_name):
        raise InputError(
            f"OBJ name '{obj.stem}' and material name '{material_name}' must not contain spaces"
        )
    mtl = obj.with_suffix(".mtl")
    tex_path = obj.with_name(tex_name)

    save_image(tex_path, tex)
    atomic_write_text(
        mtl,
        f"# written by sb_mitsuba\nnewmtl {material_name}\n"
        "Ka 1 1 1\nKd 1 1 1\nKs 0 0 0\nNs 1\nd 1\nillum 1\n"
        f"map_Kd {tex_name}\n",
    )
    fi = f + 1
    header = f"# written by sb_mitsuba\nmtllib {mtl.name}\no {obj.stem}\n"
    parts = [header, _savetxt(v, "v %.9g %.9g %.9g"), _savetxt(uv, "vt %.9g %.9g")]
    if n is not None:
        parts.append(_savetxt(n, "vn %.9g %.9g %.9g"))
        cols = np.repeat(fi, 3, axis=1)  # a a a b b b c c c
        face_fmt = "f %d/%d/%d %d/%d/%d %d/%d/%d"
    else:
        cols = np.repeat(fi, 2, axis=1)
        face_fmt = "f %d/%d %d/%d %d/%d"
    parts.append(f"usemtl {material_name}\ns off\n")
    parts.append(_savetxt(cols, face_fmt))
    atomic_write_text(obj, "".join(parts))
    return [obj, mtl, tex_path]


#: glTF sampler values of the scene bitmap's ``filter_type`` (mag and min filter, no
#: mipmaps: Mitsuba's bitmap has none) and ``wrap_mode``.
_GLTF_FILTER = {"bilinear": 9729, "nearest": 9728}  # LINEAR, NEAREST
_GLTF_WRAP = {"repeat": 10497, "mirror": 33648, "clamp": 33071}  # REPEAT, MIRRORED_, CLAMP_TO_EDGE


def _sampler(filter_type: str, wrap_mode: str) -> dict:
    """The glTF sampler of the scene bitmap's ``filter_type``/``wrap_mode``."""
    f, w = _GLTF_FILTER[filter_type], _GLTF_WRAP[wrap_mode]
    return {"magFilter": f, "minFilter": f, "wrapS": w, "wrapT": w}


def _glb(gltf: dict, rest: bytes, version: int = 2) -> bytes:
    """A GLB container: the JSON chunk of ``gltf``, then ``rest`` (the chunks after it, each
    with its 8-byte header, 4-byte aligned)."""
    chunk = json.dumps(gltf, separators=(",", ":")).encode()
    chunk += b" " * (-len(chunk) % 4)  # chunks are 4-byte aligned, JSON padded with spaces
    head = struct.pack("<4sII", b"glTF", version, 20 + len(chunk) + len(rest))
    return head + struct.pack("<I4s", len(chunk), b"JSON") + chunk + rest


def glb_with_sampler(data: bytes, filter_type: str = "bilinear",
                     wrap_mode: str = "repeat") -> bytes:
    """A GLB (bytes) whose every texture uses one sampler with the scene bitmap's
    ``filter_type``/``wrap_mode`` (trimesh writes none, which means repeat and a
    viewer-chosen filter)."""
    magic, version, _ = struct.unpack_from("<4sII", data, 0)
    n, kind = struct.unpack_from("<I4s", data, 12)
    if magic != b"glTF" or kind != b"JSON":
        raise ValueError("not a GLB with a leading JSON chunk")
    gltf = json.loads(data[20:20 + n])
    gltf["samplers"] = [_sampler(filter_type, wrap_mode)]
    for tex in gltf.get("textures", []):
        tex["sampler"] = 0
    return _glb(gltf, data[20 + n:], version)


#: The material of a GLB of our own: the texture as the base colour, as it is (no factor), on
#: a matte dielectric (glTF's defaults are a metal: metallicFactor 1).
_MATTE = {"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0.0,
                                   "roughnessFactor": 1.0}}


def write_glb(
    path: PathLike,
    vertices: np.ndarray,
    faces: np.ndarray,
    uvs: np.ndarray,
    texture: np.ndarray,
    *,
    normals: np.ndarray | None = None,
    filter_type: str = "bilinear",
    wrap_mode: str = "repeat",
) -> Path:
    """Write a textured mesh as a binary glTF 2.0 (.glb) with the texture embedded as PNG, on a
    matte material (:data:`_MATTE`). Written here, not by trimesh: its import costs a run ~0.5 s,
    and its default material multiplied the texture by 0.4 on a metal.

    Args:
        path: destination ``.glb``.
        vertices, faces, uvs: as in :func:`write_obj` (OBJ UV convention; the file holds
            ``1 − v``, glTF's).
        texture: (H, W, 3) float in [0, 1] or uint8.
        normals: optional (N, 3) per-vertex normals (otherwise :func:`welded_normals`).
        filter_type, wrap_mode: the scene bitmap's lookup, written as the glTF sampler.

    Returns:
        ``Path(path)``.
    """
    from PIL import Image

    v, f, uv, n, tex = _check_mesh_arrays(vertices, faces, uvs, normals, texture)
    p = Path(path)
    if p.suffix.lower() != ".glb":
        raise InputError(f"GLB output '{p}' must end in .glb; got suffix '{p.suffix}'")
    n = welded_normals(v, f) if n is None else n / np.maximum(
        np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    png = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(to_uint8(tex))).save(png, format="PNG")
    pos = v.astype(np.float32)
    parts = [f.astype(np.uint32).ravel().tobytes(), pos.tobytes(),
             n.astype(np.float32).tobytes(),
             np.c_[uv[:, 0], 1.0 - uv[:, 1]].astype(np.float32).tobytes(), png.getvalue()]
    views, blob = [], b""
    # indices, vertex attributes (ELEMENT_ARRAY_BUFFER, ARRAY_BUFFER), then the image (none)
    for part, target in zip(parts, (34963, 34962, 34962, 34962, None), strict=True):
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(part)}
                     | ({"target": target} if target else {}))
        blob += part + b"\0" * (-len(part) % 4)  # every view starts 4-byte aligned
    acc = [{"bufferView": 0, "componentType": 5125, "count": f.size, "type": "SCALAR"},
           {"bufferView": 1, "componentType": 5126, "count": len(v), "type": "VEC3",
            "min": pos.min(0).tolist(), "max": pos.max(0).tolist()},
           {"bufferView": 2, "componentType": 5126, "count": len(v), "type": "VEC3"},
           {"bufferView": 3, "componentType": 5126, "count": len(v), "type": "VEC2"}]
    gltf = {"asset": {"version": "2.0", "generator": "sb_mitsuba"}, "scene": 0,
            "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0, "name": p.stem}],
            "meshes": [{"name": p.stem, "primitives": [{
                "attributes": {"POSITION": 1, "NORMAL": 2, "TEXCOORD_0": 3},
                "indices": 0, "material": 0, "mode": 4}]}],
            "materials": [dict(_MATTE, name=p.stem)],
            "textures": [{"source": 0, "sampler": 0}],
            "images": [{"bufferView": 4, "mimeType": "image/png"}],
            "samplers": [_sampler(filter_type, wrap_mode)],
            "accessors": acc, "bufferViews": views, "buffers": [{"byteLength": len(blob)}]}
    return atomic_write_bytes(p, _glb(gltf, struct.pack("<I4s", len(blob), b"BIN\0") + blob))


def write_gltf_like(
    path: PathLike, source: PathLike, texture: np.ndarray, *,
    filter_type: str = "bilinear", wrap_mode: str = "repeat",
) -> Path | None:
    """Write ``source`` (a .glb/.gltf) as a GLB at ``path`` with ``texture`` as the base-colour
    image of the materials that were stylized (those using the scene's one base-colour image,
    :func:`~sb_mitsuba.scene.scene.gltf_textured_nodes`); its nodes, transforms, meshes,
    other materials and names as trimesh reads and writes them. An alpha channel of the old
    image is kept (resized to the texture's size if needed).

    Returns ``Path(path)``, or None (nothing written) when ``source`` has no such image (no
    base-colour texture, or several different ones packed into an atlas when loaded).
    """
    import trimesh  # local: ~0.3 s to import
    from PIL import Image

    from ..scene.scene import base_colour_image, gltf_textured_nodes

    scene = trimesh.load(str(source), force="scene", process=False)
    old, nodes = gltf_textured_nodes(scene)
    if old is None:
        return None
    image = Image.fromarray(np.ascontiguousarray(to_uint8(_check_rgb(texture))))
    if "A" in old.getbands():
        image.putalpha(old.getchannel("A").resize(image.size, Image.Resampling.BILINEAR))
    for node in nodes:
        material = scene.geometry[scene.graph[node][1]].visual.material
        if base_colour_image(material) is not None:
            if hasattr(material, "baseColorTexture"):
                material.baseColorTexture = image
            else:
                material.image = image
    data = glb_with_sampler(scene.export(file_type="glb"), filter_type, wrap_mode)
    return atomic_write_bytes(Path(path), data)


def _check_rgb(texture: np.ndarray) -> np.ndarray:
    t = np.asarray(texture)
    if t.ndim != 3 or t.shape[2] != 3 or 0 in t.shape:
        raise ValueError(f"texture must be (H, W, 3), got {t.shape}")
    return t


def export_mesh(
    out_dir: PathLike, stem: str, mesh: MeshData | trimesh.Trimesh, texture: np.ndarray, *,
    filter_type: str = "bilinear", wrap_mode: str = "repeat",
    source: PathLike | None = None,
) -> dict[str, Path]:
    """Write ``mesh`` with ``texture`` as ``<stem>.obj/.mtl/_texture.png`` and ``<stem>.glb``.

    Args:
        out_dir: output folder (created if needed).
        stem: base file name, without suffix or spaces.
        mesh: a :class:`~sb_mitsuba.scene.mesh.MeshData` (a run's mesh: no trimesh import,
            ~0.5 s), or a ``trimesh.Trimesh`` with per-vertex UVs in ``mesh.visual.uv`` (OBJ
            convention). Its vertex normals are written too: as stored, or for a MeshData
            without them :func:`welded_normals` (smooth across UV seams), for a Trimesh
            trimesh's.
        texture: (H, W, 3) float in [0, 1] or uint8, already padded.
        filter_type, wrap_mode: the scene bitmap's lookup, kept in the GLB's sampler (OBJ/MTL
            has no portable way to say it).
        source: the scene's file. A .glb/.gltf gives a GLB of its own scene with ``texture``
            as the stylized base colour (:func:`write_gltf_like`); anything else (or a glTF
            without one base-colour image) a GLB of ``mesh``.

    Returns:
        ``{"obj": ..., "mtl": ..., "texture": ..., "glb": ...}`` paths.
    """
    if isinstance(mesh, MeshData):
        uv = None if mesh.uvs is None else mesh.obj_uvs()
        normals = mesh.normals if mesh.normals is not None or uv is None else \
            welded_normals(mesh.vertices, mesh.faces)
    else:
        uv = getattr(getattr(mesh, "visual", None), "uv", None)
        normals = mesh.vertex_normals
    if uv is None or len(uv) != len(mesh.vertices):
        raise InputError(
            "the mesh has no per-vertex UVs to export; load a UV-mapped mesh or unwrap it first"
        )
    out = Path(out_dir)
    v = np.asarray(mesh.vertices)
    fcs = np.asarray(mesh.faces)
    normals = np.asarray(normals)
    obj, mtl, tex = write_obj(out / f"{stem}.obj", v, fcs, uv, normals, texture)
    glb = None
    if source is not None and Path(source).suffix.lower() in (".glb", ".gltf"):
        glb = write_gltf_like(out / f"{stem}.glb", source, texture,
                              filter_type=filter_type, wrap_mode=wrap_mode)
    if glb is None:
        glb = write_glb(out / f"{stem}.glb", v, fcs, uv, texture, normals=normals,
                        filter_type=filter_type, wrap_mode=wrap_mode)
    return {"obj": obj, "mtl": mtl, "texture": tex, "glb": glb}
