"""How much of a run's final quality does each scale reach after a share of its steps? (issue
"speed": time to quality; docs/PERFORMANCE.md "Time to quality")

    python benchmarks/time_to_quality.py --out out/ttq/base [--scene scenes/spot/spot.xml] \\
        [--style scenes/styles/starry_night.jpg] [--preset preview] [--seed 0] \\
        [--at 0.1 0.25 0.5] [--set iterations=100 --set lr=0.02 ...] [--eval-only]

1. One ``stylebrush run`` in this process, timed, that also keeps the texture after the given
   shares of each scale's steps (``OUT/snapshots/s<scale>_<step>.png`` with the wall seconds
   since the process started, ``OUT/snapshots.json``); ``--set KEY=VALUE`` are config overrides
   (the CLI's ``--key value``).
2. Each snapshot and the final texture evaluated on the held-out views (``stylebrush eval``'s
   metrics: ``OUT/snapshots/<name>/run.json``). A snapshot is the texture as it stood, not a
   shorter run: the learning rate had not decayed yet.

Prints a markdown table (scale, step, wall s, DT-guide alignment, SWD relu4_1 / relu5_1, texel
noise / structure / periodicity ratios) and writes it to ``OUT/time_to_quality.md``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

T_START = time.perf_counter()
ROOT = Path(__file__).resolve().parents[1]

COLUMNS = (("align_dt_mean_deg", "heldout", "align DT °", "{:.2f}"),
           ("swd_relu4_1", "heldout", "SWD r4_1", "{:.1f}"),
           ("swd_relu5_1", "heldout", "SWD r5_1", "{:.2f}"),
           ("noise_ratio", "texture", "noise ×", "{:.2f}"),
           ("structure_ratio", "texture", "structure ×", "{:.2f}"),
           ("periodicity_ratio", "texture", "periodicity ×", "{:.2f}"))


def snapshot_steps(iterations: int, shares: list[float]) -> list[int]:
    """The steps (1-based) after which a snapshot is kept: each share of ``iterations``."""
    return sorted({max(1, round(f * iterations)) for f in shares if 0 < f < 1})


def run(args: argparse.Namespace) -> None:
    from sb_mitsuba import cli, runs
    from sb_mitsuba.config import make_config
    from sb_mitsuba.scene.imageio import save_image

    overrides = dict(kv.split("=", 1) for kv in args.set)
    flags = [f for k, v in overrides.items() for f in (f"--{k.replace('_', '-')}", v)]
    cfg = make_config(args.preset)
    iterations = int(overrides.get("iterations", cfg.iterations))
    n_scales = int(overrides.get("scales", cfg.scales))
    keep = snapshot_steps(iterations, args.at)
    snaps = args.out / "snapshots"
    snaps.mkdir(parents=True, exist_ok=True)
    record: list[dict] = []
    counts: dict[int, int] = {}
    real_live = runs._live

    def live(out, every, finish, bars):
        def write(scale, texture, *more):
            counts[scale] = counts.get(scale, 0) + 1
            if counts[scale] in keep:
                wall = time.perf_counter() - T_START
                name = f"s{scale + 1}_{counts[scale]:04d}"
                save_image(snaps / f"{name}.png", finish(texture, *more))
                record.append({"name": name, "scale": scale + 1, "step": counts[scale],
                               "wall_s": round(wall, 2)})
        return 1, write

    runs._live = live
    try:
        code = cli.main(["run", args.scene, "--style", *args.style, "--preset", args.preset,
                         "--seed", str(args.seed), "--out", str(args.out / "run"), "--force",
                         "--live-every", "1", *flags])
    finally:
        runs._live = real_live
    if code:
        raise SystemExit(code)
    record.append({"name": "final", "scale": n_scales, "step": iterations,
                   "wall_s": round(time.perf_counter() - T_START, 2)})
    (args.out / "snapshots.json").write_text(json.dumps(record, indent=1) + "\n")


def evaluate(args: argparse.Namespace) -> list[dict]:
    from sb_mitsuba.evaluate.metrics import evaluate_run

    record = json.loads((args.out / "snapshots.json").read_text())
    rows = []
    for r in record:
        d = args.out / "snapshots" / r["name"]
        if not (d / "run.json").is_file() or "metrics" not in json.loads(
                (d / "run.json").read_text()):
            d.mkdir(parents=True, exist_ok=True)
            for f in ("run.json", "texture_color_matched.png"):
                shutil.copy(args.out / "run" / f, d / f)
            src = (args.out / "run" / "texture.png" if r["name"] == "final"
                   else args.out / "snapshots" / f"{r['name']}.png")
            shutil.copy(src, d / "texture.png")
            evaluate_run(d, train_views=0)  # held-out views only
        m = json.loads((d / "run.json").read_text())["metrics"]
        rows.append({**r, **{k: m[g].get(k) for k, g, _, _ in COLUMNS}})
    return rows


def table(rows: list[dict], header: str) -> str:
    lines = [header, "", "| scale | step | wall s | " + " | ".join(c[2] for c in COLUMNS) + " |",
             "| --- | ---: | ---: | " + " | ".join("---:" for _ in COLUMNS) + " |"]
    for r in rows:
        vals = [fmt.format(r[k]) if r.get(k) is not None else "–" for k, _, _, fmt in COLUMNS]
        lines.append(f"| {r['scale']} | {r['step']} | {r['wall_s']:.1f} | "
                     + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default="scenes/spot/spot.xml")
    p.add_argument("--style", nargs="+", default=["scenes/styles/starry_night.jpg"])
    p.add_argument("--preset", default="preview")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--at", type=float, nargs="*", default=[0.1, 0.25, 0.5],
                   help="shares of each scale's steps after which the texture is kept")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config override (repeatable)")
    p.add_argument("--eval-only", action="store_true", help="evaluate an earlier run's snapshots")
    args = p.parse_args()
    if not args.eval_only:
        run(args)
    rows = evaluate(args)
    header = (f"`python benchmarks/time_to_quality.py {' '.join(sys.argv[1:])}`")
    text = table(rows, header)
    (args.out / "time_to_quality.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
