"""Where is a result smoother or noisier than the painting? Texel noise per texel density, each
density against the painting magnified as much (docs/notes/2026-12-24-density-quantile.md).

``stylebrush eval`` compares every chart texel with the painting at one magnification, the
median texels per rendered pixel side. On a mesh whose charts are drawn at several densities
(bob: the head's large chart) that mixes texels the views see closely with texels they see
only from afar. This splits the chart texels by the texels per pixel side at which their best
training view resolves them (``footprint.best_footprint``, over the run's training views), in
bins √2 apart, and prints per bin: its share of the chart, its texel noise, the noise of the
painting (as the loss sees it, ``style_size``) magnified by the bin's median density, and their
ratio; then the share-weighted noise over the share-weighted reference.

    python benchmarks/noise_by_density.py RUN_DIR [RUN_DIR ...] [--views 64]

Run time: seconds per run, once its training views' fragments are cached (a run made them).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

#: Bin edges, texels per pixel side: √2 apart.
EDGES = [0.0, *(2.0 ** (k / 2) for k in range(1, 10)), np.inf]
#: Bins with a smaller share of the chart texels than this are left out.
MIN_SHARE = 0.005


def report(run: Path, n_views: int) -> None:
    from sb_mitsuba.cache import default_cache_dir
    from sb_mitsuba.config import Config
    from sb_mitsuba.evaluate.metrics import run_scene, run_styles
    from sb_mitsuba.evaluate.texture_metrics import (
        chart_mask,
        magnified_style,
        reference_mask,
        style_as_seen,
        texel_noise,
        texels_per_pixel,
    )
    from sb_mitsuba.render.footprint import best_footprint
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.render.variant import choose_variant
    from sb_mitsuba.scene.imageio import load_image
    from sb_mitsuba.scene.views import make_views

    choose_variant()
    info = json.loads((run / "run.json").read_text())
    inv, cfg = info["invocation"], Config(**info["config"])
    scene = run_scene(run, info)
    tex = load_image(run / "texture.png")
    shape = tex.shape[:2]
    views = make_views(scene.mesh.vertices, cfg.n_views, cfg.render_size)
    pick = np.unique(np.linspace(0, len(views) - 1, min(n_views, len(views))).round().astype(int))
    frags = render_fragments(scene.mesh, views.subset(pick),
                             cache_dir=Path(inv.get("cache") or default_cache_dir()))
    chart = chart_mask(scene.mesh, shape)
    best = best_footprint(frags, shape)
    seen = style_as_seen(run_styles(run, info)[0].image, cfg.style_size,
                         cfg.style_upscale)
    m = texels_per_pixel(frags, shape)
    ref = magnified_style(seen, m)
    whole = texel_noise(tex, chart) / texel_noise(ref, reference_mask(ref.shape[:2]))
    print(f"\n{run}: {shape[1]}x{shape[0]} texels, median {m:.2f} texels per pixel side, "
          f"noise {whole:.2f}x the painting at that magnification")
    print("| best view's texels per pixel side | share | noise | painting's | ratio |")
    print("| --- | ---: | ---: | ---: | ---: |")
    num = den = 0.0
    for lo, hi in zip(EDGES[:-1], EDGES[1:], strict=True):
        b = chart & (best >= lo) & (best < hi)
        share = float(b.sum() / chart.sum())
        if share < MIN_SHARE:
            continue
        mb = float(np.median(best[b]))
        r = magnified_style(seen, mb)
        nb, rb = texel_noise(tex, b), texel_noise(r, reference_mask(r.shape[:2]))
        num, den = num + share * nb, den + share * rb
        print(f"| {lo:.2f}–{hi:.2f} (median {mb:.2f}) | {share:.1%} | {nb:.4f} | {rb:.4f} | "
              f"{nb / rb:.2f} |")
    print(f"share-weighted noise ÷ share-weighted painting's: {num / den:.2f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", type=Path, nargs="+", help="finished run folders")
    p.add_argument("--views", type=int, default=64, help="training views to measure (evenly "
                   "spread; default 64)")
    args = p.parse_args()
    for run in args.runs:
        report(run, args.views)


if __name__ == "__main__":
    main()
