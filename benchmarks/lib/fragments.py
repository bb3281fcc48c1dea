"""``bench_precompute.py --part fragments``: fragments for the paper's 250 views of scenes/spot
at 512²: seconds and cache size.

    .venv/bin/python benchmarks/bench_precompute.py --part fragments [--views 250] [--res 512]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

from sb_mitsuba.render.variant import choose_variant


def configure(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--views", type=int, default=250)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--scene", default="scenes/spot/spot.xml")


def run(a: argparse.Namespace) -> None:
    variant = choose_variant()
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.scene import load_scene
    from sb_mitsuba.scene.views import make_views

    scene = load_scene(a.scene)
    views = make_views(scene.mesh.vertices, a.views, a.res)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        frags = render_fragments(scene.mesh, views, cache_dir=d)
        t_render = time.perf_counter() - t0
        files = list(Path(d).glob("fragments-*.npz"))
        size = sum(f.stat().st_size for f in files)
        t0 = time.perf_counter()
        render_fragments(scene.mesh, views, cache_dir=d)
        t_load = time.perf_counter() - t0
        t0 = time.perf_counter()
        used = frags.used_texels(1024, 1024)
        t_used = time.perf_counter() - t0
    print(f"machine: {platform.machine()} {platform.processor() or ''}, "
          f"{__import__('os').cpu_count()} CPUs, variant {variant}")
    print(f"fragments, {a.views} views at {a.res}² of {a.scene}:")
    print(f"  render           {t_render:7.2f} s  ({1000 * t_render / a.views:.1f} ms/view)")
    print(f"  load from cache  {t_load:7.2f} s")
    print(f"  in memory        {frags.nbytes / 2**20:7.1f} MiB (uint16 UV + bit mask)")
    print(f"  cache file       {size / 2**20:7.1f} MiB")
    print(f"  used texels      {t_used:7.2f} s  ({used.mean():.1%} of a 1024² texture)")
