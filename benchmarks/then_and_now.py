"""Issue 11's "at least as good as today's": stylebrush at the commit of the issue's day
(f4b1320, docs/RESULTS.md of 2026-12-13) against the suite's stylebrush runs, both evaluated by
today's ``stylebrush eval`` (the same 16 held-out views, metrics and texel statistics).

The old runs are made by ``bash benchmarks/then_and_now.sh`` (a worktree of f4b1320, one run per
(scene, style), seed 0, each copied and evaluated with today's code). Then::

    python benchmarks/then_and_now.py --old out/then --suite out/suite

prints two markdown rows per (scene, style): then (one seed) and now (mean ± sd over the
suite's seeds), a "now" value in bold where it is better (lower for every metric here but
structure, whose goal is 1.0).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from suite import METRICS as SUITE_METRICS  # noqa: E402
from suite import _held  # noqa: E402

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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--old", type=Path, default=Path("out/then"),
                   help="folder of eval-<scene>-<style> runs (then_and_now.sh)")
    p.add_argument("--suite", type=Path, default=Path("out/suite"))
    a = p.parse_args(argv)
    olds = sorted(a.old.glob("eval-*-*"))
    olds = [d for d in olds if d.is_dir()]
    if not olds:
        raise SystemExit(f"error: no eval-<scene>-<style> runs in {a.old}")
    print("| scene × style | run | " + " | ".join(m[1] for m in METRICS) + " |")
    print("| --- | --- |" + " ---: |" * len(METRICS))
    for old in olds:
        pair = old.name[len("eval-"):]
        news = sorted(a.suite.glob(f"{pair}-stylebrush-s*/run.json"))
        then = metrics(old)
        now = [metrics(n.parent) for n in news]
        t_cells, n_cells = [], []
        for key, label in METRICS:
            t = then.get(key)
            v = np.array([m[key] for m in now if key in m], float)
            t_cells.append("—" if t is None else cell(label, t))
            if t is None or not len(v):
                n_cells.append("—")
                continue
            mean, sd = v.mean(), (v.std(ddof=1) if len(v) > 1 else 0.0)
            better = abs(mean - 1) < abs(t - 1) if key == "structure_ratio" else mean < t
            mark = "**" if better else ""
            n_cells.append(f"{mark}{cell(label, mean)}{mark} ± {cell(label, sd)}")
        name = pair.replace("-", " × ")
        print(f"| {name} | then (1 seed) | " + " | ".join(t_cells) + " |")
        print(f"| {name} | now ({len(now)} seeds) | " + " | ".join(n_cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
