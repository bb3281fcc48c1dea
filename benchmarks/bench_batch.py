"""How many jobs per hour does `stylebrush batch` do on this machine, 1 vs 2 jobs at once?

Runs the same manifest (spot × The Starry Night, bob × The Great Wave: two styles, so no
dictionary is shared and every job does its full precomputation) with ``--max-parallel 1
--cpus-per-job N`` (one job owns the machine; Ray gives it N threads) and ``--max-parallel 2
--cpus-per-job N/2``, each into a fresh output and cache folder, in the order A B A B ... so a
background load hits both alike. Prints wall seconds, jobs/hour and the per-phase seconds
every job recorded in its run.json (one JSON line per mode, then a summary; the figures of
docs/SCALING.md "Measured here"). Writes nothing outside a temporary folder. Run time: four
stylizations per repeat (``--preset preview --iterations 10``: ~19 min a mode on the loaded
2-core CPU of SCALING.md, so ~40 min a repeat; less when idle).

    .venv/bin/python benchmarks/bench_batch.py [--preset preview] [--repeat 1] [--iterations N]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

MANIFEST = """
preset = "{preset}"
{extra}
[[jobs]]
name = "spot-starry"
scene = "{root}/scenes/spot/spot.xml"
styles = ["{root}/scenes/styles/starry_night.jpg"]

[[jobs]]
name = "bob-wave"
scene = "{root}/scenes/bob/bob.xml"
styles = ["{root}/scenes/styles/great_wave.jpg"]
"""


def run_mode(manifest: Path, work: Path, parallel: int, cpus: float) -> dict:
    out, cache = work / f"out-p{parallel}", work / f"cache-p{parallel}"
    cmd = [sys.executable, "-m", "sb_mitsuba.cli", "batch", str(manifest), "--out", str(out),
           "--max-parallel", str(parallel), "--cpus-per-job", str(cpus), "--cache", str(cache),
           "--no-progress"]
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    if r.returncode != 0:
        raise SystemExit(f"batch failed ({r.returncode}):\n{r.stdout}\n{r.stderr[-3000:]}")
    jobs = {}
    for d in sorted(p for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")):
        info = json.loads((d / "run.json").read_text())
        jobs[d.name] = {"seconds": info["seconds"],
                        "torch_threads": info["machine"]["torch_threads"]}
    n = len(jobs)
    return {"parallel": parallel, "cpus_per_job": cpus, "wall_s": round(wall, 1), "jobs": n,
            "jobs_per_hour": round(3600 * n / wall, 2), "load_avg_1min": [load0, load1],
            "per_job": jobs}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="preview")
    ap.add_argument("--iterations", type=int, default=0, help="override (0: the preset's)")
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args()
    cpus = os.cpu_count() or 1
    extra = f"iterations = {a.iterations}" if a.iterations else ""
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        work = Path(tmp)
        manifest = work / "manifest.toml"
        manifest.write_text(MANIFEST.format(preset=a.preset, extra=extra, root=ROOT))
        results = []
        for rep in range(a.repeat):
            order = [(1, float(cpus)), (2, cpus / 2)]
            if rep % 2:
                order.reverse()
            for parallel, c in order:
                for p in work.glob(f"*-p{parallel}"):
                    subprocess.run(["rm", "-rf", str(p)], check=True)
                res = run_mode(manifest, work, parallel, c)
                res["repeat"] = rep
                results.append(res)
                print(json.dumps(res), flush=True)
    print(f"# machine: {platform.machine()}, {cpus} CPUs, preset {a.preset}"
          + (f", iterations {a.iterations}" if a.iterations else ""))
    for r in results:
        print(f"parallel {r['parallel']} (cpus/job {r['cpus_per_job']:g}): {r['jobs']} jobs in "
              f"{r['wall_s']:.0f} s -> {r['jobs_per_hour']:.1f} jobs/hour")


if __name__ == "__main__":
    main()
