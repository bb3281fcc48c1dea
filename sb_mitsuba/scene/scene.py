"""Scene input: a Mitsuba scene XML, or a bare mesh file.

The XML's mesh is an ``obj``/``ply`` shape with a ``diffuse`` BSDF whose ``reflectance`` is a
``bitmap``. The guidance texture and the style-mask texture may be declared in the same XML
as bitmap textures with ids ``guide`` and ``style_mask`` (see ``scenes/spot/spot.xml``), or
given on the command line, which wins.

Geometry is taken from the scene Mitsuba loaded (``to_world`` baked in, vertices split at UV
seams); file names of textures come from the XML itself, so textures are read in sRGB
without Mitsuba's linearisation.

A scene XML with several shapes is read by shapes.py: its textured shapes are stylized
together in one texture atlas, the others are occluders.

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
from .mesh import MeshData, check_mesh, mesh_from_mitsuba, weld
from .meshfiles import check_obj_faces, check_ply_faces, no_faces, obj_texture, ply_texture
from .shapes import MESH_TYPES, TexturePart, load_shapes, xml_shapes

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")
#: The bitmap plugin's ``filter_type`` and ``wrap_mode`` values (Mitsuba's spelling) that every
#: render of the texture honours; the first of each is Mitsuba's default.
FILTER_TYPES = ("bilinear", "nearest")
WRAP_MODES = ("repeat", "mirror", "clamp")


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
        parts: a multi-shape scene's textures in the atlas ``texture`` (shapes.py); empty
            for one shape.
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
    parts: list[TexturePart] = field(default_factory=list)

    @property
    def sampling(self) -> dict[str, str]:
        """``{"filter_type": ..., "wrap_mode": ...}``: keyword arguments of every texture
        lookup (:func:`~sb_mitsuba.render.render.sample_texture`, the renderers)."""
        return {"filter_type": self.filter_type, "wrap_mode": self.wrap_mode}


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
        mesh = mesh_from_mitsuba(shape)
        if not has_normals:  # Mitsuba's normals crease at the UV seams
            mesh = weld(mesh)
        tex_path = obj_texture(path) if suffix == ".obj" else ply_texture(path)
    else:
        mesh, tex_path = _load_with_trimesh(path, notices)
    if mesh.uvs is None and unwrap:
        mesh = unwrap_mesh(mesh)
    return check_mesh(mesh, path), tex_path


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
        n_xml = sum(s.get("type") in MESH_TYPES for s in ET.parse(path).getroot().iter("shape"))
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
    mesh = mesh_from_mitsuba(meshes[0])
    if not authored:  # Mitsuba's normals crease at the UV seams
        mesh = weld(mesh)
    if mesh.uvs is None and unwrap:
        mesh = unwrap_mesh(mesh)
    return check_mesh(mesh, path), reflectance, named, sampling


def _fit(img: np.ndarray, shape: tuple[int, int], what: str, notices: list[str],
         nearest: bool = False) -> np.ndarray:
    if img.shape[:2] != shape:
        notices.append(f"{what} is {img.shape[1]}x{img.shape[0]}, the texture "
                       f"{shape[1]}x{shape[0]}: resampled to the texture's size")
        img = resize_image(img, shape, nearest=nearest)
    return img


def load_scene(path: str | Path, *, texture: str | Path | None = None,
               guide: str | Path | None = None, style_mask: str | Path | None = None,
               unwrap: bool = False, shapes: list[str] | None = None) -> SceneInput:
    """Read a scene XML or a bare mesh (OBJ/PLY/GLB) and its textures.

    Args:
        path: ``.xml`` Mitsuba scene, or a mesh file.
        texture, guide, style_mask: files overriding what the scene declares.
        unwrap: unwrap meshes without UVs with xatlas instead of refusing them.
        shapes: ids of the textured shapes of a scene XML to stylize (default: all).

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
        try:
            specs = xml_shapes(path)
        except ET.ParseError:
            specs = []  # Mitsuba says what is wrong with it (below)
        if len(specs) > 1 or shapes:
            return _load_packed(path, specs, notices, texture=texture, guide=guide,
                                style_mask=style_mask, shapes=shapes)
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


def _load_packed(path: Path, specs: list, notices: list[str], *, texture, guide, style_mask,
                 shapes: list[str] | None) -> SceneInput:
    """A scene XML with several shapes (shapes.py), the command line's guidance and
    style-mask textures in place of the XML's: of the texture's size for one stylized
    texture, of the atlas's (a run's ``guide.png``) for several."""
    if texture is not None:
        raise InputError(f"scene {path} has {len(specs)} shapes: each names its texture in "
                         "the XML, so --texture cannot replace them; edit the XML instead")
    _, named, _, _ = _xml_bitmaps(path)  # (checks filter_type and wrap_mode)
    packed = load_shapes(path, specs, named, notices, only=shapes)
    for key, allowed in (("filter_type", FILTER_TYPES), ("wrap_mode", WRAP_MODES)):
        value = packed.sampling.setdefault(key, allowed[0])
        if value not in allowed:
            raise InputError(f"scene {path}: the texture's bitmap {key} is {value!r}; "
                             f"expected one of {', '.join(map(repr, allowed))}")
    shape = packed.texture.shape[:2]
    maps = {"guide": packed.guide, "style_mask": packed.style_mask}
    for what, given, mode in (("guide", guide, "gray"), ("style_mask", style_mask, "rgb")):
        if given is None:
            continue
        label = "guidance texture" if what == "guide" else "style-mask texture"
        img = load_image(given, what=label, mode=mode, notices=notices)
        if len(packed.parts) > 1 and img.shape[:2] != shape:
            raise InputError(
                f"{label} {given} is {img.shape[1]}x{img.shape[0]}; scene {path} packs "
                f"{len(packed.parts)} textures into a {shape[1]}x{shape[0]} atlas, so it must "
                f"be that size (a run's guide.png is), or be declared per shape in the XML "
                f"(<texture type=\"bitmap\" id=\"{what}_SHAPE_ID\">)")
        maps[what] = _fit(img, shape, f"{label} {given}", notices, nearest=what != "guide")
        packed.hashes[what] = file_sha256(given)
    return SceneInput(packed.mesh, packed.texture, maps["guide"], maps["style_mask"], path,
                      packed.parts[0].path, notices, packed.hashes, **packed.sampling,
                      texture_format=packed.fmt, parts=packed.parts)
