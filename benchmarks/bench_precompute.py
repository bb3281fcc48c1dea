"""How long does the precomputation take: style dictionary, contour fields, ETF, fragments?

Answers it for docs/PERFORMANCE.md (issue 13 item 4; the precomputation figures: "Fragments",
"Edge tangent flow", the dictionary and contour timings per preset). Prints to stdout, writes
nothing. ``--part`` picks one part; without it, the dictionary and the contours (as before):

    .venv/bin/python benchmarks/bench_precompute.py [--presets paper preview] [--views 16]
        [--no-bf16] [--synthetic] [--part dictionary|contours]
    .venv/bin/python benchmarks/bench_precompute.py --part etf [--views 250] [--size 512]
        [--synthetic] [--direct]
    .venv/bin/python benchmarks/bench_precompute.py --part fragments [--views 250] [--res 512]
        [--scene scenes/spot/spot.xml]

``dictionary``: ``dictionary.build_dictionary`` of ``scenes/styles/starry_night.jpg`` at every
scale of each preset (the style as ``style.prepare_style`` resizes it; τ, ETF radius and
iterations of the preset), with the float32 VGG backbone and with the bfloat16 one
(``features.get_extractor(..., dtype=torch.bfloat16)``), and their ratio.

``contours``: ``guidance.contour_fields`` per view at each preset's render size (the preset's
contour ETF radius and iterations): ``--views`` views of ``scenes/spot``'s guidance texture
through ``fragments.render_fragments`` (rendering not timed), or synthetic guides with
``--synthetic`` or when Mitsuba is unavailable (the printout says which). The time for the
preset's ``n_views`` is extrapolated from the per-view figure.

``etf`` (``benchmarks/lib/etf.py``): the ETF of the painting at r = 10, 10 iterations, and
``contour_fields`` of 250 views at 512² (paper §3.1, §3.2). ``fragments``
(``benchmarks/lib/fragments.py``): fragments of 250 views at 512²: seconds, memory and cache
size. Their options: ``--part etf --help``, ``--part fragments --help``.

Nothing is cached: every build is cold. Run it on a quiet machine; on a shared one compare
only figures from the same run. Run time on the 2-core CPU: a few minutes per part and preset.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "benchmarks")]

from lib import pop_option, run_mode  # noqa: E402
from lib.etf import spot_views, synthetic_views  # noqa: E402

from sb_mitsuba.config import make_config, scale_factors  # noqa: E402
from sb_mitsuba.guidance.guidance import contour_fields  # noqa: E402
from sb_mitsuba.scene.imageio import load_image  # noqa: E402
from sb_mitsuba.style.dictionary import build_dictionary  # noqa: E402
from sb_mitsuba.style.features import get_extractor  # noqa: E402
from sb_mitsuba.style.style import Style, prepare_style  # noqa: E402

STYLE = ROOT / "scenes/styles/starry_night.jpg"
#: The parts: ``dictionary`` and ``contours`` are this file's; the others' bodies are in lib/.
PARTS = ("dictionary", "contours", "etf", "fragments")


def time_dictionary(img, cfg, dtype) -> tuple[float, int, float]:
    """(seconds, features, MiB) of one cold build."""
    ex = get_extractor("cpu", cfg.feature_downsample, dtype=dtype)
    t = time.perf_counter()
    d = build_dictionary(img, tau=cfg.tau, etf_radius=cfg.style_etf_radius,
                         etf_iterations=cfg.style_etf_iterations, extractor=ex)
    return time.perf_counter() - t, int(d.features.shape[0]), d.nbytes / 2**20


def bench_dictionaries(preset: str, bf16: bool) -> None:
    cfg = make_config(preset)
    _, scaled = prepare_style(Style(load_image(STYLE), name="starry_night"), cfg)
    total = {torch.float32: 0.0, torch.bfloat16: 0.0}
    for f, (img, _) in zip(scale_factors(cfg.scales), scaled, strict=True):
        h, w = img.shape[:2]
        line = f"  dictionary {preset} scale {f:g} ({w}x{h}, tau {cfg.tau:g}):"
        t32, n, mib = time_dictionary(img, cfg, torch.float32)
        total[torch.float32] += t32
        line += f" fp32 {t32:.2f} s ({n} features, {mib:.0f} MiB)"
        if bf16:
            t16, _, _ = time_dictionary(img, cfg, torch.bfloat16)
            total[torch.bfloat16] += t16
            line += f"; bf16 backbone {t16:.2f} s (fp32/bf16 {t32 / t16:.2f}x)"
        print(line, flush=True)
    line = f"  dictionary {preset} all scales: fp32 {total[torch.float32]:.2f} s"
    if bf16:
        line += f"; bf16 backbone {total[torch.bfloat16]:.2f} s"
    print(line, flush=True)


def bench_contours(preset: str, n: int, synthetic: bool) -> None:
    cfg = make_config(preset)
    size = cfg.render_size or 512
    source = "synthetic (lines in a centred disk)"
    guides = masks = None
    if not synthetic:
        try:
            guides, masks, _ = spot_views(n, cfg.render_size)
            size = guides.shape[-1]
            source = "scenes/spot guidance"
        except Exception as e:  # noqa: BLE001 - any failure falls back to synthetic views
            print(f"  render_fragments unavailable ({type(e).__name__}: {e}); synthetic views")
    if guides is None:
        guides, masks = synthetic_views(n, size)
    contour_fields(guides[:1], masks[:1], radius=cfg.contour_etf_radius,
                   iterations=cfg.contour_etf_iterations, tau_deg=cfg.tau)  # warm-up
    t = time.perf_counter()
    contour_fields(guides, masks, radius=cfg.contour_etf_radius,
                   iterations=cfg.contour_etf_iterations, tau_deg=cfg.tau)
    per = (time.perf_counter() - t) / len(guides)
    print(f"  contours {preset} {size}² r={cfg.contour_etf_radius} "
          f"it={cfg.contour_etf_iterations} [{source}, {len(guides)} views]: "
          f"{1000 * per:.0f} ms/view → {per * cfg.n_views:.1f} s for {cfg.n_views} views "
          "(finest scale)", flush=True)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    part, rest = pop_option(argv, "--part")
    if part in ("etf", "fragments"):
        return run_mode(importlib.import_module(f"lib.{part}"), rest,
                        prog=f"bench_precompute.py --part {part}")
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", choices=PARTS, default=None,
                    help="one part only (default: dictionary and contours); etf and fragments "
                         "take their own options: --part etf --help")
    ap.add_argument("--presets", nargs="+", default=["paper", "preview"])
    ap.add_argument("--views", type=int, default=16, help="views timed per preset")
    ap.add_argument("--no-bf16", action="store_true", help="skip the bfloat16 backbone")
    ap.add_argument("--synthetic", action="store_true", help="synthetic guides, no Mitsuba")
    args = ap.parse_args(argv)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}")
    for dtype in (torch.float32, torch.bfloat16):  # load the backbones before any timing
        get_extractor("cpu", 4, dtype=dtype)(torch.zeros(1, 3, 16, 16))
    for preset in args.presets:
        print(f"{preset}:")
        if args.part in (None, "dictionary"):
            bench_dictionaries(preset, not args.no_bf16)
        if args.part in (None, "contours"):
            bench_contours(preset, args.views, args.synthetic)
    return 0


if __name__ == "__main__":
    sys.exit(main())
