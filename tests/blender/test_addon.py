"""The Blender add-on, headless in ``bpy``: the zip from ``blender/package.py`` installed as an
extension, Spot imported, New/Load guidance, bad states, Stylize (``tiny``) through the real
CLI with live updates, Cancel and Resume, the run's GLB imported back, and Restylize changes
(``stylebrush touchup``) after an edit of the guidance, Previous result, nothing to do.

The CLI is the project's: ``$STYLEBRUSH_PYTHON`` (else ``<repo>/.venv/bin/python``) running
this checkout's code (the preference "Source folder" is set to the repo). The tests run in file
order and share one Blender session.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import bpy
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SPOT = ROOT / "scenes" / "spot"
STYLE = ROOT / "scenes" / "styles" / "starry_night.jpg"
ADDON = "bl_ext.user_default.stylebrush"


def project_python() -> str:
    return os.environ.get("STYLEBRUSH_PYTHON") or str(ROOT / ".venv" / "bin" / "python")


def pixels(img) -> np.ndarray:
    w, h = img.size
    buf = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(buf)
    return buf.reshape(h, w, 4)


def sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def error_of(op, *args, **kw) -> str:
    """The one-line error an operator reports (bpy raises it as RuntimeError), no traceback."""
    with pytest.raises(RuntimeError) as e:
        op(*args, **kw)
    msg = str(e.value)
    assert "Traceback" not in msg and msg.startswith("Error: "), msg
    return msg


@pytest.fixture(scope="module")
def addon(tmp_path_factory):
    """The packaged zip, installed with Blender's own "Install from Disk" operator."""
    dist = tmp_path_factory.mktemp("dist")
    p = subprocess.run([sys.executable, str(ROOT / "blender" / "package.py"), str(dist)],
                       capture_output=True, text=True, check=True)
    zip_path = Path(p.stdout.strip())
    assert zip_path.is_file() and zip_path.name.startswith("stylebrush-")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.extensions.package_install_files(
        filepath=str(zip_path), repo="user_default", enable_on_install=True) == {"FINISHED"}
    assert ADDON in bpy.context.preferences.addons
    assert hasattr(bpy.types.Scene, "stylebrush") and hasattr(bpy.ops.stylebrush, "stylize")
    prefs = bpy.context.preferences.addons[ADDON].preferences
    prefs.python = project_python()
    prefs.source = str(ROOT)
    prefs.cache = str(tmp_path_factory.mktemp("cache"))
    prefs.work = str(tmp_path_factory.mktemp("work"))
    prefs.live_every = 2  # tiny runs 6 steps a scale: live textures at steps 2, 4, 6
    return sys.modules[ADDON]


@pytest.fixture(scope="module")
def spot(addon):
    bpy.ops.wm.obj_import(filepath=str(SPOT / "spot_triangulated.obj"))
    obj = bpy.context.selected_objects[0]
    bpy.context.view_layer.objects.active = obj
    return obj


@pytest.fixture(scope="module")
def original(spot):
    """The content texture's node, image, pixels and file hash before anything ran."""
    node = sys.modules[ADDON].blendio.texture_node(spot)
    img = node.image
    return {"node": node.name, "image": img.name, "pixels": pixels(img).copy(),
            "sha": sha(bpy.path.abspath(img.filepath))}


def activate(obj) -> None:
    if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    for o in bpy.context.view_layer.objects:
        o.select_set(o is obj)
    bpy.context.view_layer.objects.active = obj


def assert_original_kept(obj, original) -> None:
    nodes = obj.active_material.node_tree.nodes
    assert original["node"] in nodes and nodes[original["node"]].image.name == original["image"]
    img = bpy.data.images[original["image"]]
    assert not img.is_dirty
    np.testing.assert_array_equal(pixels(img), original["pixels"])
    assert sha(bpy.path.abspath(img.filepath)) == original["sha"]


class Layout:
    """Stands in for a panel's ``layout``: records every call, returns itself."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple, dict]] = []

    def __setattr__(self, name, value):  # row.enabled = ...: recorded as ("set", (name, value))
        if name == "calls":
            object.__setattr__(self, name, value)
        else:
            self.calls.append(("set", (name, value), {}))

    def __getattr__(self, name):
        def call(*args, **kw):
            self.calls.append((name, args, kw))
            return self
        return call


def panel_draw(addon) -> tuple[list[str], list[str]]:
    """Draw the Style Brush panel: (label texts, operator ids) it shows."""
    lay = Layout()
    addon.panel.STYLEBRUSH_PT_panel.draw(type("P", (), {"layout": lay})(), bpy.context)
    labels = [kw.get("text", "") for n, _a, kw in lay.calls if n == "label"]
    ops = [a[0] for n, a, _kw in lay.calls if n == "operator"]
    return labels, ops


def restylize_enabled(addon) -> bool:
    """Whether the panel draws Restylize changes enabled (the last ``enabled`` set before it)."""
    lay = Layout()
    addon.panel.STYLEBRUSH_PT_panel.draw(type("P", (), {"layout": lay})(), bpy.context)
    enabled = True
    for n, a, _kw in lay.calls:
        if n == "set" and a[0] == "enabled":
            enabled = a[1]
        if n == "operator" and a[0] == "stylebrush.restylize":
            return enabled
    raise AssertionError("the panel has no Restylize changes")


# ------------------------------------------------------------------------------------------
# Finding the CLI
# ------------------------------------------------------------------------------------------


def test_find_cli_order(addon, tmp_path):
    runner = addon.runner
    fake = tmp_path / "checkout"
    (fake / "blender" / "stylebrush").mkdir(parents=True)
    (fake / "sb_mitsuba").mkdir()
    (fake / ".venv" / "bin").mkdir(parents=True)
    (fake / ".venv" / "bin" / "python").write_text("")
    here = fake / "blender" / "stylebrush"
    cmd, where = runner.find_cli("", environ={"PATH": ""}, addon_dir=here)
    assert where == "checkout" and cmd == [str(fake / ".venv/bin/python"), "-m", "sb_mitsuba.cli"]
    cmd, where = runner.find_cli("", environ={"PATH": "", "STYLEBRUSH_PYTHON": str(fake / ".venv")},
                                 addon_dir=tmp_path)
    assert where == "STYLEBRUSH_PYTHON" and cmd[0] == str(fake / ".venv/bin/python")
    cmd, where = runner.find_cli(str(fake / ".venv/bin/python"), environ={}, addon_dir=here)
    assert where == "preference"
    with pytest.raises(runner.CliNotFound, match="Project Python"):
        runner.find_cli("", environ={"PATH": ""}, addon_dir=tmp_path / "a" / "b")
    with pytest.raises(runner.CliNotFound, match="neither"):
        runner.find_cli(str(tmp_path / "nothing"), environ={}, addon_dir=here)


# ------------------------------------------------------------------------------------------
# Bad states: one message, no traceback
# ------------------------------------------------------------------------------------------


def test_no_active_mesh(addon, spot):
    activate(None)
    labels, ops = panel_draw(addon)
    assert any("no active mesh" in t for t in labels) and "stylebrush.stylize" not in ops
    assert "no active mesh" in error_of(bpy.ops.stylebrush.stylize)
    assert "no active mesh" in error_of(bpy.ops.stylebrush.new_guidance)
    assert "no active mesh" in error_of(bpy.ops.stylebrush.preview_guidance)


def test_no_uvs_no_texture_then_unwrap(addon, spot):
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    cube.data.uv_layers.remove(cube.data.uv_layers[0])
    cube.data.materials.append(bpy.data.materials.new("plain"))
    probs = addon.blendio.problems(cube)  # what the panel lists
    assert any("no UVs" in p for p in probs) and any("No image texture" in p for p in probs)
    labels, ops = panel_draw(addon)
    assert any("no UVs" in t for t in labels) and ops == ["stylebrush.unwrap"]
    assert "no UVs" in error_of(bpy.ops.stylebrush.stylize)
    assert bpy.ops.stylebrush.unwrap() == {"FINISHED"}
    assert len(cube.data.uv_layers) == 1
    probs = addon.blendio.problems(cube)
    assert len(probs) == 1 and "No image texture" in probs[0]
    assert "No image texture" in error_of(bpy.ops.stylebrush.new_guidance)
    bpy.data.objects.remove(cube)
    activate(spot)


def test_cli_not_found(addon, spot):
    prefs = bpy.context.preferences.addons[ADDON].preferences
    s = bpy.context.scene.stylebrush
    s.styles.clear()
    s.styles.add().path = str(STYLE)
    try:
        prefs.python = "/nonexistent/venv/bin/python"
        assert "neither the project's environment" in error_of(bpy.ops.stylebrush.stylize)
        prefs.python = str(ROOT)  # a folder without bin/python
        assert "neither the project's environment" in error_of(bpy.ops.stylebrush.stylize)
    finally:
        prefs.python = project_python()
    assert bpy.context.scene.stylebrush.status == ""  # nothing started


# ------------------------------------------------------------------------------------------
# Guidance
# ------------------------------------------------------------------------------------------


def test_new_guidance(addon, spot, original):
    assert bpy.ops.stylebrush.new_guidance() == {"FINISHED"}
    s = bpy.context.scene.stylebrush
    img = s.guidance
    assert img is not None and tuple(img.size) == tuple(bpy.data.images[original["image"]].size)
    assert np.all(pixels(img)[..., :3] == 1.0)  # white
    nt = spot.active_material.node_tree
    node = next(n for n in nt.nodes if n.label == addon.blendio.GUIDE_LABEL)
    assert node.image == img and not any(o.is_linked for o in node.outputs)  # unconnected
    assert nt.nodes.active == node
    ip = bpy.context.scene.tool_settings.image_paint
    assert ip.mode == "IMAGE" and ip.canvas == img  # the Texture Paint canvas
    assert spot.mode == "TEXTURE_PAINT"
    labels, ops = panel_draw(addon)  # ready: the whole panel
    assert {"stylebrush.new_guidance", "stylebrush.load_guidance", "stylebrush.style_add",
            "stylebrush.preview_guidance", "stylebrush.stylize"} <= set(ops)
    assert not any("no " in t.lower() for t in labels), labels
    assert tuple(ip.brush.color) == (0.0, 0.0, 0.0) and ip.brush.size <= 4
    # No result yet: Restylize changes is greyed out and says why; no previous result.
    assert not restylize_enabled(addon) and "stylebrush.swap_result" not in ops
    assert "Stylize first" in error_of(bpy.ops.stylebrush.restylize)
    assert "No previous result" in error_of(bpy.ops.stylebrush.swap_result)
    # The base colour still comes from the original texture.
    bsdf = nt.nodes["Principled BSDF"]
    assert bsdf.inputs["Base Color"].links[0].from_node.name == original["node"]
    # "Paint" the contour lines into the canvas (what the artist's strokes do to its pixels).
    lines = bpy.data.images.load(str(SPOT / "spot_guidance_contours.png"))
    img.pixels.foreach_set(pixels(lines).ravel())
    img.update()
    bpy.data.images.remove(lines)
    assert pixels(img)[..., 0].min() < 0.2
    activate(spot)


def test_load_guidance(addon, spot):
    s = bpy.context.scene.stylebrush
    painted = s.guidance
    path = SPOT / "spot_guidance_contours.png"
    assert bpy.ops.stylebrush.load_guidance(filepath=str(path)) == {"FINISHED"}
    loaded = s.guidance
    assert loaded is not painted and Path(bpy.path.abspath(loaded.filepath)) == path
    node = next(n for n in spot.active_material.node_tree.nodes
                if n.label == addon.blendio.GUIDE_LABEL)
    assert node.image == loaded
    assert bpy.context.scene.tool_settings.image_paint.canvas == loaded
    s.guidance = painted  # stylize with the painted one (in memory only: the add-on saves it)
    node.image = painted


def loops_table(obj) -> np.ndarray:
    """Sorted rows ``(x, y, z, u, v)`` per face corner of ``obj``'s mesh, rounded."""
    me = obj.data
    co = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", co)
    vi = np.empty(len(me.loops), np.int64)
    me.loops.foreach_get("vertex_index", vi)
    uv = np.empty(len(me.loops) * 2, np.float32)
    me.uv_layers.active.data.foreach_get("uv", uv)
    rows = np.concatenate([co.reshape(-1, 3)[vi], uv.reshape(-1, 2)], axis=1).round(4)
    return rows[np.lexsort(rows.T[::-1])]


def test_write_obj_round_trip(addon, spot, tmp_path):
    """The OBJ the add-on hands the CLI is the mesh, with its UVs, in the OBJ's Y-up frame."""
    path = addon.blendio.write_obj(spot, tmp_path / "mesh.obj")
    first = path.read_text().splitlines()
    v0 = next(ln for ln in first if ln.startswith("v "))
    ref = next(ln for ln in (SPOT / "spot_triangulated.obj").read_text().splitlines()
               if ln.startswith("v "))
    np.testing.assert_allclose([float(t) for t in v0.split()[1:]],
                               [float(t) for t in ref.split()[1:]], atol=1e-5)  # same frame
    before = set(bpy.data.objects)
    bpy.ops.wm.obj_import(filepath=str(path))
    back = next(o for o in bpy.data.objects if o not in before)
    try:
        np.testing.assert_allclose(loops_table(back), loops_table(spot), atol=2e-4)
    finally:
        bpy.data.objects.remove(back)
        activate(spot)


def test_preview_guidance(addon, spot):
    """Preview guidance runs ``stylebrush guidance preview`` and shows its picture."""
    areas = bpy.context.window.screen.areas
    assert len(areas) >= 1
    areas[0].type = "IMAGE_EDITOR"  # an image editor open in the workspace
    assert bpy.ops.stylebrush.preview_guidance() == {"FINISHED"}
    img = bpy.data.images[addon.operators.PREVIEW_IMAGE]
    assert tuple(img.size) == (3 * 256, 4 * 256)  # columns: guide, directions, angle sets
    assert areas[0].spaces.active.image == img
    px = pixels(img)
    assert px[..., :3].std() > 0.1


def test_run_failed_shows_cli_error(spot, tmp_path):
    s = bpy.context.scene.stylebrush
    bad = tmp_path / "not_an_image.jpg"
    bad.write_text("not an image")
    s.styles[0].path = str(bad)
    s.preset = "tiny"
    try:
        msg = error_of(bpy.ops.stylebrush.stylize)
    finally:
        s.styles[0].path = str(STYLE)
    assert "Stylize failed" in msg and "style image" in msg and "not_an_image.jpg" in msg, msg
    assert s.status.startswith("failed")


# ------------------------------------------------------------------------------------------
# Stylize, Cancel, Resume
# ------------------------------------------------------------------------------------------


def check_result(addon, obj, original, run_dir: Path):
    nt = obj.active_material.node_tree
    link = nt.nodes["Principled BSDF"].inputs["Base Color"].links[0]
    node = link.from_node
    assert node.label == addon.blendio.RESULT_LABEL and node.name != original["node"]
    res = node.image
    assert tuple(res.size) == tuple(bpy.data.images[original["image"]].size)
    assert res.packed_file is not None  # kept in the .blend, not only in the run folder
    diff = np.abs(pixels(res)[..., :3] - original["pixels"][..., :3]).mean()
    assert diff > 0.02, diff
    assert_original_kept(obj, original)
    assert Path(res.filepath_raw).resolve() == (run_dir / "texture.png").resolve()
    return res


def test_stylize_cancel_resume(addon, spot, original):
    """Stylize (tiny) as the modal operator runs it, Cancel mid-run, then Resume to the end."""
    ops = addon.operators
    s = bpy.context.scene.stylebrush
    s.preset, s.method = "tiny", "stylebrush"
    n_images = len(bpy.data.images)
    # The modal operator's path (bpy runs no event loop, so the test is the timer): invoke
    # begins the job, each timer event calls tick(); the Cancel button is the real operator.
    ops.begin(bpy.context, "stylize", ops.start_stylize, ops.finish_stylize)
    job = ops.RUN["job"]
    assert "run is in progress" in error_of(bpy.ops.stylebrush.stylize)  # one at a time
    res, t0, phases, fractions = None, time.time(), [], []
    while res is None and time.time() - t0 < 300:
        res = ops.tick(bpy.context)
        fractions.append(ops.RUN.get("fraction", fractions[-1] if fractions else 0.0))
        if job.last and (not phases or phases[-1] != job.last["phase"]):
            phases.append(job.last["phase"])
        if (not job.cancelled and job.last and job.last["phase"] == "scale 1/2"
                and job.last["step"] >= 2):
            assert ops.RUN["fraction"] > 0.05 and "scale 1/2" in ops.RUN["text"]
            labels, shown = panel_draw(addon)  # the panel offers Cancel while it runs
            assert "stylebrush.cancel" in shown and "stylebrush.stylize" not in shown
            assert bpy.ops.stylebrush.cancel() == {"FINISHED"}
        time.sleep(0.1)
    assert job.cancelled and res is not None and res[0] == "WARNING", (res, job.error_text())
    # Set-up phases first (a fast one, e.g. a cache hit, may fall between two ticks), in
    # pipeline order: the style dictionaries, then the other set-up phases, each with scale
    # 1/2's before scale 2/2's; then the optimization.
    setup = phases[:-1]
    assert setup and phases[-1] == "scale 1/2", phases
    assert all(p.split()[0] in ("fragments", "contours", "dictionary") for p in setup), phases
    order = [(not p.startswith("dictionary"), p.endswith("2/2")) for p in setup]
    assert order == sorted(order), phases
    # stopped within scale 1 (at most half of the optimization's 90 %)
    assert fractions == sorted(fractions) and 0.05 < fractions[-1] <= 0.5, fractions[-5:]
    assert ops.RUN["job"] is None and s.status.startswith("interrupted")
    assert "stylebrush.resume" in panel_draw(addon)[1]
    run = Path(s.last_run)
    assert (run / "checkpoint.pt").is_file() and job.final["status"] == "interrupted"
    assert '"status": "interrupted"' in (run / "run.json").read_text()
    assert not (run / "stylized.glb").exists()
    # Nothing changed in Blender: base colour still from the original, no new image.
    assert len(bpy.data.images) == n_images  # a live texture shown meanwhile is gone too
    nt = spot.active_material.node_tree
    assert nt.nodes["Principled BSDF"].inputs["Base Color"].links[0].from_node.name \
        == original["node"]
    assert_original_kept(spot, original)
    # Resume (the blocking execute path) continues the checkpoint to the end.
    assert not s.last_result  # no result yet: nothing for Restylize changes
    assert bpy.ops.stylebrush.resume() == {"FINISHED"}, s.status
    assert s.status.startswith("done") and Path(s.last_run) == run, s.status
    check_result(addon, spot, original, run)
    # The CLI's live textures (--live-every 2) were shown on the way; the live node is gone.
    assert ops.RUN["live"] >= 1 and (run / "live.png").is_file()
    assert not any(n.label == addon.blendio.LIVE_LABEL for n in nt.nodes)
    assert Path(s.last_result) == run and s.result_object == spot.name
    assert restylize_enabled(addon)
    assert (run / "stylized.glb").is_file()
    # The inputs the add-on wrote: the texture and the painted guidance, pixel for pixel.
    for name, ref in (("texture.png", SPOT / "spot_texture.png"),
                      ("guide.png", SPOT / "spot_guidance_contours.png")):
        a = bpy.data.images.load(str(run.parent / "input" / name))
        b = bpy.data.images.load(str(ref))
        np.testing.assert_allclose(pixels(a)[..., :3], pixels(b)[..., :3], atol=1 / 255)
        bpy.data.images.remove(a)
        bpy.data.images.remove(b)
    assert s.guidance.packed_file is not None  # the painted guidance is kept in the .blend


def test_import_run_glb(spot, original):
    run = Path(bpy.context.scene.stylebrush.last_run)
    activate(spot)
    before = set(bpy.data.objects)
    assert bpy.ops.import_scene.gltf(filepath=str(run / "stylized.glb")) == {"FINISHED"}
    new = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    assert len(new) == 1
    mesh = new[0].data
    assert len(mesh.polygons) == len(spot.data.polygons)
    assert len(mesh.uv_layers) >= 1
    mat = new[0].active_material
    assert mat is not None and mat.use_nodes
    imgs = [n.image for n in mat.node_tree.nodes if n.type == "TEX_IMAGE" and n.image]
    assert imgs and tuple(imgs[0].size) == tuple(bpy.data.images[original["image"]].size)
    assert pixels(imgs[0])[..., :3].std() > 0.05
    # the texture as it is, on a matte surface: no colour factor mixed in, not a metal
    bsdf = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    assert bsdf.inputs["Metallic"].default_value == 0.0
    (link,) = bsdf.inputs["Base Color"].links
    assert link.from_node.type == "TEX_IMAGE"


def test_render_example_zoom_is_a_close_up(tmp_path):
    """``blender/render_example.py`` on the add-on's finished run: ``--zoom 3`` drops the
    original and brings the camera 3x closer, so the stylized mesh covers more of the frame
    than in the side-by-side picture (its own process: the script resets Blender's state)."""
    run = Path(bpy.context.scene.stylebrush.last_run)
    cover = {}
    for zoom in (1, 3):
        out = tmp_path / f"z{zoom}.png"
        subprocess.run([sys.executable, str(ROOT / "blender" / "render_example.py"), str(run),
                        str(out), "--size", "48", "--samples", "1", "--zoom", str(zoom)],
                       capture_output=True, text=True, check=True)
        img = bpy.data.images.load(str(out))
        px = pixels(img)[..., :3]
        cover[zoom] = float((np.abs(px - px[0, 0]).max(-1) > 0.02).mean())
    assert cover[3] > 2 * cover[1] > 0, cover


def test_render_example_height_moves_the_camera(tmp_path):
    """``--height`` sets the camera's height over its target: the default (0.35) gives the same
    picture as before the option, a camera below (-0.6) another one (Cycles with a fixed seed
    renders the same camera identically)."""
    run = Path(bpy.context.scene.stylebrush.last_run)
    px = {}
    for name, extra in (("default", []), ("same", ["--height", "0.35"]),
                        ("below", ["--height", "-0.6"])):
        out = tmp_path / f"{name}.png"
        subprocess.run([sys.executable, str(ROOT / "blender" / "render_example.py"), str(run),
                        str(out), "--size", "32", "--samples", "1", *extra],
                       capture_output=True, text=True, check=True)
        px[name] = pixels(bpy.data.images.load(str(out)))[..., :3]
    assert np.abs(px["default"] - px["same"]).max() < 1e-6
    assert np.abs(px["default"] - px["below"]).mean() > 0.01


# ------------------------------------------------------------------------------------------
# Restylize changes: stylebrush touchup of the last result with the edited guidance
# ------------------------------------------------------------------------------------------


def load_px(path: Path) -> np.ndarray:
    img = bpy.data.images.load(str(path), check_existing=False)
    try:
        return pixels(img).copy()
    finally:
        bpy.data.images.remove(img)


def paint_stripes(img) -> None:
    """What an artist's strokes do to the guidance: a square around the middle of the painted
    lines (on the chart) cleared and repainted with diagonal dark stripes."""
    px = pixels(img).copy()
    h, w = px.shape[:2]
    dark = np.argwhere(px[..., 0] < 0.5)
    cy, cx = dark[np.abs(dark - np.median(dark, 0)).sum(1).argmin()]
    r = w // 16
    y0, y1, x0, x1 = max(0, cy - r), min(h, cy + r), max(0, cx - r), min(w, cx + r)
    yy, xx = np.mgrid[y0:y1, x0:x1]
    sq = px[y0:y1, x0:x1]
    sq[..., :3] = 1.0
    sq[((yy - xx) // 5) % 8 == 0, :3] = 0.0  # 5 px wide every 40 px, at -45 degrees
    img.pixels.foreach_set(px.ravel())
    img.update()


def test_restylize_changes(addon, spot, original):
    """After the Stylize above: the guidance repainted in a square, Restylize changes as the
    modal operator runs it: live textures shown, the touch-up's result on the Base Color, the
    previous result kept (Previous result swaps them), the texels outside the touch-up's
    region exactly the previous result's."""
    ops, bio = addon.operators, addon.blendio
    s = bpy.context.scene.stylebrush
    activate(spot)
    prev_run = Path(s.last_result)
    nt = spot.active_material.node_tree
    before = bio.shown_node(spot).image
    paint_stripes(s.guidance)
    n_images = len(bpy.data.images)
    ops.begin(bpy.context, "stylize", ops.start_touchup, ops.finish_stylize)
    job = ops.RUN["job"]
    assert job.cmd[job.cmd.index("touchup") + 1] == str(prev_run)
    assert "run is in progress" in error_of(bpy.ops.stylebrush.restylize)
    assert "run is in progress" in error_of(bpy.ops.stylebrush.swap_result)
    res, t0, seen_live, cancel_shown = None, time.time(), False, False
    while res is None and time.time() - t0 < 300:
        res = ops.tick(bpy.context)
        if res is None:
            live = next((n for n in nt.nodes if n.label == bio.LIVE_LABEL), None)
            if live is not None:  # on the Base Color while the touch-up runs
                seen_live |= bio.shown_node(spot) == live
            cancel_shown |= "stylebrush.cancel" in panel_draw(addon)[1]
        time.sleep(0.1)
    assert res is not None and res[0] == "INFO", (res, job.error_text())
    assert "Restylized" in res[1] and "% of the texture redone" in s.status, s.status
    assert cancel_shown and ops.RUN["live"] >= 1, ops.RUN["live"]
    print(f"live textures shown: {ops.RUN['live']} (seen between ticks: {seen_live})")
    new = Path(s.last_result)
    assert new.parent == prev_run.parent and new.name == "touchup_1", new
    info = json.loads((new / "run.json").read_text())
    assert info["status"] == "done" and Path(info["touchup_of"]) == prev_run.resolve()
    assert 0 < info["region"]["changed_share"] < info["region"]["share"] < 0.9, info["region"]
    assert (prev_run.parent / "guide_edit_1.png").is_file()
    # The touch-up is on the Base Color; the previous result is kept, unlinked.
    res_img = check_result(addon, spot, original, new)
    prev = bio.previous_node(spot)
    assert prev is not None and prev.image == before and not prev.outputs["Color"].is_linked
    assert Path(prev.image.filepath_raw).resolve() == (prev_run / "texture.png").resolve()
    assert not any(n.label == bio.LIVE_LABEL for n in nt.nodes)
    assert len(bpy.data.images) == n_images + 1  # the result; the live image is gone
    # Outside the region the texels are the previous result's, exactly; inside they moved.
    a, b = load_px(new / "texture.png"), load_px(prev_run / "texture.png")
    region = load_px(new / "region.png")[..., 0] > 0
    assert region.any() and (~region).any()
    np.testing.assert_array_equal(a[~region][:, :3], b[~region][:, :3])
    assert np.abs(a[region][:, :3] - b[region][:, :3]).max() > 0.05
    # Previous result: one click back (and Restylize changes starts from it), one forward.
    assert "stylebrush.swap_result" in panel_draw(addon)[1]
    assert bpy.ops.stylebrush.swap_result() == {"FINISHED"}
    assert bio.shown_node(spot).image == before and Path(s.last_result) == prev_run
    assert bio.previous_node(spot).image == res_img
    assert bpy.ops.stylebrush.swap_result() == {"FINISHED"}
    assert bio.shown_node(spot).image == res_img and Path(s.last_result) == new
    assert bio.previous_node(spot).image == before


def test_restylize_nothing_to_do(addon, spot):
    """Restylize changes with the guidance as the last result had it (a touch-up's, so this
    touches up a touch-up): the CLI says there is nothing to do; the result stays."""
    bio = addon.blendio
    s = bpy.context.scene.stylebrush
    last, shown = s.last_result, bio.shown_node(spot).image
    nodes, n_images = len(spot.active_material.node_tree.nodes), len(bpy.data.images)
    assert bpy.ops.stylebrush.restylize() == {"FINISHED"}
    assert s.status.startswith("nothing to do") and "result is kept" in s.status, s.status
    assert s.last_result == last and bio.shown_node(spot).image == shown
    assert len(spot.active_material.node_tree.nodes) == nodes
    assert len(bpy.data.images) == n_images
    assert not (Path(last).parent / "touchup_2").exists()


# ------------------------------------------------------------------------------------------
# Install backend (last: it points Project Python elsewhere, then puts it back)
# ------------------------------------------------------------------------------------------


def quick_install_commands(real, calls: list, fail: bool = False):
    """``build_commands`` for the test: the real ones are checked, then a venv made without
    pip (seconds, not the real install's minutes and 1 GB) whose "pip install" is a stand-in
    that puts the project's environment and this checkout on the venv's path (a .pth file)
    and prints pip's lines. The ``--version`` check that follows is the real one."""
    py = project_python()
    site = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()

    def build(venv, package, python):
        steps = real(venv, package, python)
        assert steps[0][1] == [python, "-m", "venv", str(venv)], steps
        assert steps[1][1][1:4] == ["-m", "pip", "install"] and steps[1][1][-1] == package
        calls.append(package)
        script = ("import pathlib, sys, sysconfig\n"
                  "print('Collecting sb_mitsuba', flush=True)\n"
                  "print('Collecting torch==2.13.0', flush=True)\n"
                  f"if {fail}: print('ERROR: No matching distribution found for torch'); "
                  "sys.exit(1)\n"
                  "print('Installing collected packages: sb_mitsuba')\n"
                  "pathlib.Path(sysconfig.get_paths()['purelib'], 'sb_test.pth').write_text("
                  f"{site!r} + '\\n' + {str(ROOT)!r} + '\\n')\n"
                  "print('Successfully installed sb_mitsuba-0.1.0')\n")
        return [(steps[0][0], [py, "-m", "venv", "--without-pip", str(venv)], 0.1),
                (steps[1][0], [str(sys.modules[ADDON].install.venv_python(venv)), "-c",
                               script], 0.8)]
    return build


def test_install_backend(addon, tmp_path, monkeypatch):
    """Install backend, as the modal operator runs it (progress in the preferences), then the
    blocking operator: the venv is made, the package given (the Source folder) installed, the
    real ``stylebrush --version`` run, and Project Python points at the new environment."""
    inst, ops = addon.install, addon.operators
    prefs = bpy.context.preferences.addons[ADDON].preferences
    calls: list = []
    monkeypatch.setattr(inst, "build_commands", quick_install_commands(inst.build_commands, calls))
    lay = Layout()
    addon.props.StyleBrushPreferences.draw_backend(prefs, lay)
    assert ("operator", ("stylebrush.install_backend",), {"icon": "IMPORT"}) in lay.calls
    venv = tmp_path / "backend"
    prefs.backend_dir, prefs.backend_package = str(venv), ""
    try:
        ops.begin(bpy.context, "install", ops.start_install, ops.finish_install)
        job = ops.RUN["job"]
        assert "run is in progress" in error_of(bpy.ops.stylebrush.install_backend)
        res, fractions, texts, bars = None, [], set(), 0
        t0 = time.time()
        while res is None and time.time() - t0 < 120:
            res = ops.tick(bpy.context)
            fractions.append(ops.RUN.get("fraction", fractions[-1] if fractions else 0.0))
            texts.add(ops.RUN["text"])
            if res is None:
                lay = Layout()
                addon.props.StyleBrushPreferences.draw_backend(prefs, lay)
                bars += any(n == "progress" for n, _a, _k in lay.calls)
            time.sleep(0.05)
        assert res is not None and res[0] == "INFO", (res, job.error_text())
        assert calls == [str(ROOT)]  # the Source folder preference
        assert fractions == sorted(fractions) and 0 < fractions[-2] <= 1, fractions
        assert bars and any("checking stylebrush --version" in t for t in texts), texts
        assert [c[1:] for c in job.ran[2:]] == [["-m", "sb_mitsuba.cli", "--version"]]
        assert job.ran[2][0] == str(inst.venv_python(venv))
        assert job.version.startswith("stylebrush 0.1.0 (mitsuba "), job.version
        assert prefs.python == str(venv) and prefs.backend_status.startswith("done: stylebrush")
        cmd, _env, where = addon.props.cli_command(bpy.context)
        assert where == "preference" and cmd[0] == str(inst.venv_python(venv))
        # The blocking operator again on the same folder (an environment already: reused).
        prefs.python = project_python()
        assert bpy.ops.stylebrush.install_backend() == {"FINISHED"}
        assert prefs.python == str(venv) and len(calls) == 2
    finally:
        prefs.python = project_python()
        prefs.backend_dir = prefs.backend_package = prefs.backend_status = ""


def test_install_backend_errors(addon, tmp_path, monkeypatch):
    """A failing pip step: its error is reported and Project Python is left as it was; a
    folder that is not empty and not an environment, or nothing to install: one message."""
    inst = addon.install
    prefs = bpy.context.preferences.addons[ADDON].preferences
    calls: list = []
    monkeypatch.setattr(inst, "build_commands",
                        quick_install_commands(inst.build_commands, calls, fail=True))
    prefs.backend_dir = str(tmp_path / "backend")
    try:
        msg = error_of(bpy.ops.stylebrush.install_backend)
        assert "Install backend failed" in msg and "No matching distribution" in msg, msg
        assert prefs.python == project_python() and prefs.backend_status.startswith("failed")
        busy = tmp_path / "busy"
        busy.mkdir()
        (busy / "notes.txt").write_text("mine")
        prefs.backend_dir = str(busy)
        assert "not empty and not a Python environment" in error_of(
            bpy.ops.stylebrush.install_backend)
        prefs.backend_dir, prefs.source = str(tmp_path / "other"), ""
        assert "Nothing to install" in error_of(bpy.ops.stylebrush.install_backend)
        prefs.backend_package = str(tmp_path / "nope.whl")
        assert "neither a sb_mitsuba wheel" in error_of(bpy.ops.stylebrush.install_backend)
        assert len(calls) == 1 and prefs.python == project_python()
    finally:
        prefs.source = str(ROOT)
        prefs.backend_dir = prefs.backend_package = prefs.backend_status = ""
