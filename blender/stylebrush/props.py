"""The add-on's settings: preferences (where the CLI is) and per-scene run settings."""

from __future__ import annotations

import os
from pathlib import Path

import bpy
from bpy.props import CollectionProperty, EnumProperty, IntProperty, PointerProperty, StringProperty

from . import runner

PRESETS = [("preview", "Preview", "CPU-friendly: minutes on a laptop (default)"),
           ("tiny", "Tiny", "Seconds: a quick check that everything works"),
           ("detail", "Detail", "Sharper up close: the texture supervised at about one texel "
            "per pixel, about 4x Preview's time"),
           ("paper", "Paper", "The paper's settings: 2048² texture, slow without a GPU")]
METHODS = [("stylebrush", "Style Brush", "Directional NNFM: strokes follow the guidance lines"),
           ("nnfm", "NNFM", "Undirected NNFM: no guidance needed")]


def addon_dir() -> Path:
    return Path(__file__).resolve().parent


def prefs(context=None):
    context = context or bpy.context
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon else None


def cli_command(context=None) -> tuple[list[str], dict, str]:
    """``(command prefix, environment, where found)`` of the CLI; raises
    :class:`runner.CliNotFound`."""
    p = prefs(context)
    cmd, where = runner.find_cli(bpy.path.abspath(p.python) if p and p.python else "",
                                 addon_dir=addon_dir())
    env = runner.child_env(bpy.path.abspath(p.source) if p and p.source else "")
    return cmd, env, where


def live_every(context=None) -> int:
    """The preference "Live update every": steps between the CLI's live textures (0: off)."""
    p = prefs(context)
    return max(0, int(p.live_every)) if p else 10


def backend_dir(context=None) -> str:
    """Where Install backend makes the environment: the Backend folder preference, else the
    extension's user folder (``.../stylebrush/backend``)."""
    p = prefs(context)
    if p and p.backend_dir:
        return bpy.path.abspath(p.backend_dir)
    try:
        return bpy.utils.extension_path_user(__package__, path="backend", create=False)
    except (ValueError, AttributeError):
        return os.path.expanduser("~/.local/share/stylebrush/backend")


def cache_dir(context=None) -> str:
    p = prefs(context)
    if p and p.cache:
        return bpy.path.abspath(p.cache)
    try:
        return bpy.utils.extension_path_user(__package__, path="cache", create=True)
    except (ValueError, AttributeError):
        path = Path(os.path.expanduser("~/.cache/stylebrush"))
        path.mkdir(parents=True, exist_ok=True)
        return str(path)


class StyleBrushPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    python: StringProperty(
        name="Project Python", subtype="FILE_PATH",
        description="The sb_mitsuba environment: its folder (.venv), its bin/python, or the "
                    "stylebrush script. Empty: auto-detect (STYLEBRUSH_PYTHON, the checkout's "
                    ".venv, stylebrush on PATH)")
    source: StringProperty(
        name="Source folder", subtype="DIR_PATH",
        description="Optional: a checkout of sb_mitsuba to run instead of the installed package "
                    "(added to PYTHONPATH)")
    cache: StringProperty(
        name="Cache folder", subtype="DIR_PATH",
        description="Where the CLI caches style dictionaries (empty: the extension's user folder)")
    work: StringProperty(
        name="Working folder", subtype="DIR_PATH",
        description="Where runs are written (empty: the system's temporary folder)")
    live_every: IntProperty(
        name="Live update every", min=0, default=10,
        description="While a run goes, show its texture so far on the material every this many "
                    "optimization steps (0: only the result)")
    backend_dir: StringProperty(
        name="Backend folder", subtype="DIR_PATH",
        description="Where Install backend makes the environment (empty: the extension's user "
                    "folder)")
    backend_package: StringProperty(
        name="Package", subtype="FILE_PATH",
        description="What Install backend installs: a sb_mitsuba wheel (.whl) or checkout "
                    "folder (empty: the Source folder, else the checkout the add-on runs from)")
    backend_status: StringProperty(name="Install status", default="")

    def draw(self, context):
        col = self.layout.column()
        col.prop(self, "python")
        col.prop(self, "source")
        col.prop(self, "cache")
        col.prop(self, "work")
        col.prop(self, "live_every")
        self.draw_backend(col.box())
        try:
            cmd, _env, where = cli_command(context)
            col.label(text=f"CLI: {' '.join(cmd)} ({where})", icon="CHECKMARK")
        except runner.CliNotFound as e:
            col.label(text=str(e), icon="ERROR")


    def draw_backend(self, box):
        box.label(text="Backend: a Python environment with sb_mitsuba", icon="CONSOLE")
        box.prop(self, "backend_dir")
        box.prop(self, "backend_package")
        run = runner.RUN
        if run["job"] is not None and run["kind"] == "install":
            text = (run.get("text") or "starting").replace("Style Brush: ", "")
            if hasattr(box, "progress"):
                box.progress(factor=run.get("fraction", 0.0), type="BAR", text=text)
            else:
                box.label(text=text)
            box.operator("stylebrush.cancel", icon="CANCEL")
        else:
            box.operator("stylebrush.install_backend", icon="IMPORT")
        if self.backend_status:
            box.label(text=self.backend_status,
                      icon="ERROR" if self.backend_status.startswith("failed") else "INFO")


class StyleItem(bpy.types.PropertyGroup):
    path: StringProperty(name="Style", subtype="FILE_PATH", description="Style image")
    mask: StringProperty(name="Mask", subtype="FILE_PATH",
                         description="Optional partial-style mask on the style image (white: use)")


class StyleBrushSettings(bpy.types.PropertyGroup):
    guidance: PointerProperty(type=bpy.types.Image, name="Guidance",
                              description="Texture with painted contour lines (dark on white)")
    styles: CollectionProperty(type=StyleItem)
    style_mask: PointerProperty(type=bpy.types.Image, name="Style mask",
                                description="With several styles: a texture choosing the style "
                                            "per region (darkest = first style)")
    preset: EnumProperty(name="Preset", items=PRESETS, default="preview")
    iterations: IntProperty(name="Iterations", min=0, default=0,
                            description="Iterations per scale (0: the preset's)")
    method: EnumProperty(name="Method", items=METHODS, default="stylebrush")
    status: StringProperty(name="Status", default="")
    last_run: StringProperty(name="Last run", subtype="DIR_PATH", default="",
                             description="The run folder of the last run started (Resume)")
    last_object: StringProperty(default="")
    last_result: StringProperty(name="Last result", subtype="DIR_PATH", default="",
                                description="The finished run folder of the result on the "
                                            "material: Restylize changes starts from it")
    result_object: StringProperty(default="")


CLASSES = (StyleBrushPreferences, StyleItem, StyleBrushSettings)
