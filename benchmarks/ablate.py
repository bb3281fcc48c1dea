"""Which change of the defaults costs or buys what? One stylebrush run per variant (the defaults
with one or more ``stylebrush run`` flags changed), each evaluated by ``stylebrush eval`` on the
suite's 16 held-out views, then one markdown table (stdout) of the suite's metrics but the
content terms (:data:`METRICS`)::

    python benchmarks/ablate.py --scene scenes/spot/spot.xml \\
        --style scenes/styles/starry_night.jpg \\
        --base out/suite/spot-starry_night-stylebrush-s0 --out out/ablate \\
        "no orient=--orient-weight 0" "no footprint blur=--footprint-blur 0" \\
        "no step blur=--step-sigma 0" "no density match=--no-texel-density" \\
        "no confidence=--confident-views 0"

Each variant is ``NAME=FLAGS``; a run already evaluated under ``OUT/NAME`` is reused. ``--base``
adds an evaluated run (the defaults, same seed) as the first row; the other rows give their
difference to it. Writes the runs and their logs under ``--out``. For docs/DESIGN.md's
ablation table ("What each departure costs and buys": which default moves which metric, e.g.
where the SWD relu4_1 points the speckle does not explain come from). Run time: one preview run
and its evaluation per variant, about 3 min each on the 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from suite import METRICS as SUITE_METRICS  # noqa: E402
from suite import _held, eval_command, run_child, run_command  # noqa: E402

#: The suite's metrics (key, label) but the content terms.
METRICS = tuple((key, label) for key, label, _ in SUITE_METRICS if not key.startswith("content"))


def metrics(run: Path) -> dict:
    """The held-out views' and the texture's metrics of an evaluated run, in one dict."""
    m = _held(json.loads((run / "run.json").read_text()))
    if not m:
        raise SystemExit(f"error: {run} has no metrics: run `stylebrush eval` on it first")
    return m


def cell(label: str, v: float, sign: bool = False) -> str:
    """``v`` as a table cell: 1 decimal for angles and SWD, 3 for the rest (``sign``: +/−)."""
    return f"{v:{'+' if sign else ''}.{1 if '°' in label or 'relu' in label else 3}f}"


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
    for what, cmd in (("run", run_command(py, a.scene, a.style, a.preset, "stylebrush", a.seed,
                                          d, a.cache, shlex.split(flags))),
                      ("eval", eval_command(py, d, 16))):
        print(f"{name}: {what} …", flush=True)
        log = a.out / f"{d.name}.{what}.log"
        rc = run_child(cmd, log)[0]
        if rc != 0:
            raise SystemExit(f"error: {name}: `{shlex.join(cmd)}` failed ({rc}); see {log}")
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
    print("| variant | " + " | ".join(m[1] for m in METRICS) + " |")
    print("| --- |" + " ---: |" * len(METRICS))
    for name, d in rows:
        m, cells = metrics(d), []
        for key, label in METRICS:
            v = m.get(key)
            c = "—" if v is None else cell(label, v)
            if v is not None and base is not None and d != a.base and key in base:
                c += f" ({cell(label, v - base[key], sign=True)})"
            cells.append(c)
        print(f"| {name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
