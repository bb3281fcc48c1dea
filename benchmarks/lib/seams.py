"""``figures.py seams``: how well the two sides of each UV seam agree in finished runs' textures
(issue 11).

For each run folder: the RMS RGB difference across the scene's UV seams
(``sb_mitsuba.render.seams.seam_difference``) of ``texture.png`` as written, looked up on the border
itself and 1, 2 and 4 texels into each island (the two lookups are then 2, 4, 8 texels apart on
the surface, so even a smooth texture differs a little there), beside the same figures of the
run's ``texture_color_matched.png`` (the optimizer's starting point, continuous up to that
spacing) and the run's seam term and style loss over its last 20 steps.

    python benchmarks/figures.py seams out/demo out/seam_run [--scene scenes/spot/spot.xml]
    python benchmarks/figures.py seams --time 448 --scene scenes/spot/spot.xml  # the term's cost
    python benchmarks/figures.py seams RUN --overlay S.png  # for render_example.py --texture

``--overlay PNG`` writes the first run's texture.png lightened with its seams painted red (the
texels the seam term ties, 0.5–1.5 texels into each island), for
``blender/render_example.py --texture PNG``. ``--time S`` times one evaluation and backward
of the seam term as a step computes it (the insets of ``render.seams.SEAM_INSETS``) on an S×S
texture: median of 20, seconds.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

INSETS = (0.0, 1.0, 2.0, 4.0)


def overlay(run: Path, scene_path: str | None, out: Path) -> int:
    from sb_mitsuba.evaluate.metrics import run_scene
    from sb_mitsuba.render.seams import seam_samples
    from sb_mitsuba.scene.imageio import load_image, save_image
    from sb_mitsuba.scene.scene import load_scene

    scene = (load_scene(scene_path) if scene_path
             else run_scene(run, json.loads((run / "run.json").read_text())))
    tex = load_image(run / "texture.png")[..., :3]
    tex = 0.5 + 0.5 * tex  # lightened, so the red stands out
    h, w = tex.shape[:2]
    for inset in (0.5, 1.0, 1.5):
        for uv in seam_samples(scene.mesh, (h, w), per_texel=3.0, inset=inset):
            x = np.floor(uv[:, 0] * w).astype(int) % w  # UVs may leave [0, 1]: wrapped
            y = np.floor(uv[:, 1] * h).astype(int) % h
            tex[y, x] = (0.85, 0.0, 0.0)
    save_image(out, tex)
    print(f"wrote {out}")
    return 0


def time_term(mesh, size: int) -> int:
    import torch

    from sb_mitsuba.render.seams import seam_loss, seam_points

    ua, ub = seam_points(mesh, (size, size), 1.0)
    tex = torch.rand(size, size, 3, requires_grad=True)
    times = []
    for _ in range(20):
        t0 = time.perf_counter()
        seam_loss(tex, ua, ub).backward()
        times.append(time.perf_counter() - t0)
    print(f"seam term on {size}x{size}: {len(ua)} points, forward + backward "
          f"{np.median(times) * 1e3:.1f} ms (median of 20, {torch.get_num_threads()} threads)")
    return 0


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="*", type=Path)
    p.add_argument("--scene", default=None, help="default: the scene each run.json names")
    p.add_argument("--overlay", type=Path, default=None, metavar="PNG",
                   help="write the first run's texture with its seams marked")
    p.add_argument("--time", type=int, default=0, metavar="S",
                   help="time the seam term on an SxS texture of --scene")


def run(a: argparse.Namespace) -> int:
    from sb_mitsuba.render.seams import seam_difference, seam_edges
    from sb_mitsuba.render.variant import choose_variant
    from sb_mitsuba.scene.imageio import load_image
    from sb_mitsuba.scene.scene import load_scene

    choose_variant("llvm_ad_rgb")
    if a.time:
        return time_term(load_scene(a.scene).mesh, a.time)
    if a.overlay:
        return overlay(a.runs[0], a.scene, a.overlay)
    print("run / texture".ljust(44) + "".join(f"inset {i:g}".rjust(10) for i in INSETS)
          + "   seam term  style")
    for run in a.runs:
        info = json.loads((run / "run.json").read_text())
        scene = load_scene(a.scene or info["scene"])
        hist = json.loads((run / "loss_history.json").read_text())
        hist = hist if isinstance(hist, list) else hist.get("history", [])
        last = hist[-20:]
        seam = np.mean([h.get("seam", 0.0) for h in last]) if last else float("nan")
        style = np.mean([h["style"] for h in last]) if last else float("nan")
        for name in ("texture.png", "texture_color_matched.png"):
            tex = load_image(run / name)[..., :3]
            row = [seam_difference(tex, scene.mesh, inset=i, **scene.sampling) for i in INSETS]
            tail = f"   {seam:9.2e}  {style:.4f}" if name == "texture.png" else ""
            print(f"{str(run / name):44s}" + "".join(f"{x:10.4f}" for x in row) + tail)
    print(f"({len(seam_edges(scene.mesh)[0])} seam edges)")
    return 0
