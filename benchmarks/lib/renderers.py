"""``speed.py --renderers``: fragment lookup vs Mitsuba's differentiable render in the loop.

Runs the same stylization (same seed, views, iterations) with ``renderer=fragments`` and
``renderer=mitsuba`` and prints, side by side: seconds per optimization step (render +
backward only, and whole step), and the quality of the result measured on held-out views
(sb_mitsuba.evaluate.metrics.evaluate_run: direction-alignment error, undirected NNFM and Gram style
distances, content distance).

    .venv/bin/python benchmarks/speed.py --renderers [--preset preview] [--iterations 100]
    .venv/bin/python benchmarks/speed.py --renderers --scene scenes/bob/bob.xml --timing-only

The render timings use the scene's own texture at the resolution the preset optimizes
(``texture_size``), as the optimization loop does.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

import numpy as np
import torch

from sb_mitsuba.render.variant import choose_variant


def time_render(renderer_kind: str, scene, tex: np.ndarray, res: int, spp: int,
                n: int = 20) -> float:
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.render.render import TextureRenderer, render_from_fragments
    from sb_mitsuba.scene.views import make_views

    views = make_views(scene.mesh.vertices, 16, res)
    r = TextureRenderer(scene.mesh, views, tex)
    frags = render_fragments(scene.mesh, views, renderer=r)
    t = torch.tensor(tex, requires_grad=True)
    w = torch.rand(res, res, 3)
    ts = []
    for i in range(n):
        t0 = time.perf_counter()
        if renderer_kind == "mitsuba":
            img, _ = r.render_mitsuba(t, i % 16, spp=spp, seed=i)
        else:
            img = render_from_fragments(t, frags.uv(i % 16), frags.mask(i % 16))
        (img * w).sum().backward()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts[2:]))


def configure(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--preset", default="preview")
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--style", default="scenes/styles/starry_night.jpg")
    ap.add_argument("--scene", default="scenes/spot/spot.xml")
    ap.add_argument("--timing-only", action="store_true",
                    help="only the render + backward timings, no stylization runs")


def run(a: argparse.Namespace) -> None:
    variant = choose_variant()
    from sb_mitsuba import cli
    from sb_mitsuba.config import make_config
    from sb_mitsuba.evaluate.metrics import evaluate_run
    from sb_mitsuba.scene.scene import load_scene

    scene = load_scene(a.scene)
    cfg0 = make_config(a.preset, iterations=a.iterations)
    res = cfg0.render_size or 512
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, variant {variant}, "
          f"preset {a.preset}, {a.iterations} iterations/scale")
    from sb_mitsuba.render.footprint import scale_sizes
    from sb_mitsuba.scene.imageio import resize_image

    shape = scale_sizes(res, scene.texture.shape[:2], 1.0, cfg0.texture_size)[1]
    tex = resize_image(scene.texture, shape)
    tex = np.asarray(tex, np.float32)
    print(f"texture {a.scene}: {tex.shape[1]}x{tex.shape[0]} (preset {a.preset})")
    for kind in ("fragments", "mitsuba"):
        s = time_render(kind, scene, tex, res, cfg0.spp)
        label = f"{kind}, spp {cfg0.spp}" if kind == "mitsuba" else kind
        print(f"render+backward at {res}² ({label}): {1000 * s:.1f} ms")
    if a.timing_only:
        return
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("fragments", "mitsuba"):
            out = os.path.join(tmp, kind)
            rc = cli.main(["run", a.scene, "--style", a.style, "--preset", a.preset,
                           "--iterations", str(a.iterations), "--renderer", kind,
                           "--out", out, "--no-previews", "--cache", os.path.join(tmp, "c")])
            if rc != 0:
                raise SystemExit(f"run with renderer={kind} failed ({rc})")
            m = evaluate_run(out)["heldout"]
            secs = json.loads(open(os.path.join(out, "run.json")).read())["seconds"]
            steps = sum(v for k, v in secs.items() if k.startswith("scale"))
            rows.append((kind, steps / (a.iterations * cfg0.scales), m))
    print(f"{'renderer':>10} {'s/step':>8} {'align mean':>11} {'align med':>10} "
          f"{'NNFM':>7} {'Gram':>7} {'content':>8}   (held-out views)")
    for kind, sps, m in rows:
        print(f"{kind:>10} {sps:8.3f} {m['align_mean_deg']:10.1f}° {m['align_median_deg']:9.1f}° "
              f"{m['nnfm']:7.4f} {m['gram']:7.4f} {m['content']:8.4f}")
