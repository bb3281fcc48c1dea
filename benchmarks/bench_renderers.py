"""Fragment lookup vs Mitsuba's differentiable render in the optimization loop.

Runs the same stylization (same seed, views, iterations) with ``renderer=fragments`` and
``renderer=mitsuba`` and prints, side by side: seconds per optimization step (render +
backward only, and whole step), and the quality of the result measured on held-out views
rendered by Mitsuba with 16 jittered samples per pixel (antialiased): undirected NNFM style
distance and direction-alignment error (sb_mitsuba.metrics).

    .venv/bin/python benchmarks/bench_renderers.py [--preset preview] [--iterations 100]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time

import numpy as np
import torch

from sb_mitsuba.variant import choose_variant


def time_render(renderer_kind: str, scene, tex: np.ndarray, res: int, spp: int,
                n: int = 20) -> float:
    from sb_mitsuba.fragments import render_fragments
    from sb_mitsuba.render import TextureRenderer, render_from_fragments
    from sb_mitsuba.views import make_views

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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="preview")
    ap.add_argument("--iterations", type=int, default=100)
    ap.add_argument("--style", default="scenes/styles/starry_night.jpg")
    ap.add_argument("--scene", default="scenes/spot/spot.xml")
    a = ap.parse_args()
    variant = choose_variant()
    from sb_mitsuba.config import make_config
    from sb_mitsuba.imageio import load_image
    from sb_mitsuba.optimize import Style, stylize
    from sb_mitsuba.scene import load_scene

    scene = load_scene(a.scene)
    style = Style(load_image(a.style))
    cfg0 = make_config(a.preset, iterations=a.iterations)
    res = cfg0.render_size or 512
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, variant {variant}, "
          f"preset {a.preset}, {a.iterations} iterations/scale")
    tex = load_image("scenes/spot/spot_texture.png")
    for kind in ("fragments", "mitsuba"):
        s = time_render(kind, scene, tex, res, cfg0.spp)
        label = f"{kind}, spp {cfg0.spp}" if kind == "mitsuba" else kind
        print(f"render+backward at {res}² ({label}): {1000 * s:.1f} ms")
    rows = []
    with tempfile.TemporaryDirectory() as cache:
        for kind in ("fragments", "mitsuba"):
            cfg = cfg0.replace(renderer=kind)
            t0 = time.perf_counter()
            res_ = stylize(scene, [style], cfg, cache_dir=cache)
            steps = sum(v for k, v in res_.timings.items() if k.startswith("scale"))
            n_steps = len(res_.history)
            q = {}
            try:
                from sb_mitsuba.metrics import evaluate_texture

                q = evaluate_texture(scene, res_.texture, [style.image], cfg, antialiased=True)
            except ImportError:
                pass
            rows.append((kind, steps / max(1, n_steps), time.perf_counter() - t0, q))
    print(f"{'renderer':>10} {'s/step':>8} {'total s':>8}  quality on held-out views")
    for kind, sps, tot, q in rows:
        qs = ", ".join(f"{k} {v:.3f}" for k, v in q.items() if isinstance(v, float))
        print(f"{kind:>10} {sps:8.3f} {tot:8.1f}  {qs or 'n/a (metrics missing)'}")


if __name__ == "__main__":
    main()
