"""Tests of the Blender add-on: run by Blender's interpreter (``.venv-blender/bin/python -m
pytest tests/blender``, see ``make test``); the project's venv, which has no ``bpy``, skips
collecting them."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

# Blender's user folders (preferences, installed extensions) in a throw-away place, set
# before bpy is imported and removed at exit: the tests never touch the user's own Blender
# set-up and leave nothing behind.
if "BLENDER_USER_RESOURCES" not in os.environ:
    _user = tempfile.mkdtemp(prefix="sb_blender_user_")
    os.environ["BLENDER_USER_RESOURCES"] = _user
    atexit.register(shutil.rmtree, _user, ignore_errors=True)

try:
    import bpy  # noqa: F401
except ImportError:
    collect_ignore_glob = ["test_*.py"]
