"""Scenes with several shapes: the textured ones stylized together, the others as occluders.

A scene XML with more than one mesh shape is read shape by shape (each ``<shape>`` element
loaded by Mitsuba on its own, ``to_world`` baked in, so the ids of the XML stay attached to
their geometry; Mitsuba's own scene loader merges shapes that share a material). A shape
whose BSDF has a ``bitmap`` reflectance is *textured*; shapes that use the same texture file
share it. Every other shape (a ground plane, a wall) is an *occluder*: rendered, so that it
hides what it covers from the views, and never changed.

The textures are packed side by side into one **atlas** (:func:`pack`), gutters between
them, and each shape's UVs are moved into its texture's box (:func:`atlas_uvs`): the rest of
the pipeline optimizes one texture, jointly, from the same views, with occlusion between the
shapes as rendered. The run writes the atlas and each texture cut back out at its own size
and format (:func:`split`). Guidance and style-mask textures are given per shape in the XML as
bitmap textures with ids ``guide_<shape id>`` and ``style_mask_<shape id>`` (``guide`` and
``style_mask`` when only one texture is stylized).

Owns reading several shapes into one stylized mesh, its occluders and the atlas; it must not
render or precompute.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .bitmaps import ImageFormat, image_format
from .imageio import resize_image
from .mesh import MeshData, check_mesh, merge_meshes, mesh_from_mitsuba, weld

#: Texels between two textures of the atlas (at the atlas's own resolution), at least; the
#: coarsest scale's bilinear taps at a box's edge must not reach the next texture.
MIN_GUTTER = 16
#: UVs may reach this far past [0, 1] (a chart's edge over the border) in a packed scene: the
#: gutter around the texture's box is made as wide; farther means a tiling texture, refused.
MAX_OVERHANG = 0.1


@dataclass(frozen=True)
class TexturePart:
    """One stylized texture of a multi-shape scene and where it lies in the atlas.

    Attributes:
        name: file-safe name of the outputs (the shapes' ids, or the texture file's stem).
        shapes: ids of the XML shapes that use it.
        path: its file; fmt: its :class:`ImageFormat`, the stylized copy's format too.
        size: ``(H, W)`` of the texture file.
        box: ``(y0, x0, h, w)`` texels of the atlas (at the atlas's input resolution).
        sampling: the bitmap's ``filter_type`` and ``wrap_mode``.
    """

    name: str
    shapes: tuple[str, ...]
    path: Path
    fmt: ImageFormat
    size: tuple[int, int]
    box: tuple[int, int, int, int]
    sampling: tuple[tuple[str, str], ...] = ()


@dataclass(frozen=True)
class ShapeSpec:
    """A ``<shape>`` element of the XML: its id (``shape<k>`` when it has none), plugin type,
    the element, and its reflectance bitmap (file and the bitmap element) or None."""

    id: str
    type: str
    element: ET.Element
    texture: Path | None
    bitmap: ET.Element | None


def _value(s: ET.Element, defaults: dict[str, str]) -> str:
    v = s.get("value", "")
    return defaults.get(v[1:], v) if v.startswith("$") else v


def _filename(el: ET.Element, base: Path, defaults: dict[str, str]) -> Path | None:
    for s in el.findall("string"):
        if s.get("name") == "filename":
            return base / _value(s, defaults)
    return None


def xml_shapes(path: Path) -> list[ShapeSpec]:
    """Every ``<shape>`` of the scene XML ``path`` with its reflectance bitmap, if any: an
    inline ``<texture name="reflectance" type="bitmap">`` anywhere in its BSDF (also inside a
    ``twosided``), a ``<ref name="reflectance">`` to a bitmap, or a ``<ref>`` to a BSDF
    declared at the top level that has one."""
    root = ET.parse(path).getroot()
    base = path.parent
    defaults = {d.get("name"): d.get("value", "") for d in root.iter("default")}
    by_id = {el.get("id"): el for el in root if el.get("id")}

    def reflectance(el: ET.Element, depth: int = 0) -> ET.Element | None:
        for tex in el.iter("texture"):
            if tex.get("name") == "reflectance" and tex.get("type") == "bitmap":
                return tex
        for ref in el.iter("ref"):
            target = by_id.get(ref.get("id"))
            if target is None or depth > 4:
                continue
            if ref.get("name") == "reflectance" and target.tag == "texture" \
                    and target.get("type") == "bitmap":
                return target
            if target.tag == "bsdf":
                found = reflectance(target, depth + 1)
                if found is not None:
                    return found
        return None

    specs = []
    for k, shape in enumerate(root.iter("shape")):
        bitmap = reflectance(shape)
        file = _filename(bitmap, base, defaults) if bitmap is not None else None
        specs.append(ShapeSpec(shape.get("id") or f"shape{k}", shape.get("type", ""), shape,
                               file, bitmap if file is not None else None))
    return specs


def geometry_xml(root: ET.Element, base: Path, spec: ShapeSpec) -> str:
    """A scene XML holding only ``spec``'s geometry: its element without BSDFs or references
    (so no texture is decoded), file names made absolute (against ``base``, the XML's folder),
    the defaults of the scene ``root`` kept."""
    defaults = {d.get("name"): d.get("value", "") for d in root.iter("default")}
    el = ET.fromstring(ET.tostring(spec.element))
    for child in list(el):
        if child.tag in ("bsdf", "ref", "emitter", "medium"):
            el.remove(child)
    for s in el.findall("string"):
        if s.get("name") == "filename":
            s.set("value", str((base / _value(s, defaults)).resolve()))
    head = "".join(ET.tostring(d, encoding="unicode") for d in root.findall("default"))
    return (f'<scene version="{root.get("version", "3.0.0")}">{head}'
            f"{ET.tostring(el, encoding='unicode')}</scene>")


def pack(sizes: list[tuple[int, int]], gutter: int | None = None, reach: int = 0
         ) -> tuple[tuple[int, int], list[tuple[int, int, int, int]]]:
    """Boxes ``(y0, x0, h, w)`` of textures of ``sizes`` ``(H, W)`` placed left to right on
    one row, ``gutter`` texels apart and around (default: :data:`MIN_GUTTER`, 2 % of the
    largest side or ``reach``, the texels a chart runs past its box, whichever is largest);
    returns ``((H, W) of the atlas, boxes)``."""
    g = gutter if gutter is not None else max(MIN_GUTTER, round(0.02 * max(map(max, sizes))),
                                              reach)
    boxes, x = [], g
    for h, w in sizes:
        boxes.append((g, x, h, w))
        x += w + g
    return (max(h for h, _ in sizes) + 2 * g, x), boxes


def atlas_uvs(uvs: np.ndarray, box: tuple[int, int, int, int],
              atlas_shape: tuple[int, int]) -> np.ndarray:
    """``(N, 2)`` float32 UVs of a texture (Mitsuba's convention: texel ``(v·H, u·W)``, in
    [0, 1]) moved into its ``box`` of an atlas of ``atlas_shape`` ``(H, W)``."""
    y0, x0, h, w = box
    H, W = atlas_shape
    out = np.empty_like(uvs, dtype=np.float32)
    out[:, 0] = (x0 + uvs[:, 0] * w) / W
    out[:, 1] = (y0 + uvs[:, 1] * h) / H
    return out


def paste(images: list[np.ndarray | None], boxes: list[tuple[int, int, int, int]],
          atlas_shape: tuple[int, int], fill: float) -> np.ndarray:
    """The atlas ``(H, W[, C])`` float32 of ``images`` (each resampled to its box; None:
    ``fill``), boxes on one row as :func:`pack` places them; the gutters repeat the nearest
    box's edge texels, so a bilinear tap over a box's border reads its own texture."""
    first = next(i for i in images if i is not None)
    out = np.full(tuple(atlas_shape) + first.shape[2:], fill, np.float32)
    H, W = atlas_shape
    order = sorted(range(len(boxes)), key=lambda k: boxes[k][1])
    for k in order:
        y0, x0, h, w = boxes[k]
        if images[k] is not None:
            out[y0:y0 + h, x0:x0 + w] = resize_image(np.asarray(images[k], np.float32), (h, w))
    # each box owns the columns up to halfway to its neighbours and every row
    edges = [0] + [(boxes[a][1] + boxes[a][3] + boxes[b][1]) // 2
                   for a, b in zip(order, order[1:], strict=False)] + [W]
    own = np.zeros_like(out)
    for k, lo, hi in zip(order, edges, edges[1:], strict=False):
        y0, x0, h, w = boxes[k]
        rows = np.clip(np.arange(H), y0, y0 + h - 1)
        cols = np.clip(np.arange(lo, hi), x0, x0 + w - 1)
        own[:, lo:hi] = out[np.ix_(rows, cols)]
    return own


def split(atlas: np.ndarray, parts: list[TexturePart],
          atlas_shape: tuple[int, int]) -> list[np.ndarray]:
    """Each part's texture cut out of ``atlas`` (any resolution of an atlas of input shape
    ``atlas_shape``) and resampled to the part's own size."""
    sy, sx = atlas.shape[0] / atlas_shape[0], atlas.shape[1] / atlas_shape[1]
    out = []
    for p in parts:
        y0, x0, h, w = p.box
        crop = atlas[round(y0 * sy):round((y0 + h) * sy), round(x0 * sx):round((x0 + w) * sx)]
        out.append(resize_image(np.asarray(crop, np.float32), p.size))
    return out


def part_map(parts: list[TexturePart], atlas_shape: tuple[int, int],
             shape: tuple[int, int]) -> np.ndarray:
    """``(H, W)`` int64 of ``shape`` (the atlas at any resolution): the index of the part each
    texel belongs to, the gutters split halfway between neighbouring boxes (as :func:`paste`
    fills them)."""
    order = sorted(range(len(parts)), key=lambda k: parts[k].box[1])
    edges = [0] + [(parts[a].box[1] + parts[a].box[3] + parts[b].box[1]) / 2
                   for a, b in zip(order, order[1:], strict=False)] + [atlas_shape[1]]
    x = (np.arange(shape[1]) + 0.5) * atlas_shape[1] / shape[1]
    col = np.asarray(order)[np.searchsorted(edges[1:-1], x, side="right")]
    return np.broadcast_to(col[None, :], shape).astype(np.int64)


def part_name(spec_ids: list[str], path: Path, taken: set[str]) -> str:
    """A file-safe output name for a texture: its shapes' ids, else its file's stem."""
    raw = "+".join(spec_ids) if len(spec_ids) <= 3 else path.stem
    name = "".join(c if c.isalnum() or c in "-_+" else "_" for c in raw) or "texture"
    base, k = name, 2
    while name in taken:
        name, k = f"{base}_{k}", k + 1
    taken.add(name)
    return name


def check_selection(specs: list[ShapeSpec], only: list[str] | None, path: Path) -> None:
    """``--shape`` ids must name textured shapes of the scene."""
    if not only:
        return
    textured = [s.id for s in specs if s.texture is not None]
    unknown = [i for i in only if i not in textured]
    if unknown:
        raise InputError(f"scene {path}: --shape {', '.join(unknown)}: expected the id of a "
                         f"textured shape, one of {', '.join(textured) or '(none)'}")


#: Shape plugins that load as :class:`mitsuba.Mesh`.
MESH_TYPES = ("obj", "ply", "serialized", "rectangle", "cube", "disk")


@dataclass
class Packed:
    """A multi-shape scene read for stylization: the textured shapes as one mesh with its UVs
    in the atlas (the untextured ones as its ``occluders``), the atlas ``(H, W, 3)`` float32
    sRGB, its parts, the guidance/style-mask atlases (or None), the bitmap lookup and
    ``{what: sha256}`` of the files read."""

    mesh: MeshData
    texture: np.ndarray
    parts: list[TexturePart]
    guide: np.ndarray | None
    style_mask: np.ndarray | None
    sampling: dict[str, str]
    hashes: dict[str, str]
    fmt: ImageFormat


def _sampling(bitmap: ET.Element, defaults: dict[str, str]) -> tuple[tuple[str, str], ...]:
    keep = ("filter_type", "wrap_mode")
    return tuple(sorted((s.get("name"), _value(s, defaults)) for s in bitmap.findall("string")
                        if s.get("name") in keep))


def load_shapes(path: Path, specs: list[ShapeSpec], named: dict[str, Path],
                notices: list[str], *, only: list[str] | None = None) -> Packed:
    """Read the multi-shape scene ``path`` (its :func:`xml_shapes` ``specs``, ``named``
    bitmap textures by id): see the module docstring. ``only``: ids of the textured shapes
    to stylize (``--shape``); the other shapes become occluders."""
    import mitsuba as mi  # local: imported after the variant is chosen (variant.py)

    from .imageio import check_image_size, file_sha256, load_image
    from .meshfiles import check_obj_faces, check_ply_faces

    check_selection(specs, only, path)
    root = ET.parse(path).getroot()
    defaults = {d.get("name"): d.get("value", "") for d in root.iter("default")}
    stylized: dict[Path, list[tuple[ShapeSpec, MeshData]]] = {}
    occluders: list[MeshData] = []
    for spec in specs:
        authored = True
        geo = _filename(spec.element, path.parent, defaults)
        if geo is not None and geo.is_file():  # refused before Mitsuba loads them
            if spec.type == "obj":
                authored = check_obj_faces(geo, notices)
            elif spec.type == "ply":
                check_ply_faces(geo)
        try:
            loaded = mi.load_string(geometry_xml(root, path.parent, spec))
        except Exception as e:
            msg = str(e).strip().splitlines()
            raise InputError(f"scene {path}: shape {spec.id!r}: Mitsuba rejected it: "
                             f"{msg[-1] if msg else type(e).__name__}") from None
        shapes = [s for s in loaded.shapes() if isinstance(s, mi.Mesh)]
        if not shapes:
            notices.append(f"{path.name}: shape {spec.id!r} ({spec.type}) is not a mesh; "
                           "it is left out")
            continue
        mesh = mesh_from_mitsuba(shapes[0])
        mesh = mesh if authored else weld(mesh)
        if spec.texture is not None and (not only or spec.id in only):
            check_mesh(mesh, Path(f"{path}: shape {spec.id!r}"))
            stylized.setdefault(spec.texture.resolve(), []).append((spec, mesh))
        else:
            occluders.append(mesh)
    if not stylized:
        raise InputError(f"scene {path} has no shape whose material has a bitmap reflectance; "
                         "expected at least one textured obj/ply shape to stylize")
    textures, parts, taken = [], [], set()
    hashes: dict[str, str] = {}
    for tex_path, users in stylized.items():
        check_image_size(tex_path, f"texture of scene {path.name}")
        img = load_image(tex_path, what="texture", notices=notices)
        textures.append(img)
        ids = [s.id for s, _ in users]
        name = part_name(ids, tex_path, taken)
        hashes[f"texture:{name}"] = file_sha256(tex_path)
        parts.append(TexturePart(name, tuple(ids), tex_path, image_format(tex_path),
                                 img.shape[:2], (0, 0) + img.shape[:2],
                                 _sampling(users[0][0].bitmap, defaults)))
    if len(parts) == 1:
        atlas_shape, boxes = parts[0].size, [parts[0].box]
        atlas = textures[0]
    else:
        over = 0.0  # texels a chart reaches past its texture's border: kept in the gutter
        for part, users in zip(parts, stylized.values(), strict=True):
            for spec, mesh in users:
                lo, hi = mesh.uvs.min(0), mesh.uvs.max(0)
                reach = max(float((-lo).max()), float((hi - 1).max()), 0.0)
                if reach > MAX_OVERHANG:
                    raise InputError(
                        f"scene {path}: shape {spec.id!r} has UVs up to {reach:.2f} outside "
                        f"[0, 1] (a tiling texture); the {len(parts)} textures of this scene "
                        "are packed into one atlas, which needs UVs inside [0, 1]. Stylize "
                        f"it alone with --shape {spec.id}")
                over = max(over, reach * max(part.size))
        atlas_shape, boxes = pack([p.size for p in parts], reach=int(np.ceil(over)) + 4)
        parts = [TexturePart(p.name, p.shapes, p.path, p.fmt, p.size, b, p.sampling)
                 for p, b in zip(parts, boxes, strict=True)]
        atlas = paste(textures, boxes, atlas_shape, 0.5)
    meshes = []
    for part, users in zip(parts, stylized.values(), strict=True):
        for _, mesh in users:
            if len(parts) > 1:
                mesh = MeshData(mesh.vertices, mesh.faces,
                                atlas_uvs(mesh.uvs, part.box, atlas_shape), mesh.normals)
            meshes.append(mesh)
    merged = merge_meshes(meshes)
    if occluders:
        merged.occluders = merge_meshes(occluders)
    samplings = {p.sampling for p in parts}
    if len(samplings) > 1:
        notices.append(f"{path.name}: the textures' bitmaps are looked up differently; all "
                       f"are rendered as {parts[0].name}'s")
    sampling = dict(parts[0].sampling)
    maps = {}
    for what, fill, mode in (("guide", 1.0, "gray"), ("style_mask", 0.0, "rgb")):
        files = [next((named[f"{what}_{i}"] for i in p.shapes if f"{what}_{i}" in named),
                      named.get(what) if len(parts) == 1 else None) for p in parts]
        if not any(files):
            maps[what] = None
            continue
        imgs = [load_image(f, what=what.replace("_", "-") + " texture", mode=mode,
                           notices=notices) if f else None for f in files]
        maps[what] = paste(imgs, boxes, atlas_shape, fill)
        for p, f in zip(parts, files, strict=True):
            if f:
                hashes[f"{what}:{p.name}"] = file_sha256(f)
    fmts = {p.fmt for p in parts}
    return Packed(merged, atlas, parts, maps["guide"], maps["style_mask"], sampling, hashes,
                  parts[0].fmt if len(fmts) == 1 else ImageFormat(".png"))
