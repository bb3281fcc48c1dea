"""``speed.py --step-blur``: seconds of the step blurs after Adam (``pyramid.StepBlur``) at a
scene's scales of a preset (``--preset``, default preview).

For each scene: the scale's texture shape (density-matched, as ``precompute`` makes it), the
plain σ blur alone (``footprint_blur = confident_views = 0``) and the defaults' blur (σ per texel
over its footprint, the confidence of rarely seen texels), median of 20 calls, and the levels of
the per-texel blur. Compare with the seconds per step of a run's progress bar.

    python benchmarks/speed.py --step-blur [scenes/spot/spot.xml ...] [--preset paper]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch


def median_seconds(fn, n: int = 20) -> float:
    fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def configure(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("scenes", nargs="*", default=["scenes/spot/spot.xml", "scenes/bob/bob.xml"],
                    help="scene files (default: scenes/spot/spot.xml scenes/bob/bob.xml)")
    ap.add_argument("--preset", default="preview", help="the preset whose scales are timed")


def run(a: argparse.Namespace) -> int:
    from sb_mitsuba.config import make_config, scale_factors
    from sb_mitsuba.optim.precompute import rare_texel_blurs
    from sb_mitsuba.optim.pyramid import StepBlur
    from sb_mitsuba.render.footprint import density_matched_shape, scale_sizes
    from sb_mitsuba.render.fragments import render_fragments, texel_counts
    from sb_mitsuba.render.variant import choose_variant
    from sb_mitsuba.scene.scene import load_scene
    from sb_mitsuba.scene.views import make_views

    choose_variant("llvm_ad_rgb")
    cfg = make_config(a.preset)
    sigma = 0.5  # about what auto step_sigma gives (0.31-0.9 for the bundled paintings)
    for path in a.scenes:
        scene = load_scene(path)
        full = make_views(scene.mesh.vertices, cfg.n_views, cfg.render_size)
        for s, f in enumerate(scale_factors(cfg.scales)):
            res, shape = scale_sizes(full.resolution, scene.texture.shape[:2], f, cfg.texture_size)
            frags = render_fragments(scene.mesh, full.with_resolution(res))
            if cfg.texel_density:  # as prepare does
                shape = density_matched_shape(shape, frags)
            counts = texel_counts(frags, None, shape, scene.sampling)
            used = counts > 0
            conf, mask, smap, _ = rare_texel_blurs(cfg, scene.mesh, frags, counts, shape,
                                                   sigma)
            plain = StepBlur.plan(sigma, used, "cpu")
            full_blur = StepBlur.plan(sigma, used, "cpu", step_mask=mask, sigma_map=smap,
                                      confidence=conf)
            tex = torch.rand(*shape, 3)
            before = tex.clone()
            t_plain = median_seconds(lambda b=plain, t=tex, o=before: b(t.clone(), o))
            t_full = median_seconds(lambda b=full_blur, t=tex, o=before: b(t.clone(), o))
            levels = ", ".join(f"{v:.2f}" for v in full_blur.sigma.levels)
            print(f"{Path(path).stem} scale {s + 1}: texture {shape[0]}x{shape[1]}, "
                  f"plain blur {t_plain * 1e3:.1f} ms, defaults {t_full * 1e3:.1f} ms "
                  f"(levels {levels} texels)")
    return 0
