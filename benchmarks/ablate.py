"""Which change costs what: one stylebrush run per variant (the defaults with one or more
``stylebrush run`` flags changed), each evaluated by ``stylebrush eval`` on the suite's 16
held-out views, then one markdown table of the suite's metrics (``then_and_now.METRICS``)::

    python benchmarks/ablate.py --scene scenes/spot/spot.xml \\
        --style scenes/styles/starry_night.jpg \\
        --base out/suite/spot-starry_night-stylebrush-s0 --out out/ablate \\
        "no orient=--orient-weight 0" "no footprint blur=--footprint-blur 0" \\
        "no step blur=--step-sigma 0" "no density match=--no-texel-density" \\
        "no confidence=--confident-views 0"

Each variant is ``NAME=FLAGS``; a run already evaluated under ``OUT/NAME`` is reused. ``--base``
adds an evaluated run (the defaults, same seed) as the first row; the other rows give their
difference to it. (docs/DESIGN.md "Then and now": where the 43 SWD relu4_1 points that the
speckle does not explain come from.)
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from then_and_now import METRICS, metrics  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def evaluated(run: Path) -> bool:
    try:
        return bool(json.loads((run / "run.json").read_text()).get("metrics"))
    except (OSError, ValueError):
        return False


def run_variant(a: argparse.Namespace, name: str, flags: str) -> Path:
    d = a.out / name.replace(" ", "_")
    if evaluated(d):
        return d
    py = sys.executable
    cmd = [py, "-m", "sb_mitsuba.cli", "run", a.scene, "--style", a.style, "--preset", a.preset,
           "--method", "stylebrush", "--seed", str(a.seed), "--out", str(d), "--force",
           "--no-previews", "--cache", a.cache, *shlex.split(flags)]
    for what, c in (("run", cmd), ("eval", [py, "-m", "sb_mitsuba.cli", "eval", str(d),
                                             "--views", "16", "--train-views", "0"])):
        print(f"{name}: {what} …", flush=True)
        with open(a.out / f"{d.name}.{what}.log", "w") as log:
            rc = subprocess.call(c, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT,
                                 env=dict(os.environ, PYTHONPATH=str(ROOT)))
        if rc != 0:
            raise SystemExit(f"error: {name}: `{shlex.join(c)}` failed ({rc}); "
                             f"see {a.out / f'{d.name}.{what}.log'}")
    return d


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("variants", nargs="+", help='NAME=FLAGS, e.g. "no orient=--orient-weight 0"')
    p.add_argument("--scene", required=True)
    p.add_argument("--style", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--preset", default="preview")
    p.add_argument("--base", type=Path, help="an evaluated run with the defaults (same seed)")
    p.add_argument("--out", type=Path, default=Path("out/ablate"))
    p.add_argument("--cache", default=".cache/sb_mitsuba")
    a = p.parse_args(argv)
    bad = [v for v in a.variants if "=" not in v]
    if bad:
        raise SystemExit(f"error: a variant is NAME=FLAGS, got {bad[0]!r}")
    if a.base is not None and not evaluated(a.base):
        raise SystemExit(f"error: --base {a.base} has no metrics: run `stylebrush eval` on it")
    a.out.mkdir(parents=True, exist_ok=True)
    rows = [("defaults", a.base)] if a.base is not None else []
    rows += [(v.split("=", 1)[0], run_variant(a, *v.split("=", 1))) for v in a.variants]
    base = metrics(a.base) if a.base is not None else None
    print("| variant | " + " | ".join(m[0] for m in METRICS) + " |")
    print("| --- |" + " ---: |" * len(METRICS))
    for name, d in rows:
        m, cells = metrics(d), []
        for label, sec, key in METRICS:
            digits = 1 if "°" in label or "relu" in label else 3
            v = m[sec].get(key)
            cell = "—" if v is None else f"{v:.{digits}f}"
            if v is not None and base is not None and d != a.base and key in base[sec]:
                cell += f" ({v - base[sec][key]:+.{digits}f})"
            cells.append(cell)
        print(f"| {name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
