"""Operators: unwrap, New/Load guidance, styles, Preview guidance, Stylize, Restylize changes
(``stylebrush touchup`` of the last result with the edited guidance), Previous result, Cancel,
Resume, Install backend (the CLI's environment, see :mod:`.install`).

A run is a :class:`runner.Job` (the CLI in a subprocess). The modal operators poll it from a
timer so Blender stays responsive; ``execute`` (scripts, headless tests) runs the same
:func:`start_stylize` / :func:`finish_stylize` path, blocking. Bad states are reported as one
message (``self.report``), never as a traceback.
"""

from __future__ import annotations

import itertools
import json
import re
import shutil
import tempfile
import time
from pathlib import Path

import bpy
from bpy.props import IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from . import blendio, install, props, runner

RUN = runner.RUN  # the one run in flight (runner.py)
PREVIEW_IMAGE = "Style Brush guidance preview"


class UserError(Exception):
    """A state the user can fix; its message is shown as it is."""


def settings(context):
    return context.scene.stylebrush


def ready_object(context):
    """The active mesh and its texture node, or UserError saying what is missing."""
    obj = context.active_object
    probs = blendio.problems(obj)
    if probs:
        raise UserError(probs[0])
    return obj, blendio.texture_node(obj)


def _work_dir(context, obj) -> Path:
    p = props.prefs(context)
    base = bpy.path.abspath(p.work) if p and p.work else None
    if base:
        Path(base).mkdir(parents=True, exist_ok=True)
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", obj.name)
    return Path(tempfile.mkdtemp(prefix=f"stylebrush_{safe}_", dir=base))


def _guidance_png(s, inp: Path) -> Path | None:
    g = s.guidance
    if g is None:
        return None
    if g.is_dirty or g.source == "GENERATED":
        g.pack()  # a painted guidance lives only in memory: keep it in the .blend
    return blendio.save_png(g, inp / "guide.png")


def _scene_args(context, obj, node, inp: Path, guide_required: bool) -> list[str]:
    s = settings(context)
    inp.mkdir(parents=True, exist_ok=True)
    args = [str(blendio.write_obj(obj, inp / "mesh.obj")),  # SCENE: a mesh file
            "--texture", str(blendio.save_png(node.image, inp / "texture.png"))]
    guide = _guidance_png(s, inp)
    if guide is not None:
        args += ["--guide", str(guide)]
    elif guide_required:
        raise UserError("No guidance: click New guidance and paint lines, or Load guidance")
    return args


def _live_args(context) -> list[str]:
    n = props.live_every(context)
    return ["--live-every", str(n)] if n > 0 else []


def _touchup_of(out: Path) -> str | None:
    """The run a run folder touches up (its run.json's ``touchup_of``), else None."""
    try:
        return json.loads((out / "run.json").read_text()).get("touchup_of")
    except (OSError, ValueError, AttributeError):
        return None


def start_stylize(context, resume: str | None = None) -> tuple[runner.Job, dict]:
    """Write the inputs and start ``stylebrush run --progress json`` (or ``--resume``; an
    interrupted touch-up goes on with ``stylebrush touchup --resume``)."""
    s = settings(context)
    cmd, env, _where = props.cli_command(context)
    what = "Stylize"
    if resume:
        out = Path(resume)
        if not (out / "checkpoint.pt").is_file():
            raise UserError(f"Nothing to resume: {out} has no checkpoint")
        obj = bpy.data.objects.get(s.last_object)
        if obj is None:
            raise UserError(f"The object {s.last_object!r} of the interrupted run is gone")
        node = blendio.texture_node(obj)
        if node is None:
            raise UserError(f"{obj.name} has no image texture any more")
        if _touchup_of(out):
            what = "Restylize"
            args = ["touchup", "--resume", str(out), "--progress", "json"]
        else:
            args = ["run", "--resume", str(out), "--progress", "json"]
        args += _live_args(context)
    else:
        obj, node = ready_object(context)
        styles = [(bpy.path.abspath(it.path), bpy.path.abspath(it.mask) if it.mask else "")
                  for it in s.styles if it.path]
        if not styles:
            raise UserError("No style image: add one under Styles")
        work = _work_dir(context, obj)
        inp, out = work / "input", work / "run"
        args = ["run"] + _scene_args(context, obj, node, inp, s.method == "stylebrush")
        masks = [m for _p, m in styles if m]
        if masks and len(masks) != len(styles):
            raise UserError("Give a mask to every style or to none")
        for i, (path, mask) in enumerate(styles):
            if not Path(path).is_file():
                raise UserError(f"Style image not found: {path}")
            dst = inp / f"style{i}_{Path(path).name}"
            shutil.copyfile(path, dst)  # the run folder stays resumable if the file moves
            args += ["--style", str(dst)]
            if mask:
                if not Path(mask).is_file():
                    raise UserError(f"Style mask not found: {mask}")
                args += ["--style-image-mask", mask]
        if len(styles) > 1:
            if s.style_mask is None:
                raise UserError("Several styles need a style-mask texture (one flat colour "
                                "per style)")
            args += ["--style-mask-texture",
                     str(blendio.save_png(s.style_mask, inp / "style_mask.png"))]
        args += ["--preset", s.preset, "--method", s.method, "--out", str(out),
                 "--cache", props.cache_dir(context), "--no-previews", "--progress", "json"]
        if s.iterations > 0:
            args += ["--iterations", str(s.iterations)]
        args += _live_args(context)
    job = runner.Job(cmd + args, env=env, cwd=str(out.parent))
    s.last_run, s.last_object = str(out), obj.name
    s.status = "running"
    return job, {"object": obj.name, "node": node.name, "out": str(out), "what": what}


def start_touchup(context) -> tuple[runner.Job, dict]:
    """Restylize changes: save the guidance as painted now (``guide_edit_N.png`` beside the
    last result) and start ``stylebrush touchup LAST --guide it --out touchup_N``: only the
    texels whose guidance changed are redone, starting from the last result."""
    s = settings(context)
    if not s.last_result:
        raise UserError("No result to restylize yet: Stylize first")
    last = Path(s.last_result)
    if not (last / "run.json").is_file() or not (last / "texture.png").is_file():
        raise UserError(f"The last result's folder {last} is gone: Stylize again")
    obj = bpy.data.objects.get(s.result_object)
    if obj is None:
        raise UserError(f"The object {s.result_object!r} of the last result is gone")
    node = blendio.texture_node(obj)
    if node is None:
        raise UserError(f"{obj.name} has no image texture any more")
    if s.guidance is None:
        raise UserError("No guidance: paint the changes on the guidance image (New guidance "
                        "or Load guidance), then Restylize changes")
    cmd, env, _where = props.cli_command(context)
    work = last.parent
    n = next(i for i in itertools.count(1) if not (work / f"guide_edit_{i}.png").exists()
             and not (work / f"touchup_{i}").exists())
    guide, out = work / f"guide_edit_{n}.png", work / f"touchup_{n}"
    g = s.guidance
    if g.is_dirty or g.source == "GENERATED":
        g.pack()  # the painted guidance lives only in memory: keep it in the .blend
    blendio.save_png(g, guide)
    args = ["touchup", str(last), "--guide", str(guide), "--out", str(out), "--no-previews",
            "--progress", "json"] + _live_args(context)
    job = runner.Job(cmd + args, env=env, cwd=str(work))
    s.last_run, s.last_object = str(out), obj.name
    s.status = "restylizing the changes"
    return job, {"object": obj.name, "node": node.name, "out": str(out), "what": "Restylize",
                 "from": str(last), "guide": str(guide)}


def run_scales(out: str) -> int:
    """``scales`` of the run's config.toml (written by the CLI before it starts), else 1."""
    try:
        m = re.search(r"^scales\s*=\s*(\d+)", (Path(out) / "config.toml").read_text(), re.M)
        return int(m.group(1)) if m else 1
    except OSError:
        return 1


def _nothing_to_do(job: runner.Job) -> str | None:
    """A touch-up's "nothing to do" message (it exits 0 without a status line), else None."""
    if job.returncode != 0 or job.final is not None:
        return None
    return next((m for m in reversed(job.messages()) if "nothing to do" in m), None)


def finish_stylize(context, job: runner.Job, info: dict) -> tuple[str, str]:
    """Load a finished run's (or touch-up's) texture onto the material, the result shown before
    kept as the previous one; it becomes the last result. Returns ``(report level, message)``."""
    s = settings(context)
    what = info.get("what", "Stylize")
    final = job.final or {}
    obj = bpy.data.objects.get(info["object"])
    blendio.end_live(obj)  # the live texture goes; what was shown before comes back
    quiet = _nothing_to_do(job)
    if quiet is not None:
        s.last_run = info.get("from", s.last_run)
        why = quiet.split("; ")[0].replace(": nothing to do", "")
        s.status = f"nothing to do: {why}; the result is kept"
        return "INFO", f"Restylize changes: nothing to do ({why}); the result is kept"
    if final.get("status") == "interrupted":
        s.status = "interrupted: Resume continues it"
        return "WARNING", f"{what} cancelled; the checkpoint is kept in {info['out']}"
    if final.get("status") != "done" or job.returncode != 0:
        s.status = "failed: " + job.error_text()
        return "ERROR", f"{what} failed: {job.error_text()}"
    node = obj.active_material.node_tree.nodes.get(info["node"]) if obj and \
        obj.active_material else None
    if node is None:
        s.status = "done; the object or its texture node is gone"
        return "ERROR", f"The result is in {final['texture']}, but {info['object']} or its " \
                        "texture node is gone"
    try:
        img = blendio.load_result(obj, node, Path(final["texture"]), run=final["out"])
    except RuntimeError as e:
        s.status = f"failed: cannot load {final['texture']}"
        return "ERROR", f"Cannot load the result {final['texture']}: {e}"
    s.last_result, s.result_object = str(final["out"]), obj.name
    secs = final.get("seconds", 0)
    if what == "Restylize":
        try:
            share = json.loads((Path(final["out"]) / "run.json").read_text())["region"]["share"]
            where = f"{100 * share:.1f} % of the texture redone"
        except (OSError, ValueError, KeyError, TypeError):
            where = "the changed texels redone"
        s.status = f"done: {img.name} on the Base Color, {where} ({secs:.0f} s)"
        return "INFO", f"Restylized {obj.name}: {where}; {img.name} is on the Base Color, " \
                       "the previous result is kept (Previous result swaps back)"
    s.status = f"done: {img.name} on the Base Color ({secs:.0f} s)"
    return "INFO", f"Stylized {obj.name}: {img.name} is on the Base Color; the original " \
                   f"texture {node.image.name} is kept in the material"


def start_preview(context) -> tuple[runner.Job, dict]:
    obj, node = ready_object(context)
    cmd, env, _where = props.cli_command(context)
    work = _work_dir(context, obj)
    args = ["guidance", "preview"] + _scene_args(context, obj, node, work / "input", True)
    out = work / "preview"
    args += ["--out", str(out), "--views", "4", "--size", "256", "--force"]
    job = runner.Job(cmd + args, env=env, cwd=str(work))
    settings(context).status = "previewing the guidance"
    return job, {"out": str(out)}


def finish_preview(context, job: runner.Job, info: dict) -> tuple[str, str]:
    s = settings(context)
    png = Path(info["out"]) / "guidance_preview.png"
    if job.returncode != 0 or not png.is_file():
        s.status = "failed: " + job.error_text()
        return "ERROR", f"Preview guidance failed: {job.error_text()}"
    old = bpy.data.images.get(PREVIEW_IMAGE)
    if old is not None:
        bpy.data.images.remove(old)
    img = bpy.data.images.load(str(png), check_existing=False)
    img.name = PREVIEW_IMAGE
    shown = show_image(context, img)
    s.status = "guidance preview: rows are views; columns: guide, directions, angle sets"
    return "INFO", f"Guidance preview in the image {img.name}" + ("" if shown else
                                                                   " (open an Image Editor)")


def show_image(context, img) -> bool:
    """Show ``img`` in an Image Editor: an open one, else a new window. False if none."""
    wm = context.window_manager
    for win in wm.windows:
        for area in win.screen.areas:
            if area.type == "IMAGE_EDITOR":
                area.spaces.active.image = img
                return True
    if bpy.app.background:
        return False
    try:
        bpy.ops.wm.window_new()
        area = wm.windows[-1].screen.areas[0]
        area.type = "IMAGE_EDITOR"
        area.spaces.active.image = img
        return True
    except (RuntimeError, IndexError):
        return False


# ------------------------------------------------------------------------------------------
# Running a job: modal (interactive) or blocking (execute)
# ------------------------------------------------------------------------------------------


def _redraw(context) -> None:
    for win in context.window_manager.windows:
        for area in win.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


def _status(context, text: str | None) -> None:
    RUN["text"] = text or ""
    ws = getattr(context, "workspace", None)
    if ws is not None:
        ws.status_text_set(text)


def begin(context, kind: str, start, finish) -> None:
    """Start a job (``start(context) -> (job, info)``) as the one run in flight."""
    if RUN["job"] is not None:
        raise UserError("A Style Brush run is in progress: wait or Cancel it")
    job, info = start(context)
    RUN.update(job=job, info=info, kind=kind, finish=finish, fraction=0.0, text="", live=0)


def show_live(context, info: dict, png: str) -> None:
    """Show the run's texture so far (a ``{"live": PNG}`` line) on its object's material."""
    obj = bpy.data.objects.get(info["object"])
    mat = obj.active_material if obj is not None else None
    node = mat.node_tree.nodes.get(info["node"]) if mat and mat.node_tree else None
    if node is None or not Path(png).is_file():
        return
    try:
        blendio.show_live(obj, node, Path(png))
    except RuntimeError:  # unreadable just now: the next line shows a newer one
        return
    RUN["live"] += 1


def tick(context) -> tuple[str, str] | None:
    """One timer step of the run in flight: read its progress, update the status bar; when it
    has ended, finish it (load the result) and return ``(report level, message)``."""
    job, info = RUN["job"], RUN["info"]
    if job is None:
        return None
    updates = job.poll()
    if RUN["kind"] == "stylize":
        live = [u["live"] for u in updates if "live" in u]
        if live:
            show_live(context, info, live[-1])  # the newest only: each is the whole texture
        RUN["fraction"] = runner.fraction(job.last, run_scales(info["out"]))
        text = f"Style Brush: {runner.describe(job.last)}"
        if job.cancelled:
            text += " (cancelling: saving the checkpoint)"
    elif RUN["kind"] == "install":
        RUN["fraction"] = job.fraction
        text = f"Style Brush: {job.text}"
    else:
        text = "Style Brush: previewing the guidance"
    _status(context, text)
    if not job.done:
        return None
    if RUN["kind"] == "stylize":
        live = [u["live"] for u in job.poll() if "live" in u]
        if live:
            show_live(context, info, live[-1])
    else:
        job.poll()
    finish = RUN["finish"]
    RUN.update(job=None, info=None, kind=None, finish=None)
    _status(context, None)
    try:
        return finish(context, job, info)
    except (UserError, RuntimeError, OSError, KeyError) as e:
        return "ERROR", str(e)


class _JobOperator:
    """Mixin for operators that run a job: ``start(context) -> (job, info)`` and
    ``finish(context, job, info) -> (level, message)``. ``invoke`` runs it modally (a timer
    calls :func:`tick`); ``execute`` (scripts, headless) loops on :func:`tick`, blocking."""

    kind = "stylize"
    _timer = None

    def start(self, context):
        raise NotImplementedError

    def finish(self, context, job, info):
        raise NotImplementedError

    def _begin(self, context) -> bool:
        try:
            begin(context, self.kind, self.start, self.finish)
        except (UserError, runner.CliNotFound, install.InstallError, OSError) as e:
            self.report({"ERROR"}, str(e))
            return False
        return True

    def _end(self, context, level: str, msg: str) -> set:
        self.report({level}, msg)
        _redraw(context)
        return {"FINISHED"} if level != "ERROR" else {"CANCELLED"}

    def execute(self, context):
        if not self._begin(context):
            return {"CANCELLED"}
        while (res := tick(context)) is None:
            time.sleep(0.2)
        return self._end(context, *res)

    def invoke(self, context, event):
        if not self._begin(context):
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.25, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        res = tick(context)
        wm = context.window_manager
        wm.progress_update(int(100 * RUN.get("fraction", 0.0)))
        _redraw(context)
        if res is None:
            return {"PASS_THROUGH"}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        return self._end(context, *res)


class STYLEBRUSH_OT_stylize(_JobOperator, bpy.types.Operator):
    """Stylize the active mesh's texture with the CLI (writes the inputs to a working folder)"""

    bl_idname = "stylebrush.stylize"
    bl_label = "Stylize"

    def start(self, context):
        return start_stylize(context)

    def finish(self, context, job, info):
        return finish_stylize(context, job, info)


class STYLEBRUSH_OT_resume(_JobOperator, bpy.types.Operator):
    """Continue the cancelled run from its checkpoint"""

    bl_idname = "stylebrush.resume"
    bl_label = "Resume"

    def start(self, context):
        return start_stylize(context, resume=settings(context).last_run)

    def finish(self, context, job, info):
        return finish_stylize(context, job, info)


class STYLEBRUSH_OT_restylize(_JobOperator, bpy.types.Operator):
    """Redo only what the guidance edit changed: stylebrush touchup of the last result with the
    guidance as painted now (the texels it does not reach stay as they are)"""

    bl_idname = "stylebrush.restylize"
    bl_label = "Restylize changes"

    def start(self, context):
        return start_touchup(context)

    def finish(self, context, job, info):
        return finish_stylize(context, job, info)


class STYLEBRUSH_OT_swap_result(bpy.types.Operator):
    """Swap the result on the Base Color with the previous one (one click back, the next
    forward); Restylize changes then starts from the result shown"""

    bl_idname = "stylebrush.swap_result"
    bl_label = "Previous result"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        s = settings(context)
        if RUN["job"] is not None and RUN["kind"] == "stylize":
            self.report({"ERROR"}, "A Style Brush run is in progress: wait or Cancel it")
            return {"CANCELLED"}
        obj = bpy.data.objects.get(s.result_object) or context.active_object
        run = blendio.swap_results(obj) if obj is not None else None
        if run is None:
            self.report({"ERROR"}, "No previous result to go back to")
            return {"CANCELLED"}
        if run:
            s.last_result = run
        img = blendio.shown_node(obj).image
        s.status = f"showing {img.name}; Restylize changes starts from it"
        self.report({"INFO"}, f"{img.name} is on the Base Color; Previous result swaps back")
        _redraw(context)
        return {"FINISHED"}


class STYLEBRUSH_OT_preview_guidance(_JobOperator, bpy.types.Operator):
    """Show what the guidance says: the direction field over a few views"""

    bl_idname = "stylebrush.preview_guidance"
    bl_label = "Preview guidance"
    kind = "preview"

    def start(self, context):
        return start_preview(context)

    def finish(self, context, job, info):
        return finish_preview(context, job, info)


class STYLEBRUSH_OT_cancel(bpy.types.Operator):
    """Stop the run cleanly: the CLI saves its texture and a checkpoint for Resume"""

    bl_idname = "stylebrush.cancel"
    bl_label = "Cancel"

    def execute(self, context):
        job = RUN["job"]
        if job is None:
            self.report({"WARNING"}, "No Style Brush run in progress")
            return {"CANCELLED"}
        job.cancel()
        self.report({"INFO"}, "Cancelling the install" if RUN["kind"] == "install" else
                    "Cancelling: the CLI saves a checkpoint")
        return {"FINISHED"}


def start_install(context) -> tuple[install.Install, dict]:
    """Start Install backend: the venv in the Backend folder preference (else the extension's
    user folder), the package from :func:`install.find_package`, then the ``--version`` check."""
    p = props.prefs(context)
    venv = Path(props.backend_dir(context))
    install.check_folder(venv)
    package = install.find_package(bpy.path.abspath(p.backend_package) if p.backend_package
                                   else "", bpy.path.abspath(p.source) if p.source else "",
                                   props.addon_dir())
    steps = install.build_commands(venv, package, install.base_python())
    job = install.Install(steps + [install.check_command(venv)], env=runner.child_env())
    p.backend_status = f"installing {package} into {venv}"
    return job, {"venv": str(venv), "package": package}


def finish_install(context, job: install.Install, info: dict) -> tuple[str, str]:
    """On success the Project Python preference is the new environment."""
    p = props.prefs(context)
    if not job.ok:
        p.backend_status = f"failed: {job.error_text()}"
        return "ERROR", f"Install backend failed: {job.error_text()}"
    p.python = info["venv"]
    p.backend_status = f"done: {job.version} in {info['venv']}"
    return "INFO", f"Backend installed in {info['venv']} ({job.version}); Project Python " \
                   "points at it"


class STYLEBRUSH_OT_install_backend(_JobOperator, bpy.types.Operator):
    """Make the CLI's environment: a venv with sb_mitsuba and its pinned dependencies
    (downloads about 1 GB), checked with stylebrush --version; Project Python is set to it"""

    bl_idname = "stylebrush.install_backend"
    bl_label = "Install backend"
    kind = "install"

    def start(self, context):
        return start_install(context)

    def finish(self, context, job, info):
        return finish_install(context, job, info)


# ------------------------------------------------------------------------------------------
# Set-up operators
# ------------------------------------------------------------------------------------------


class STYLEBRUSH_OT_unwrap(bpy.types.Operator):
    """Unwrap the active mesh (Smart UV Project) so it can be textured"""

    bl_idname = "stylebrush.unwrap"
    bl_label = "UV Unwrap"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        obj = context.active_object
        if obj is None or obj.type != "MESH":
            self.report({"ERROR"}, "Select a mesh object (no active mesh)")
            return {"CANCELLED"}
        mode = obj.mode
        bpy.ops.object.mode_set(mode="EDIT")
        bpy.ops.mesh.select_all(action="SELECT")
        bpy.ops.uv.smart_project()
        bpy.ops.object.mode_set(mode="OBJECT" if mode == "EDIT" else mode)
        self.report({"INFO"}, f"Unwrapped {obj.name}")
        return {"FINISHED"}


class STYLEBRUSH_OT_new_guidance(bpy.types.Operator):
    """A white guidance image at the texture's size: paint dark contour lines on the surface"""

    bl_idname = "stylebrush.new_guidance"
    bl_label = "New guidance"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        try:
            obj, node = ready_object(context)
        except UserError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        img = blendio.new_guidance(obj, node)
        settings(context).guidance = img
        warn = blendio.start_painting(context, obj, img)
        if warn:
            self.report({"WARNING"}, warn)
        else:
            self.report({"INFO"}, f"Paint contour lines on {obj.name} (image {img.name})")
        return {"FINISHED"}


class STYLEBRUSH_OT_load_guidance(bpy.types.Operator, ImportHelper):
    """Use an existing guidance image (dark lines on white, in the mesh's UV space)"""

    bl_idname = "stylebrush.load_guidance"
    bl_label = "Load guidance"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default="*.png;*.jpg;*.jpeg;*.tif;*.tiff;*.exr",
                                options={"HIDDEN"})

    def execute(self, context):
        try:
            obj, _node = ready_object(context)
            img = bpy.data.images.load(self.filepath, check_existing=True)
        except UserError as e:
            self.report({"ERROR"}, str(e))
            return {"CANCELLED"}
        except RuntimeError:
            self.report({"ERROR"}, f"Cannot read the image {self.filepath}")
            return {"CANCELLED"}
        blendio.add_guidance_node(obj, img)
        settings(context).guidance = img
        context.scene.tool_settings.image_paint.canvas = img
        self.report({"INFO"}, f"Guidance: {img.name}")
        return {"FINISHED"}


class STYLEBRUSH_OT_style_add(bpy.types.Operator):
    """Add a style image"""

    bl_idname = "stylebrush.style_add"
    bl_label = "Add style"

    def execute(self, context):
        settings(context).styles.add()
        return {"FINISHED"}


class STYLEBRUSH_OT_style_remove(bpy.types.Operator):
    """Remove this style"""

    bl_idname = "stylebrush.style_remove"
    bl_label = "Remove style"

    index: IntProperty()

    def execute(self, context):
        styles = settings(context).styles
        if 0 <= self.index < len(styles):
            styles.remove(self.index)
        return {"FINISHED"}


CLASSES = (STYLEBRUSH_OT_stylize, STYLEBRUSH_OT_restylize, STYLEBRUSH_OT_swap_result,
           STYLEBRUSH_OT_resume, STYLEBRUSH_OT_preview_guidance,
           STYLEBRUSH_OT_cancel, STYLEBRUSH_OT_unwrap, STYLEBRUSH_OT_new_guidance,
           STYLEBRUSH_OT_load_guidance, STYLEBRUSH_OT_style_add, STYLEBRUSH_OT_style_remove,
           STYLEBRUSH_OT_install_backend)
