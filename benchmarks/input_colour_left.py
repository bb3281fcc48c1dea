"""How much of a finished run's texture still carries the input texture's own colours.

The optimization starts from the input colour-matched to the style (paper §3.4); a texel that
ends up at its *input* colour was never matched, and shows as a patch of the original colours
(before the colour map was applied to every texel, bob's yellow at the neck crease and under the
body: docs/DESIGN.md "Colour matching every texel"). For each run folder, prints the share of
texels of ``texture.png`` as written within ``--tol`` (max over RGB, [0, 1] scale) of the input
texture at the same texel (resized to the same size), over the whole texture and over the chart
texels (inside the UV triangles, not eroded). Where the style's colour map moves the input's
colours far (bob's yellow under The Great Wave's or The Starry Night's palette), a texel near
its input colour is one the map did not reach.

    python benchmarks/input_colour_left.py out/suite_cm/bob-great_wave-stylebrush-s0 [...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def near_input(texture: np.ndarray, original: np.ndarray, tol: float) -> np.ndarray:
    """(H, W) bool: texels within ``tol`` (max over RGB) of ``original``; both (H, W, 3) float
    RGB in [0, 1], the same size."""
    return np.abs(texture - original).max(-1) <= tol


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--tol", type=float, default=0.06)
    a = p.parse_args(argv)
    from sb_mitsuba.evaluate.texture_metrics import chart_mask
    from sb_mitsuba.render.variant import choose_variant
    from sb_mitsuba.scene.imageio import load_image, resize_image
    from sb_mitsuba.scene.scene import load_scene

    choose_variant()

    print(f"texels at the input's colour (within {a.tol} of it)")
    print(f"{'run':>44s}  {'texture':>8s}  {'chart texels':>12s}")
    for run in a.runs:
        info = json.loads((run / "run.json").read_text())
        tex = load_image(run / "texture.png")
        orig = resize_image(load_image(info["texture"]), tex.shape[:2])
        left = near_input(tex, orig, a.tol)
        chart = chart_mask(load_scene(info["scene"]).mesh, tex.shape[:2], erode=0)
        print(f"{run.name:>44s}  {left.mean():8.1%}  {left[chart].mean():12.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
