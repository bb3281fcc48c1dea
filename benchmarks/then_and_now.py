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
from pathlib import Path

import numpy as np

METRICS = (  # (label, section, key)
    ("align DT guide °", "heldout", "align_dt_mean_deg"),
    ("align ETF guide °", "heldout", "align_mean_deg"),
    ("align ETF of render °", "heldout", "align_etf_mean_deg"),
    ("SWD relu4_1", "heldout", "swd_relu4_1"),
    ("SWD relu5_1", "heldout", "swd_relu5_1"),
    ("NNFM", "heldout", "nnfm"),
    ("Gram", "heldout", "gram"),
    ("texel noise ratio", "texture", "noise_ratio"),
    ("structure ratio", "texture", "structure_ratio"),
)


def metrics(run: Path) -> dict:
    m = json.loads((run / "run.json").read_text()).get("metrics")
    if not m:
        raise SystemExit(f"error: {run} has no metrics: run `stylebrush eval` on it first")
    return m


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
    print("| scene × style | run | " + " | ".join(m[0] for m in METRICS) + " |")
    print("| --- | --- |" + " ---: |" * len(METRICS))
    for old in olds:
        pair = old.name[len("eval-"):]
        news = sorted(a.suite.glob(f"{pair}-stylebrush-s*/run.json"))
        then = metrics(old)
        now = [metrics(n.parent) for n in news]
        t_cells, n_cells = [], []
        for label, sec, key in METRICS:
            t = then[sec].get(key)
            v = np.array([m[sec][key] for m in now if key in m[sec]], float)
            digits = 1 if "°" in label or "relu" in label else 3
            t_cells.append("—" if t is None else f"{t:.{digits}f}")
            if t is None or not len(v):
                n_cells.append("—")
                continue
            mean, sd = v.mean(), (v.std(ddof=1) if len(v) > 1 else 0.0)
            better = abs(mean - 1) < abs(t - 1) if key == "structure_ratio" else mean < t
            mark = "**" if better else ""
            n_cells.append(f"{mark}{mean:.{digits}f}{mark} ± {sd:.{digits}f}")
        name = pair.replace("-", " × ")
        print(f"| {name} | then (1 seed) | " + " | ".join(t_cells) + " |")
        print(f"| {name} | now ({len(now)} seeds) | " + " | ".join(n_cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
