"""``speed.py --phases``: per-phase seconds of the `preview` and `paper` presets on this machine.

Runs the full precomputation of each preset for real and ``--steps`` optimization steps per
scale, then extrapolates the optimization to the preset's iteration count (steps are
independent draws of one view, so their cost is steady; the first step of each scale, which
warms caches, is excluded). Prints a table to paste into docs/PERFORMANCE.md.

    .venv/bin/python benchmarks/speed.py --phases [--presets preview paper] [--steps 12]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

import numpy as np

from sb_mitsuba.render.variant import choose_variant


def configure(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--presets", nargs="+", default=["preview", "paper"])
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--scene", default="scenes/spot/spot.xml")
    ap.add_argument("--style", default="scenes/styles/starry_night.jpg")


def run(a: argparse.Namespace) -> None:
    variant = choose_variant()
    import torch

    from sb_mitsuba import Event, Style, stylize
    from sb_mitsuba.config import make_config
    from sb_mitsuba.scene.imageio import load_image
    from sb_mitsuba.scene.scene import load_scene

    scene = load_scene(a.scene)
    style = Style(load_image(a.style))
    print(f"machine: {platform.machine()} {platform.processor()}, {os.cpu_count()} CPUs, "
          f"torch threads {torch.get_num_threads()}, variant {variant}")
    for preset in a.presets:
        full = make_config(preset)
        cfg = full.replace(iterations=a.steps, checkpoint_every=10**6)
        stamps: dict[str, list[float]] = {}

        def cb(ev: Event, stamps=stamps) -> None:
            if ev.loss is not None:
                stamps.setdefault(ev.phase, []).append(time.perf_counter())

        with tempfile.TemporaryDirectory() as cache:
            t0 = time.perf_counter()
            res = stylize(scene, [style], cfg, callback=cb, cache_dir=cache)
            wall = time.perf_counter() - t0
        pre = {k: v for k, v in res.timings.items()
               if not k.startswith("scale") and k != "precompute"}
        print(f"\n## preset {preset} (views {full.n_views}, render {full.render_size or 'auto'}, "
              f"texture {full.texture_size}, {full.iterations} iterations x {full.scales} scales)")
        print(f"{'phase':>18} {'seconds':>9}")
        for k, v in pre.items():
            print(f"{k:>18} {v:9.2f}")
        print(f"{'precompute total':>18} {res.timings['precompute']:9.2f}")
        total = res.timings["precompute"]
        for phase, ts in stamps.items():
            step = float(np.median(np.diff(ts))) if len(ts) > 2 else float("nan")
            est = step * full.iterations
            total += est
            print(f"{phase:>18} {step:9.3f} s/step -> {est:8.1f} s for {full.iterations} steps")
        print(f"{'estimated total':>18} {total:9.1f} s ({total / 60:.1f} min); measured wall "
              f"{wall:.1f} s for {a.steps} steps/scale")
