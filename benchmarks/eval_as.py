"""Evaluate finished runs on another preset's held-out views and paintings, like for like
(docs/notes/2026-12-24-detail-preset.md).

    python benchmarks/eval_as.py RUN_DIR ... --out OUT [--preset preview] [--painting P.png]

``stylebrush eval`` measures a run with its own views and references: a ``detail`` run's
held-out views are 608² and its painting 912 px, a ``preview`` run's 256² and 384 px, so their
figures do not compare. Each RUN_DIR is copied to ``OUT/<its name>`` with the preset's
``render_size``, ``style_size`` and ``style_upscale`` in the copy's run.json config (config.toml
written from it), and the copy is evaluated (its run.json gets the metrics; the run itself is
left as it was). Prints one markdown row per run: held-out DT-guide alignment, SWD relu4_1 /
relu5_1, texel noise / structure / periodicity ÷ the painting's, and SWD relu4_1 of the close-up
groups (2×, 3×, 4×, texel 1:1) against the painting magnified as much. ``--painting`` measures
every run against that one painting instead of its own style (runs made from one painting at two
resolutions, against the larger).
"""

from __future__ import annotations

import argparse
import copy
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
#: The fields that set the held-out views and the painting references.
KEYS = ("render_size", "style_size", "style_upscale")
GROUPS = ("close-up 2x", "close-up 3x", "close-up 4x", "texel 1:1")


def as_preset(info: dict, preset: dict) -> tuple[dict, str]:
    """A run's run.json ``info`` with the :data:`KEYS` of ``preset`` (a full config as a dict)
    in place of the run's own, every other field kept, and that config's config.toml text."""
    from sb_mitsuba.config import Config

    info = copy.deepcopy(info)
    info["config"].update({k: preset[k] for k in KEYS})
    return info, Config(**info["config"]).validate().to_toml()


def with_painting(info: dict, painting: str) -> dict:
    """A one-style run's run.json ``info`` with ``painting`` (a path) as its style image, the
    style every metric compares with; every other field kept."""
    info = copy.deepcopy(info)
    inv = info.setdefault("invocation", {})
    if len(inv.get("style") or info.get("styles") or []) != 1:
        raise SystemExit("--painting: expected runs made with one style")
    inv["style"] = [painting]
    info["styles"] = [painting]
    return info


def row(name: str, metrics: dict) -> str:
    """The markdown row of one evaluated run's metrics (run.json's ``metrics``)."""
    h, t = metrics["heldout"], metrics["texture"]
    g = {x["name"]: x["metrics"] for x in metrics["groups"]}
    close = " / ".join(f"{g[k].get('swd_relu4_1_mag', float('nan')):.1f}" for k in GROUPS)
    return (f"| {name} | {h['align_dt_mean_deg']:.2f} | {h['swd_relu4_1']:.1f} | "
            f"{h['swd_relu5_1']:.2f} | {t['noise_ratio']:.2f} | {t['structure_ratio']:.2f} | "
            f"{t['periodicity_ratio']:.2f} | {close} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--preset", default="preview")
    ap.add_argument("--painting", type=Path,
                    help="compare every run with this painting, not its own style")
    args = ap.parse_args(argv)
    from dataclasses import asdict

    from sb_mitsuba.config import make_config
    from sb_mitsuba.evaluate.metrics import evaluate_run

    preset = asdict(make_config(args.preset))
    print(f"| run (as {args.preset}) | align DT ° | SWD r4_1 | SWD r5_1 | noise × | "
          f"structure × | periodicity × | close-up 2× / 3× / 4× / texel 1:1 SWD r4_1 |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for run in args.runs:
        dst = args.out / run.name
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(run, dst)
        info, toml = as_preset(json.loads((dst / "run.json").read_text()), preset)
        if args.painting:
            info = with_painting(info, str(args.painting.resolve()))
        (dst / "run.json").write_text(json.dumps(info, indent=1))
        (dst / "config.toml").write_text(toml)
        print(row(run.name, evaluate_run(dst)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
