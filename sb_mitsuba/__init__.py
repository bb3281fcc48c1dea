"""sb_mitsuba: Style Brush guided style transfer for textured meshes, on Mitsuba 3.

The driver-script API, importable from the package itself::

    from sb_mitsuba import Style, load_image, load_scene, make_config, stylize

The names are resolved on first use (PEP 562), so ``import sb_mitsuba`` stays cheap: it does
not import torch or Mitsuba until one of them is needed.
"""

from __future__ import annotations

import importlib
import os
from typing import Any

__version__ = "0.1.0"

# Before torch is imported (its OpenMP runtime, libgomp, reads these once, when it loads).
# Workers that spin long after each parallel region (libgomp's default) steal the cores from
# Dr.Jit's own thread pool, which renders in the loop between torch's kernels: the Mitsuba step
# 1.38 s spinning, 0.94 s passive (benchmarks/speed.py, preview, 2-core AVX2 CPU). Workers that
# never spin (OMP_WAIT_POLICY=PASSIVE) sleep and wake between every two small kernels: the
# contour fields took 2.4-2.8 s of a touch-up, 1.2-2.2 s with a short spin, and a preview run
# 63.7-66.7 s against 61.7-62.2 s (docs/notes/2026-12-25-part-render.md). So a short spin
# (GOMP_SPINCOUNT, in busy-wait iterations). A wait policy or spin count the user set is kept.
if "OMP_WAIT_POLICY" not in os.environ:
    os.environ.setdefault("GOMP_SPINCOUNT", "10000")

#: Public name → module that defines it.
_API = {
    "stylize": "optim.optimize", "optimize": "optim.optimize", "Result": "optim.optimize",
    "Event": "progress", "Callback": "progress",
    "Style": "style.style", "load_style": "style.style", "prepare_style": "style.style",
    "Config": "config", "make_config": "config", "PRESETS": "config",
    "load_scene": "scene.scene", "SceneInput": "scene.scene",
    "load_image": "scene.imageio", "load_mask": "scene.imageio", "save_image": "scene.imageio",
    "load_checkpoint": "optim.checkpoint", "evaluate_run": "evaluate.metrics",
    "export_mesh": "outputs.export",
    "final_texture": "outputs.outputs", "lit_previews": "outputs.outputs",
    "choose_variant": "render.variant", "InputError": "errors", "SetupError": "errors",
}

__all__ = sorted(_API)

def __getattr__(name: str) -> Any:
    mod = _API.get(name)
    if mod is None:
        raise AttributeError(f"module 'sb_mitsuba' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{mod}", __name__), name)
