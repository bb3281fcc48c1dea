"""Style Brush for Blender: paint guidance contours on the surface (Texture Paint), stylize the
texture with the sb_mitsuba CLI, get the result on the material.

The add-on runs inside Blender's interpreter, which has neither torch nor Mitsuba: it drives
the project's ``stylebrush`` CLI in a subprocess (see :mod:`.runner`), found through the
add-on preference "Project Python".
"""

from __future__ import annotations

import bpy

from . import operators, panel, props

_CLASSES = props.CLASSES + operators.CLASSES + panel.CLASSES


def register() -> None:
    for cls in _CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.stylebrush = bpy.props.PointerProperty(type=props.StyleBrushSettings)


def unregister() -> None:
    job = operators.RUN.get("job")
    if job is not None:
        job.cancel()
    del bpy.types.Scene.stylebrush
    for cls in reversed(_CLASSES):
        bpy.utils.unregister_class(cls)
