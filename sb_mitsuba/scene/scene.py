"""Scene input: a Mitsuba scene XML with one textured mesh, or a bare mesh file.

The XML's mesh is an ``obj``/``ply`` shape with a ``diffuse`` BSDF whose ``reflectance`` is a
``bitmap``. The guidance texture and the style-mask texture may be declared in the same XML
as bitmap textures with ids ``guide`` and ``style_mask`` (see ``scenes/spot/spot.xml``), or
given on the command line, which wins.

Geometry is taken from the scene Mitsuba loaded (``to_world`` baked in, vertices split at UV
seams); file names of textures come from the XML itself, so textures are read in sRGB
without Mitsuba's linearisation.

Owns reading the user's scene and its textures; it must not render or precompute.
"""

from __future__ import annotations

import contextlib
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from .imageio import (
    ImageFormat,
    check_image_size,
    file_sha256,
    image_format,
    load_image,
    resize_image,
)
from .meshfiles import check_obj_faces, check_ply_faces, no_faces, obj_texture, ply_texture

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")
#: The bitmap plugin's ``filter_type`` and ``wrap_mode`` values (Mitsuba's spelling) that every
#: render of the texture honours; the first of each is Mitsuba's default.
FILTER_TYPES = ("bilinear", "nearest")
WRAP_MODES = ("repeat", "mirror", "clamp")


@dataclass
class MeshData:
    """A triangle mesh with per-vertex UVs in Mitsuba's convention.

    Attributes:
        vertices: ``(N, 3)`` float32 world-space positions.
        faces: ``(F, 3)`` int32 vertex indices.
        uvs: ``(N, 2)`` float32 texture coordinates; ``v`` runs *down* the texture image
            (Mitsuba flips OBJ's ``v`` on load), so texel ``(row, col) = (v·H, u·W)``.
        normals: ``(N, 3)`` float32 or None.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    normals: np.ndarray | None = None

    def content_hash(self) -> bytes:
        return b"".join(np.ascontiguousarray(a).tobytes()
                        for a in (self.vertices, self.faces, self.uvs))

    def to_trimesh(self):
        """A trimesh with OBJ-convention UVs (``v`` up), for export and the guidance generator."""
        import trimesh  # local: ~0.3 s to import; only for export and non-Mitsuba formats

        uv = self.uvs.astype(np.float64).copy()
        uv[:, 1] = 1.0 - uv[:, 1]
        m = trimesh.Trimesh(self.vertices, self.faces, process=False,
                            vertex_normals=self.normals)
        m.visual = trimesh.visual.TextureVisuals(uv=uv)
        return m


@dataclass
class SceneInput:
    """What a stylization needs from its input.

    Attributes:
        mesh: geometry and UVs.
        texture: ``(H, W, 3)`` float32 sRGB in [0, 1]: the content texture ``T_C``.
        guide: ``(H, W)`` float32 grey in [0, 1] (dark contour lines) or None.
        style_mask: ``(H, W, 3)`` float32 in [0, 1] style-region colours or None.
        source: the scene or mesh file.
        notices: non-fatal conversions made while reading (resampling, RGBA → RGB ...).
        filter_type, wrap_mode: the reflectance bitmap's lookup (Mitsuba's ``bitmap``
            parameters, checked: one of :data:`FILTER_TYPES` /
            :data:`WRAP_MODES`; Mitsuba's defaults ``bilinear`` and
            ``repeat`` for a bare mesh or where the XML names none). Every render of the
            texture (fragments, Mitsuba, lit previews) looks it up this way.
        texture_format: the texture file's format (suffix, bit depth, linear or sRGB), the
            format the stylized texture is written in too.
    """

    mesh: MeshData
    texture: np.ndarray
    guide: np.ndarray | None = None
    style_mask: np.ndarray | None = None
    source: Path | None = None
    texture_path: Path | None = None
    notices: list[str] = field(default_factory=list)
    hashes: dict[str, str] = field(default_factory=dict)
    filter_type: str = FILTER_TYPES[0]
    wrap_mode: str = WRAP_MODES[0]
    texture_format: ImageFormat = field(default_factory=lambda: ImageFormat(".png"))

    @property
    def sampling(self) -> dict[str, str]:
        """``{"filter_type": ..., "wrap_mode": ...}``: keyword arguments of every texture
        lookup (:func:`~sb_mitsuba.render.render.sample_texture`, the renderers)."""
        return {"filter_type": self.filter_type, "wrap_mode": self.wrap_mode}


def _check_mesh(mesh: MeshData, src: Path) -> MeshData:
    if len(mesh.faces) == 0:
        raise InputError(no_faces(src, len(mesh.vertices)))
    if mesh.uvs is None or len(mesh.uvs) != len(mesh.vertices):
        raise InputError(
            f"mesh {src} has no texture coordinates (UVs); the texture cannot be stylized "
            "without them. Unwrap it first (e.g. Blender's Smart UV Project), or pass "
            "--unwrap to unwrap it automatically with xatlas"
        )
    v = mesh.vertices[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    if not np.isfinite(mesh.vertices).all():
        raise InputError(f"mesh {src} has non-finite vertex positions")
    if area.sum() <= 1e-12 * max(np.ptp(mesh.vertices, 0).max() ** 2, 1e-30):
        raise InputError(f"mesh {src} is degenerate: its triangles have zero total area")
    if not np.isfinite(mesh.uvs).all():
        raise InputError(f"mesh {src} has non-finite texture coordinates (NaN or infinite UVs); "
                         "re-export it, or unwrap it again (--unwrap)")
    t = mesh.uvs[mesh.faces].astype(np.float64)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    if 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum() <= 1e-12:
        raise InputError(f"mesh {src} has degenerate texture coordinates: its triangles have "
                         "zero area in texture space, so no texel can be stylized; unwrap it "
                         "again (e.g. --unwrap)")
    return mesh


def _mesh_from_mitsuba(shape) -> MeshData:
    import mitsuba as mi  # local: imported after the variant is chosen (variant.py)

    p = mi.traverse(shape)
    keys = set(p.keys())
    v = np.array(p["vertex_positions"], dtype=np.float32).reshape(-1, 3)
    f = np.array(p["faces"], dtype=np.int64).reshape(-1, 3).astype(np.int32)
    uv = (np.array(p["vertex_texcoords"], dtype=np.float32).reshape(-1, 2)
          if "vertex_texcoords" in keys and dr_width(p["vertex_texcoords"]) else None)
    n = (np.array(p["vertex_normals"], dtype=np.float32).reshape(-1, 3)
         if "vertex_normals" in keys and dr_width(p["vertex_normals"]) else None)
    return MeshData(v, f, uv, n)


def dr_width(x) -> int:
    import drjit as dr  # local: as mitsuba

    return int(dr.width(x))


def _load_mesh_file(path: Path, unwrap: bool, notices: list[str]
                    ) -> tuple[MeshData, Path | np.ndarray | None]:
    """Load OBJ/PLY with Mitsuba's own loaders (GLB/glTF with trimesh).

    Returns the mesh and the texture its material names (a file, or for GLB/glTF the
    embedded image as float32 sRGB ``(H, W, 3)``), if any.
    """
    import mitsuba as mi  # local: imported after the variant is chosen (variant.py)

    suffix = path.suffix.lower()
    tex_path = None
    if suffix in (".obj", ".ply"):
        # (a PLY keeps Mitsuba's normals, as before)
        has_normals = (check_obj_faces(path, notices) if suffix == ".obj"
                       else check_ply_faces(path) or True)
        try:
            shape = mi.load_dict({"type": suffix[1:], "filename": str(path)})
        except RuntimeError as e:
            raise InputError(f"mesh {path}: Mitsuba cannot load it: {_short(e)}; re-export it "
                             "(triangles or quads, with UVs)") from None
        mesh = _mesh_from_mitsuba(shape)
        if not has_normals:  # Mitsuba's normals crease at the UV seams
            mesh = _weld(mesh)
        tex_path = obj_texture(path) if suffix == ".obj" else ply_texture(path)
    else:
        mesh, tex_path = _load_with_trimesh(path, notices)
    if mesh.uvs is None and unwrap:
        mesh = unwrap_mesh(mesh)
    return _check_mesh(mesh, path), tex_path


def surface_points(vertices: np.ndarray, decimals: int = 6) -> np.ndarray:
    """``(N,)`` int64 id of each vertex's surface point: vertices at the same position (rounded
    to ``decimals``), the copies of a vertex split at a UV seam, share one id."""
    _, point = np.unique(np.round(np.asarray(vertices, np.float64), decimals), axis=0,
                         return_inverse=True)
    return point.reshape(-1)


def welded_normals(vertices: np.ndarray, faces: np.ndarray, decimals: int = 6) -> np.ndarray:
    """``(N, 3)`` float32 unit vertex normals, one per *position*: the area-weighted normals of
    every face around it, whichever copy of a split vertex (UV seam) each face uses.

    Why: Mitsuba computes an OBJ's missing normals per vertex *as split at UV seams*, so the
    two copies of a seam vertex get different normals (on spot up to 67°, median 13°) and a
    lit render's shading steps along every seam (up to 3 % of the brightness in a Cycles
    close-up of spot's GLB; issue 11, docs/DESIGN.md §7 optim).
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    point = surface_points(v, decimals)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 · area
    acc = np.zeros((int(point.max()) + 1, 3))
    for k in range(3):
        np.add.at(acc, point[f[:, k]], fn)
    n = acc[point]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 0, n / np.maximum(length, 1e-30), [0.0, 0.0, 1.0]).astype(np.float32)


def _weld(mesh: MeshData) -> MeshData:
    """``mesh`` with :func:`welded_normals` (unchanged when it has no vertex normals)."""
    if mesh.normals is None:
        return mesh
    return MeshData(mesh.vertices, mesh.faces, mesh.uvs,
                    welded_normals(mesh.vertices, mesh.faces))


def base_colour_image(material):
    """A trimesh material's base-colour image (PIL), or None."""
    return (getattr(material, "baseColorTexture", None)
            or getattr(material, "image", None))


def gltf_textured_nodes(scene) -> tuple[object | None, list[str]]:
    """The base-colour image of a glTF/GLB scene (a ``trimesh.Scene``) and the nodes whose
    geometry (with UVs) uses it: what is stylized, and what ``stylized.glb`` gets the stylized
    image on. ``(None, [])`` when no material has one, or several different images do (then
    the whole scene is stylized as one mesh, its materials packed into one atlas)."""
    import hashlib

    found: dict[bytes, tuple[object, list[str]]] = {}
    for node in scene.graph.nodes_geometry:
        geom = scene.geometry[scene.graph[node][1]]
        visual = getattr(geom, "visual", None)
        image = base_colour_image(getattr(visual, "material", None))
        if image is None or getattr(visual, "uv", None) is None:
            continue
        key = hashlib.sha1(f"{image.size}{image.mode}".encode() + image.tobytes()).digest()
        found.setdefault(key, (image, []))[1].append(node)
    if len(found) != 1:
        return None, []
    ((image, nodes),) = found.values()
    return image, sorted(nodes)


def _concatenate(parts: list):
    """One trimesh of ``parts`` (all textured with one image) keeping their own UVs: no atlas
    (``trimesh.util.concatenate`` packs materials that are not the same object)."""
    import trimesh

    offsets = np.cumsum([0] + [len(m.vertices) for m in parts[:-1]])
    tm = trimesh.Trimesh(np.concatenate([m.vertices for m in parts]),
                         np.concatenate([m.faces + o for m, o in zip(parts, offsets, strict=True)]),
                         vertex_normals=np.concatenate([m.vertex_normals for m in parts]),
                         process=False)
    tm.visual = trimesh.visual.TextureVisuals(uv=np.concatenate([m.visual.uv for m in parts]))
    return tm


def _load_with_trimesh(path: Path, notices: list[str]
                       ) -> tuple[MeshData, np.ndarray | None]:
    """A glTF/GLB mesh and its material's base-colour image: the nodes that use the scene's
    one base-colour image (:func:`gltf_textured_nodes`, transforms applied), or else all
    its primitives as one (materials packed into one atlas)."""
    import trimesh  # local: ~0.3 s to import

    try:
        scene = trimesh.load(str(path), force="scene", process=False)
        image, nodes = gltf_textured_nodes(scene)
        if image is None:
            tm = trimesh.load(str(path), force="mesh", process=False)
        else:
            parts = [scene.geometry[scene.graph[n][1]].copy().apply_transform(scene.graph[n][0])
                     for n in nodes]
            tm = _concatenate(parts)
    except Exception as e:  # trimesh raises many kinds
        raise InputError(f"mesh {path} cannot be read: {e}; re-export it as glTF 2.0 "
                         "(.glb/.gltf), OBJ or PLY") from None
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise InputError(no_faces(path, len(getattr(tm, "vertices", []))))
    others = sorted(set(scene.graph.nodes_geometry) - set(nodes)) if nodes else []
    if others:
        notices.append(f"{path.name}: {len(others)} node(s) without its base-colour texture "
                       f"({', '.join(others[:5])}{', ...' if len(others) > 5 else ''}) are "
                       "not stylized; stylized.glb keeps them as they are")
    if image is None:
        material = getattr(tm.visual, "material", None)
        image = base_colour_image(material)
    texture = None
    if image is not None:
        if image.mode not in ("RGB", "L"):
            notices.append(f"texture of {path.name}: dropped its {image.mode} alpha")
        texture = np.asarray(image.convert("RGB"), np.float32) / 255.0
    uv = getattr(tm.visual, "uv", None)
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float32).copy()
        uv[:, 1] = 1.0 - uv[:, 1]
    mesh = MeshData(np.asarray(tm.vertices, np.float32), np.asarray(tm.faces, np.int32), uv,
                    np.asarray(tm.vertex_normals, np.float32))
    return mesh, texture


def unwrap_mesh(mesh: MeshData) -> MeshData:
    """Automatic UV unwrapping with xatlas (``pip install xatlas``); vertices split at seams."""
    try:
        import xatlas  # local: an optional dependency (extra "unwrap")
    except ImportError:
        raise InputError("--unwrap needs the xatlas package: pip install xatlas") from None
    vmap, faces, uvs = xatlas.parametrize(mesh.vertices, mesh.faces)
    uvs = uvs.astype(np.float32)
    uvs[:, 1] = 1.0 - uvs[:, 1]
    return MeshData(mesh.vertices[vmap], faces.astype(np.int32), uvs, None)


def _short(e: Exception) -> str:
    msg = str(e).strip().splitlines()
    return msg[-1] if msg else type(e).__name__


def _xml_bitmaps(path: Path) -> tuple[Path | None, dict[str, Path], int, dict[str, str]]:
    """(reflectance bitmap of the first shape, {id: bitmap file} of textures, #shapes,
    {"filter_type", "wrap_mode"} of that bitmap, checked, Mitsuba's defaults where absent)."""
    root = ET.parse(path).getroot()
    base = path.parent

    def filename(tex: ET.Element) -> Path | None:
        for s in tex.iter("string"):
            if s.get("name") == "filename":
                return base / s.get("value", "")
        return None

    named: dict[str, Path] = {}
    elements: dict[str, ET.Element] = {}
    for tex in root.iter("texture"):
        if tex.get("type") == "bitmap" and tex.get("id") and filename(tex) is not None:
            named[tex.get("id")] = filename(tex)
            elements[tex.get("id")] = tex
    shapes = [s for s in root.iter("shape")]
    reflectance = element = None
    for shape in shapes:
        for tex in shape.iter("texture"):
            if tex.get("name") == "reflectance" and tex.get("type") == "bitmap":
                reflectance, element = filename(tex), tex
                break
        for ref in shape.iter("ref"):
            if ref.get("name") == "reflectance" and ref.get("id") in named:
                reflectance, element = named[ref.get("id")], elements[ref.get("id")]
        if reflectance is not None:
            break
    defaults = {d.get("name"): d.get("value", "") for d in root.iter("default")}
    sampling = {"filter_type": FILTER_TYPES[0], "wrap_mode": WRAP_MODES[0]}
    for s in (element.findall("string") if element is not None else []):
        key, allowed = s.get("name"), {"filter_type": FILTER_TYPES, "wrap_mode": WRAP_MODES}
        if key in allowed:
            value = s.get("value", "")
            value = defaults.get(value[1:], value) if value.startswith("$") else value
            if value not in allowed[key]:
                raise InputError(f"scene {path}: the texture's bitmap {key} is {value!r}; "
                                 f"expected one of {', '.join(map(repr, allowed[key]))}")
            sampling[key] = value
    return reflectance, named, len(shapes), sampling


#: Shape plugins that load as :class:`mitsuba.Mesh`.
_MESH_TYPES = ("obj", "ply", "serialized", "rectangle", "cube")


def _load_xml(path: Path, unwrap: bool, notices: list[str]
              ) -> tuple[MeshData, Path | None, dict[str, Path], dict[str, str]]:
    import mitsuba as mi  # local: imported after the variant is chosen (variant.py)

    authored = True  # normals as Mitsuba gives them, unless an OBJ had none of its own
    with contextlib.suppress(ET.ParseError):  # huge bitmaps: refused before Mitsuba decodes them
        reflectance, named, _, _ = _xml_bitmaps(path)  # (checks filter_type and wrap_mode)
        for what, p in [("texture", reflectance), *named.items()]:
            if p is not None and Path(p).is_file():
                check_image_size(p, f"{what} of scene {path.name}")
        # Meshes without faces or with folding polygons: refused before Mitsuba loads them.
        for shape in ET.parse(path).getroot().iter("shape"):
            for s in shape.findall("string"):  # the shape's own, not its textures'
                f = path.parent / s.get("value", "")
                if s.get("name") != "filename" or not f.is_file():
                    continue
                if shape.get("type") == "obj":
                    authored = check_obj_faces(f, notices)
                elif shape.get("type") == "ply":
                    check_ply_faces(f)
    try:
        scene = mi.load_file(str(path))
    except Exception as e:
        raise InputError(f"scene {path}: Mitsuba rejected it: {_short(e)}") from None
    try:
        reflectance, named, _, sampling = _xml_bitmaps(path)
        # Mitsuba merges meshes that share a BSDF into one, so count them in the XML too.
        n_xml = sum(s.get("type") in _MESH_TYPES for s in ET.parse(path).getroot().iter("shape"))
    except ET.ParseError as e:
        raise InputError(f"scene {path} is not valid XML: {e}") from None
    meshes = [s for s in scene.shapes() if isinstance(s, mi.Mesh)]
    if not meshes:
        raise InputError(f"scene {path} has no mesh shape; expected one obj/ply shape with a "
                         "diffuse BSDF whose reflectance is a bitmap")
    n_meshes = max(len(meshes), n_xml)
    if n_meshes > 1:
        raise InputError(
            f"scene {path} has {n_meshes} mesh shapes; expected exactly one textured mesh "
            "to stylize. Remove the others (or merge them into one mesh with one UV atlas)"
        )
    mesh = _mesh_from_mitsuba(meshes[0])
    if not authored:  # Mitsuba's normals crease at the UV seams
        mesh = _weld(mesh)
    if mesh.uvs is None and unwrap:
        mesh = unwrap_mesh(mesh)
    return _check_mesh(mesh, path), reflectance, named, sampling


def _fit(img: np.ndarray, shape: tuple[int, int], what: str, notices: list[str],
         nearest: bool = False) -> np.ndarray:
    if img.shape[:2] != shape:
        notices.append(f"{what} is {img.shape[1]}x{img.shape[0]}, the texture "
                       f"{shape[1]}x{shape[0]}: resampled to the texture's size")
        img = resize_image(img, shape, nearest=nearest)
    return img


def load_scene(path: str | Path, *, texture: str | Path | None = None,
               guide: str | Path | None = None, style_mask: str | Path | None = None,
               unwrap: bool = False) -> SceneInput:
    """Read a scene XML or a bare mesh (OBJ/PLY/GLB) and its textures.

    Args:
        path: ``.xml`` Mitsuba scene, or a mesh file.
        texture, guide, style_mask: files overriding what the scene declares.
        unwrap: unwrap meshes without UVs with xatlas instead of refusing them.

    Raises:
        InputError: the file is missing, Mitsuba rejects it, the mesh has no UVs, ...
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"scene file {path} does not exist")
    if path.is_dir():
        raise InputError(f"scene {path} is a folder; pass the .xml or mesh file inside it")
    named: dict[str, Path] = {}
    sampling: dict[str, str] = {}
    notices: list[str] = []
    suffix = path.suffix.lower()
    if suffix == ".xml":
        mesh, tex_path, named, sampling = _load_xml(path, unwrap, notices)
    elif suffix in MESH_SUFFIXES:
        mesh, tex_path = _load_mesh_file(path, unwrap, notices)
    else:
        raise InputError(f"scene {path}: unknown file type {suffix!r}; expected a Mitsuba "
                         f".xml scene or a mesh ({', '.join(MESH_SUFFIXES)})")
    if texture is not None:
        tex_path = Path(texture)
    if tex_path is None:
        raise InputError(f"{path} names no texture (its material has no base-colour image); "
                         "pass one with --texture T.png")
    if isinstance(tex_path, np.ndarray):  # a GLB's embedded base colour
        tex, tex_path, tex_format = tex_path, path, ImageFormat(".png")
    else:
        tex = load_image(tex_path, what="texture", notices=notices)
        tex_format = image_format(tex_path)
    shape = tex.shape[:2]
    if shape[0] != shape[1]:
        notices.append(f"texture {tex_path} is not square ({shape[1]}x{shape[0]}); that is "
                       "fine, it is optimized at its own aspect ratio")
    guide_path = Path(guide) if guide is not None else named.get("guide")
    mask_path = Path(style_mask) if style_mask is not None else named.get("style_mask")
    g = m = None
    hashes = {"texture": file_sha256(tex_path)}  # (of the GLB itself for an embedded one)
    if guide_path is not None:
        g = _fit(load_image(guide_path, what="guidance texture", mode="gray", notices=notices),
                 shape, f"guidance texture {guide_path}", notices)
        hashes["guide"] = file_sha256(guide_path)
    if mask_path is not None:
        m = _fit(load_image(mask_path, what="style-mask texture", notices=notices), shape,
                 f"style-mask texture {mask_path}", notices, nearest=True)
        hashes["style_mask"] = file_sha256(mask_path)
    return SceneInput(mesh, tex, g, m, path, tex_path, notices, hashes, **sampling,
                      texture_format=tex_format)
