"""Blender-side helpers: what the active mesh lacks, its content texture, writing the mesh and
images for the CLI, and wiring images into the material. Each returns a message instead of
raising for the bad states a user can reach."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

#: Labels of the image nodes the add-on creates (the original texture node is never touched).
GUIDE_LABEL = "Style Brush guidance"
RESULT_LABEL = "Style Brush result"
#: The result before the last one (unlinked): Previous result swaps it with the shown one.
PREVIOUS_LABEL = "Style Brush previous result"
#: The texture so far of a run in flight (``--live-every``), shown until the run ends.
LIVE_LABEL = "Style Brush live"
OURS = (GUIDE_LABEL, RESULT_LABEL, PREVIOUS_LABEL, LIVE_LABEL)
#: Custom property on a result node: the name of the texture node it was made from.
SOURCE_KEY = "stylebrush_source"
#: Custom property on a result node: the run folder it came from.
RUN_KEY = "stylebrush_run"
#: Custom property on the live node: the node that was on the Base Color before it.
SHOWN_KEY = "stylebrush_shown"


def _principled(mat):
    for n in mat.node_tree.nodes:
        if n.type == "BSDF_PRINCIPLED":
            return n
    return None


def texture_node(obj):
    """The content texture's image node of ``obj``'s active material, or None.

    The image node feeding the Principled BSDF's Base Color; when that is a Style Brush result,
    the original node it was made from; otherwise the first image node that is not ours.
    """
    mat = obj.active_material
    if mat is None or not mat.use_nodes or mat.node_tree is None:
        return None
    nodes = mat.node_tree.nodes
    bsdf = _principled(mat)
    if bsdf is not None and bsdf.inputs["Base Color"].is_linked:
        n = bsdf.inputs["Base Color"].links[0].from_node
        if n.type == "TEX_IMAGE" and n.image is not None:
            src = n.get(SOURCE_KEY)
            if src and src in nodes and nodes[src].image is not None:
                return nodes[src]
            return n
    for n in nodes:
        if (n.type == "TEX_IMAGE" and n.image is not None
                and n.label not in OURS):
            return n
    return None


def problems(obj) -> list[str]:
    """What stops Style Brush on ``obj`` (empty when it is ready)."""
    if obj is None or obj.type != "MESH":
        return ["Select a mesh object (no active mesh)"]
    out = []
    if not obj.data.uv_layers:
        out.append("The mesh has no UVs: unwrap it first")
    node = texture_node(obj)
    if node is None:
        out.append("No image texture in the material: add an Image Texture node to "
                   "the Base Color")
    elif tuple(node.image.size) == (0, 0):
        out.append(f"The texture image {node.image.name} cannot be read (missing file?)")
    return out


def image_pixels(img) -> np.ndarray:
    """``(H, W, 4)`` float32 of ``img`` as stored (bottom row first), display-encoded."""
    w, h = img.size
    buf = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(buf)
    px = buf.reshape(h, w, 4)
    if img.is_float and img.colorspace_settings.name not in ("Non-Color", "sRGB"):
        rgb = np.clip(px[..., :3], 0, 1)  # linear float buffer: encode as sRGB like a PNG
        px[..., :3] = np.where(rgb <= 0.0031308, 12.92 * rgb, 1.055 * rgb ** (1 / 2.4) - 0.055)
    return px


def save_png(img, path: Path) -> Path:
    """Write ``img`` (packed, generated, painted or on disk) to ``path`` as an 8-bit RGB PNG
    (alpha dropped: the CLI reads colours)."""
    px = image_pixels(img)
    px[..., 3] = 1.0
    h, w = px.shape[:2]
    tmp = bpy.data.images.new("stylebrush_tmp", w, h, alpha=False)
    try:
        tmp.pixels.foreach_set(px.ravel())
        tmp.filepath_raw = str(path)
        tmp.file_format = "PNG"
        tmp.save()
    finally:
        bpy.data.images.remove(tmp)
    return path


def write_obj(obj, path: Path) -> Path:
    """The evaluated mesh of ``obj`` (modifiers and object transform applied, Y up as OBJ files
    are) as a triangle OBJ with the active UV map: the CLI's mesh input."""
    deps = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(deps)
    mesh = ev.to_mesh()
    try:
        mesh.calc_loop_triangles()
        uv = mesh.uv_layers.active.data
        nv, nl, nt = len(mesh.vertices), len(mesh.loops), len(mesh.loop_triangles)
        co = np.empty(nv * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
        m = np.array(obj.matrix_world, np.float64)
        co = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
        uvs = np.empty(nl * 2, np.float32)
        uv.foreach_get("uv", uvs)
        uvs = uvs.reshape(-1, 2)
        lv = np.empty(nl, np.int64)
        mesh.loops.foreach_get("vertex_index", lv)
        tri = np.empty(nt * 3, np.int64)
        mesh.loop_triangles.foreach_get("loops", tri)
        tri = tri.reshape(-1, 3)
    finally:
        ev.to_mesh_clear()
    # One OBJ uv index per distinct (loop) uv; the OBJ faces pair vertex and uv indices.
    uq, inv = np.unique(uvs, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"# {obj.name} from Blender (Style Brush add-on)\n")
        fh.writelines(f"v {x:.7g} {z:.7g} {-y:.7g}\n" for x, y, z in co)  # Z up -> Y up
        fh.writelines(f"vt {u:.7g} {v:.7g}\n" for u, v in uq)
        fv, ft = lv[tri] + 1, inv[tri] + 1
        fh.writelines(f"f {a}/{d} {b}/{e} {c}/{f}\n"
                      for (a, b, c), (d, e, f) in zip(fv, ft, strict=True))
    return path


def new_guidance(obj, tex_node):
    """A white image at the texture's size as an unconnected image node (active, so it is the
    paint slot) of ``obj``'s material. Returns the image."""
    w, h = tex_node.image.size
    img = bpy.data.images.new(f"{obj.name}_guidance", w, h, alpha=False)
    img.generated_color = (1.0, 1.0, 1.0, 1.0)
    add_guidance_node(obj, img)
    return img


def add_guidance_node(obj, img):
    """Show ``img`` as the material's (unconnected) guidance node and make it active."""
    nt = obj.active_material.node_tree
    node = next((n for n in nt.nodes if n.type == "TEX_IMAGE" and n.label == GUIDE_LABEL), None)
    if node is None:
        node = nt.nodes.new("ShaderNodeTexImage")
        node.label = GUIDE_LABEL
        src = texture_node(obj)
        if src is not None:
            node.location = (src.location.x, src.location.y - 300)
    node.image = img
    nt.nodes.active = node
    return node


def start_painting(context, obj, img) -> str | None:
    """Texture Paint on ``img`` (single-image canvas) with a thin black brush. Returns a
    warning when the brush could not be set, else None."""
    if context.view_layer.objects.active is not obj:
        context.view_layer.objects.active = obj
    if obj.mode != "TEXTURE_PAINT":
        bpy.ops.object.mode_set(mode="TEXTURE_PAINT")
    ip = context.scene.tool_settings.image_paint
    ip.mode = "IMAGE"
    ip.canvas = img
    try:
        if ip.brush is None and hasattr(bpy.ops.brush, "asset_activate"):
            bpy.ops.brush.asset_activate(
                asset_library_type="ESSENTIALS",
                relative_asset_identifier="brushes/essentials_brushes-mesh_texture.blend/"
                                          "Brush/Paint Hard")
        brush = ip.brush
        brush.color = (0.0, 0.0, 0.0)
        brush.size = 3
        brush.strength = 1.0
        ups = getattr(ip, "unified_paint_settings", None) or getattr(
            context.scene.tool_settings, "unified_paint_settings", None)
        if ups is not None:
            if ups.use_unified_color:
                ups.color = (0.0, 0.0, 0.0)
            if ups.use_unified_size:
                ups.size = 3
    except (AttributeError, RuntimeError, TypeError) as e:
        return f"Texture Paint is on, but the brush could not be set ({e}): pick a thin black one"
    return None


def _shown(nt, bsdf):
    """The node on the Base Color (or None)."""
    if bsdf is None or not bsdf.inputs["Base Color"].is_linked:
        return None
    return bsdf.inputs["Base Color"].links[0].from_node


def _feeds(node, bsdf) -> list:
    """The sockets ``node``'s colour feeds (at least the Base Color)."""
    socks = [lk.to_socket for lk in node.outputs["Color"].links] if node is not None else []
    if not socks and bsdf is not None:
        socks = [bsdf.inputs["Base Color"]]
    return socks


def _link_all(nt, node, sockets) -> None:
    for sock in {s.as_pointer(): s for s in sockets}.values():
        nt.links.new(node.outputs["Color"], sock)


def _remove_node(nt, node) -> None:
    """Remove one of our nodes, and its image when nothing else uses it."""
    img = node.image
    nt.nodes.remove(node)
    if img is not None and img.users == 0:
        bpy.data.images.remove(img)


def load_result(obj, tex_node, png: Path, run: str = ""):
    """Load ``png`` as a new packed image on a new node linked where the original texture was
    (the Base Color); the original node stays in the material, unlinked, and so does the result
    shown before (labelled :data:`PREVIOUS_LABEL`, one result back; older ones are dropped).
    ``run`` (the run folder) is kept on the node. Returns the image."""
    mat = obj.active_material
    nt = mat.node_tree
    img = bpy.data.images.load(str(png), check_existing=False)
    img.name = f"{tex_node.image.name}_stylized"
    img.pack()
    bsdf = _principled(mat)
    shown = _shown(nt, bsdf)
    current = shown if shown is not None and shown.label == RESULT_LABEL else next(
        (n for n in nt.nodes if n.type == "TEX_IMAGE" and n.label == RESULT_LABEL), None)
    keep = current.name if current is not None else None  # (bpy wrappers: compare names)
    for n in [n for n in nt.nodes if n.type == "TEX_IMAGE" and n.name != keep
              and n.label in (RESULT_LABEL, PREVIOUS_LABEL)]:
        _remove_node(nt, n)
    node = nt.nodes.new("ShaderNodeTexImage")
    node.label = RESULT_LABEL
    node.image = img
    node[SOURCE_KEY] = tex_node.name
    node[RUN_KEY] = str(run)
    node.location = (tex_node.location.x + 40, tex_node.location.y + 320)
    targets = [lk.to_socket for lk in tex_node.outputs["Color"].links]
    if current is not None:
        targets += [lk.to_socket for lk in current.outputs["Color"].links]  # replaces it
        current.label = PREVIOUS_LABEL
        current.location = (node.location.x + 300, node.location.y)
    if not targets and bsdf is not None:
        targets.append(bsdf.inputs["Base Color"])
    _link_all(nt, node, targets)
    return img


def shown_node(obj):
    """The image node on ``obj``'s Base Color, or None."""
    mat = obj.active_material if obj is not None else None
    if mat is None or mat.node_tree is None:
        return None
    return _shown(mat.node_tree, _principled(mat))


def previous_node(obj):
    """The material's previous-result node (unlinked), or None."""
    mat = obj.active_material if obj is not None else None
    if mat is None or mat.node_tree is None:
        return None
    return next((n for n in mat.node_tree.nodes if n.type == "TEX_IMAGE"
                 and n.label == PREVIOUS_LABEL and n.image is not None), None)


def swap_results(obj) -> str | None:
    """Put the previous result on the Base Color (where the shown result was) and keep the
    shown one as the previous: one click back, the next click forward. Returns the run folder
    of the result now shown ("" if unknown), or None when there is no previous result."""
    prev = previous_node(obj)
    if prev is None:
        return None
    mat = obj.active_material
    nt, bsdf = mat.node_tree, _principled(mat)
    shown = _shown(nt, bsdf)
    cur = shown if shown is not None and shown.label == RESULT_LABEL else next(
        (n for n in nt.nodes if n.type == "TEX_IMAGE" and n.label == RESULT_LABEL), None)
    _link_all(nt, prev, _feeds(cur, bsdf))
    prev.label = RESULT_LABEL
    if cur is not None:
        cur.label = PREVIOUS_LABEL
        cur.location, prev.location = prev.location.copy(), cur.location.copy()
    nt.nodes.active = prev
    return str(prev.get(RUN_KEY, ""))


def show_live(obj, tex_node, png: Path):
    """Show a run's texture so far (``png``, rewritten by the CLI) on the Base Color: the first
    call loads it on a :data:`LIVE_LABEL` node linked where the shown texture was, later ones
    reload it. :func:`end_live` puts the shown texture back. Returns the image."""
    nt = obj.active_material.node_tree
    node = next((n for n in nt.nodes if n.type == "TEX_IMAGE" and n.label == LIVE_LABEL), None)
    if node is not None and node.image is not None and \
            Path(bpy.path.abspath(node.image.filepath)) == Path(png):
        node.image.reload()
        return node.image
    if node is not None:
        end_live(obj)
    bsdf = _principled(obj.active_material)
    shown = _shown(nt, bsdf)
    img = bpy.data.images.load(str(png), check_existing=False)
    img.name = LIVE_LABEL
    node = nt.nodes.new("ShaderNodeTexImage")
    node.label = LIVE_LABEL
    node.image = img
    node[SOURCE_KEY] = tex_node.name
    node[SHOWN_KEY] = shown.name if shown is not None else ""
    node.location = (tex_node.location.x + 40, tex_node.location.y + 620)
    _link_all(nt, node, _feeds(shown, bsdf))
    return img


def end_live(obj) -> bool:
    """Remove the live node (and its image) and relink what was shown before it. False if
    there was none."""
    mat = obj.active_material if obj is not None else None
    if mat is None or mat.node_tree is None:
        return False
    nt = mat.node_tree
    node = next((n for n in nt.nodes if n.type == "TEX_IMAGE" and n.label == LIVE_LABEL), None)
    if node is None:
        return False
    was = nt.nodes.get(node.get(SHOWN_KEY, ""))
    socks = [lk.to_socket for lk in node.outputs["Color"].links]
    if was is not None:
        _link_all(nt, was, socks)
    _remove_node(nt, node)
    return True
