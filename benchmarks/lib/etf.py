"""``bench_precompute.py --part etf``: timings of the edge tangent flow and of the screen-space
contour fields (also the guides that ``--part contours`` times: :func:`spot_views`,
:func:`synthetic_views`).

    .venv/bin/python benchmarks/bench_precompute.py --part etf [--views 250] [--size 512] \
        [--synthetic] [--direct]

1. ETF of ``scenes/styles/starry_night.jpg`` (grey, reflect-padded to 512²) at radius 10 and 10
   iterations (paper §3.1), default (FFT) method; ``--direct`` also times the literal per-offset sum
   (2 iterations, extrapolated to 10).
2. ``contour_fields`` of 250 views at 512² (radius 5, 5 iterations, paper §3.2). The views are the
   guidance texture of ``scenes/spot`` sampled with ``sb_mitsuba.render.fragments.render_fragments``
   (Mitsuba, CPU); when that is not available, or with ``--synthetic``, synthetic guides (lines in
   a disk) are used instead, and the printout says so.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np
import torch

from sb_mitsuba.flow.etf import edge_tangent_flow
from sb_mitsuba.guidance.guidance import contour_fields

ROOT = Path(__file__).resolve().parents[2]


def style_gray(size: int) -> np.ndarray:
    from skimage.color import rgb2gray
    from skimage.io import imread

    img = rgb2gray(imread(ROOT / "scenes/styles/starry_night.jpg")[..., :3]).astype(np.float32)
    h, w = img.shape
    if max(h, w) > size:
        from skimage.transform import resize

        scale = size / max(h, w)
        img = resize(img, (round(h * scale), round(w * scale)), anti_aliasing=True)
        h, w = img.shape
    ph, pw = size - h, size - w
    return np.pad(img, ((ph // 2, ph - ph // 2), (pw // 2, pw - pw // 2)), mode="reflect")


def timed(fn, repeat: int = 3) -> float:
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def synthetic_views(n: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """n guides: lines at varying angles and spacings inside a centred disk, background black."""
    r, c = np.mgrid[0:size, 0:size].astype(np.float32)
    mask = np.hypot(r - size / 2, c - size / 2) < 0.42 * size
    guides = np.empty((n, size, size), np.float32)
    for i in range(n):
        th = math.pi * i / n
        period = 20.0 + 10.0 * (i % 3)
        d = -math.sin(th) * c + math.cos(th) * r + 0.02 * (r - size / 2) ** 2 / (1 + i % 4)
        g = (np.abs(d - period * np.round(d / period)) >= 1.5).astype(np.float32)
        guides[i] = np.where(mask, g, 0.0)
    return guides, np.broadcast_to(mask, guides.shape).copy()


def spot_views(n: int, size: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Guides of scenes/spot seen through n Fibonacci views at ``size``² (0: 512², or 1024² for an
    elongated object), their masks and the seconds the fragments took; raises if fragments are
    unusable."""
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1")
    from sb_mitsuba.guidance.guidance import rendered_guides
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.render.variant import choose_variant
    from sb_mitsuba.scene.scene import load_scene
    from sb_mitsuba.scene.views import make_views

    choose_variant("llvm_ad_rgb")
    scene = load_scene(ROOT / "scenes/spot/spot.xml")
    if scene.guide is None:
        raise RuntimeError("scenes/spot/spot.xml declares no guidance texture")
    views = make_views(scene.mesh.vertices, n=n, resolution=size)
    t = time.perf_counter()
    frag = render_fragments(scene.mesh, views)
    t_render = time.perf_counter() - t
    guides, masks = rendered_guides(scene.guide, frag)
    return guides.numpy(), masks.numpy(), t_render


def configure(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--views", type=int, default=250)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--synthetic", action="store_true", help="skip the Mitsuba fragments")
    ap.add_argument("--direct", action="store_true", help="also time the literal per-offset sum")


def run(args: argparse.Namespace) -> None:
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
          f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")

    img = torch.from_numpy(style_gray(args.size))
    edge_tangent_flow(img[:64, :64], 10, 1)  # warm-up
    t = timed(lambda: edge_tangent_flow(img, radius=10, iterations=10))
    print(f"ETF starry_night {args.size}² r=10 it=10 (fft, default): {t:.3f} s (best of 3)")
    if args.direct:
        t2 = timed(lambda: edge_tangent_flow(img, radius=10, iterations=2, method="direct"), 1)
        print(f"ETF starry_night {args.size}² r=10 it=2 (direct): {t2:.3f} s "
              f"→ ≈{5 * t2:.1f} s for 10 iterations")

    source = "synthetic (lines in a centred disk)"
    if not args.synthetic:
        try:
            guides, masks, t_render = spot_views(args.views, args.size)
            source = f"scenes/spot guidance via render_fragments (rendering took {t_render:.1f} s)"
        except Exception as e:  # noqa: BLE001 - any failure falls back to synthetic views
            print(f"render_fragments unavailable ({type(e).__name__}: {e}); using synthetic views")
            guides, masks = synthetic_views(args.views, args.size)
    else:
        guides, masks = synthetic_views(args.views, args.size)
    t = time.perf_counter()
    _, sets = contour_fields(guides, masks, radius=5, iterations=5, tau_deg=5.0, batch=16)
    t = time.perf_counter() - t
    empty = int((sets.flatten(1) < 0).all(dim=1).sum())
    print(f"contour_fields {len(guides)} views {args.size}² r=5 it=5 [{source}]: {t:.2f} s "
          f"({1000 * t / len(guides):.0f} ms/view; {empty} views without contours)")
