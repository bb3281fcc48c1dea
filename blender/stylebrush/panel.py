"""The "Style Brush" sidebar panel of the 3D viewport (N panel, tab "Style Brush")."""

from __future__ import annotations

from pathlib import Path

import bpy

from . import blendio, operators


class STYLEBRUSH_PT_panel(bpy.types.Panel):
    bl_label = "Style Brush"
    bl_idname = "STYLEBRUSH_PT_panel"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Style Brush"

    def draw(self, context):
        layout = self.layout
        s = context.scene.stylebrush
        obj = context.active_object
        probs = blendio.problems(obj)
        for p in probs:
            layout.label(text=p, icon="ERROR")
        if obj is not None and obj.type == "MESH" and not obj.data.uv_layers:
            layout.operator("stylebrush.unwrap", icon="UV")
        if probs:
            return
        node = blendio.texture_node(obj)
        w, h = node.image.size
        layout.label(text=f"{obj.name}: texture {node.image.name} ({w}×{h})", icon="TEXTURE")

        box = layout.box()
        box.label(text="Guidance", icon="BRUSH_DATA")
        box.template_ID(s, "guidance")
        row = box.row(align=True)
        row.operator("stylebrush.new_guidance", icon="ADD")
        row.operator("stylebrush.load_guidance", icon="FILEBROWSER")

        box = layout.box()
        box.label(text="Styles", icon="IMAGE_DATA")
        for i, it in enumerate(s.styles):
            row = box.row(align=True)
            row.prop(it, "path", text="")
            row.operator("stylebrush.style_remove", text="", icon="X").index = i
            box.prop(it, "mask", text="Mask")
        box.operator("stylebrush.style_add", icon="ADD")
        if len(s.styles) > 1:
            box.template_ID(s, "style_mask", open="image.open")

        col = layout.column()
        col.prop(s, "preset")
        col.prop(s, "iterations")
        col.prop(s, "method")

        job = operators.RUN["job"]
        if job is None:
            layout.operator("stylebrush.preview_guidance", icon="HIDE_OFF")
            layout.operator("stylebrush.stylize", icon="SHADERFX")
            row = layout.row(align=True)
            sub = row.row(align=True)  # enabled once there is a result to start from
            sub.enabled = bool(s.last_result) and (Path(s.last_result) / "run.json").is_file()
            sub.operator("stylebrush.restylize", icon="BRUSH_DATA")
            if blendio.previous_node(bpy.data.objects.get(s.result_object)) is not None:
                row.operator("stylebrush.swap_result", icon="LOOP_BACK")
            if s.last_run and (Path(s.last_run) / "checkpoint.pt").is_file() \
                    and s.status.startswith("interrupted"):
                layout.operator("stylebrush.resume", icon="PLAY")
        else:
            text = operators.RUN.get("text") or "Style Brush: starting"
            if hasattr(layout, "progress"):
                layout.progress(factor=operators.RUN.get("fraction", 0.0), type="BAR",
                                text=text.replace("Style Brush: ", ""))
            else:
                layout.label(text=text)
            if operators.RUN["kind"] == "stylize":
                layout.operator("stylebrush.cancel", icon="CANCEL")
        if s.status:
            icon = "ERROR" if s.status.startswith("failed") else "INFO"
            for i, chunk in enumerate(_wrap(s.status, 48)):
                layout.label(text=chunk, icon=icon if i == 0 else "BLANK1")


def _wrap(text: str, width: int) -> list[str]:
    words, lines, cur = text.split(), [], ""
    for w in words:
        if cur and len(cur) + 1 + len(w) > width:
            lines.append(cur)
            cur = w
        else:
            cur = f"{cur} {w}".strip()
    return lines + [cur] if cur else lines


CLASSES = (STYLEBRUSH_PT_panel,)
