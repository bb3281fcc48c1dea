"""Tests of the Blender add-on: run by Blender's interpreter (``.venv-blender/bin/python -m
pytest tests/blender``, see ``make test``); the project's venv, which has no ``bpy``, skips
collecting them."""

from __future__ import annotations

import os
import tempfile

# Blender's user folders (preferences, installed extensions) in a throw-away place, set
# before bpy is imported: the tests never touch the user's own Blender set-up.
os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="sb_blender_user_"))

try:
    import bpy  # noqa: F401
except ImportError:
    collect_ignore_glob = ["test_*.py"]
