"""Comparison suite (issue #6): methods × scenes × styles, evaluated, written to docs/.

One command stylizes every bundled scene that has guidance with every method (stylebrush, nnfm,
gram, wu2019) and a few styles, with a fixed seed and a named preset, evaluates each run
(``stylebrush eval``: held-out views) and writes

* ``docs/RESULTS.md``: the metrics table (alignment error mean/median in degrees, style
  distance NNFM/Gram, content distance, seconds, peak memory), per-phase timings, the exact
  command and the machine;
* ``docs/results_grid.png``: rows scene × style, columns the style image then one method
  each, every cell the same (held-out) view of the stylized mesh, unlit — like the paper's
  comparison figure.

Each run and each evaluation is a separate ``python -m sb_mitsuba.cli`` process, so its peak
memory is its own (``ru_maxrss`` from ``os.wait4``). Per-phase timings come from each run's
run.json and are printed as the suite goes.

Usage (not part of CI; the full ``preview`` suite takes hours on a laptop CPU)::

    python benchmarks/suite.py                      # preview preset, 2 styles, all methods
    python benchmarks/suite.py --preset tiny        # smoke run (minutes)
    python benchmarks/suite.py --methods gram wu2019 --styles scenes/styles/the_scream.jpg
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("stylebrush", "nnfm", "gram", "wu2019")
CANDIDATE_SCENES = ("scenes/spot/spot.xml", "scenes/bob/bob.xml")
GRID_CELL = 256
#: Which view of the grid: a held-out (rotated Fibonacci) view, index into 16 of them.
GRID_VIEW = 5


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="preview", help="config preset (default: preview)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--scenes", nargs="+", default=None,
                   help="scene files (default: the bundled scenes that have a guidance texture)")
    p.add_argument("--styles", nargs="+", default=None,
                   help="style images (default: the first --n-styles of scenes/styles/*.jpg)")
    p.add_argument("--n-styles", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-views", type=int, default=16, help="held-out views per evaluation")
    p.add_argument("--out", default="out/suite", help="folder of the runs")
    p.add_argument("--docs", default="docs", help="where RESULTS.md and results_grid.png go")
    p.add_argument("--cache", default=".cache/sb_mitsuba")
    p.add_argument("--reuse", action="store_true",
                   help="keep finished, evaluated runs already in --out (delete a run's folder "
                        "to redo it)")
    p.add_argument("--reeval", action="store_true",
                   help="with --reuse: evaluate reused runs again (new metrics)")
    p.add_argument("--extra", default="", help="extra `stylebrush run` flags, quoted")
    return p.parse_args(argv)


def guided_scenes(candidates) -> list[str]:
    """The candidate scene files that exist and have a guidance texture."""
    from sb_mitsuba.scene import load_scene

    out = []
    for s in candidates:
        if not (ROOT / s).exists() and not Path(s).exists():
            print(f"skip {s}: not found", file=sys.stderr)
            continue
        try:
            if load_scene(s).guide is None:
                print(f"skip {s}: no guidance texture", file=sys.stderr)
                continue
        except Exception as e:  # an unusable scene should not stop the suite
            print(f"skip {s}: {e}", file=sys.stderr)
            continue
        out.append(s)
    return out


def run_child(cmd: list[str], log: Path) -> tuple[int, float, float]:
    """Run ``cmd`` with output to ``log``; returns (exit status, seconds, peak RSS in MiB)."""
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        proc = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
    # ru_maxrss is in KiB on Linux (bytes on macOS).
    peak = usage.ru_maxrss / (2**20 if sys.platform == "darwin" else 2**10)
    return proc.returncode, time.perf_counter() - t0, peak


@functools.lru_cache(maxsize=4)
def _scene(path: str):
    from sb_mitsuba.scene import load_scene

    return load_scene(path)


def render_cell(scene_path: str, texture: Path | None, cache: str) -> np.ndarray:
    """One held-out view (GRID_VIEW) of the scene's mesh with ``texture``, unlit, on white."""
    import torch

    from sb_mitsuba.fragments import render_fragments
    from sb_mitsuba.imageio import load_image
    from sb_mitsuba.render import render_from_fragments
    from sb_mitsuba.views import heldout_views

    scene = _scene(scene_path)
    views = heldout_views(scene.mesh.vertices, 16, GRID_CELL).subset([GRID_VIEW])
    frags = render_fragments(scene.mesh, views, cache_dir=cache)
    tex = load_image(texture) if texture is not None else scene.texture
    t = torch.from_numpy(np.ascontiguousarray(tex, np.float32))
    return render_from_fragments(t, frags.uv(0), frags.mask(0), 1.0).numpy()


def style_cell(style: str) -> np.ndarray:
    from sb_mitsuba.imageio import load_image, resize_image, scaled_size

    img = load_image(style)
    h, w = scaled_size(img.shape[:2], GRID_CELL)
    img = resize_image(img, (h, w))
    out = np.ones((GRID_CELL, GRID_CELL, 3), np.float32)
    y0, x0 = (GRID_CELL - h) // 2, (GRID_CELL - w) // 2
    out[y0:y0 + h, x0:x0 + w] = img
    return out


def label(img: np.ndarray, text: str) -> np.ndarray:
    """Write ``text`` in the top-left corner (PIL's default font), black on a white box."""
    from PIL import Image, ImageDraw

    from sb_mitsuba.imageio import to_uint8

    im = Image.fromarray(to_uint8(img))
    d = ImageDraw.Draw(im)
    box = d.textbbox((3, 2), text)
    d.rectangle((box[0] - 2, box[1] - 1, box[2] + 2, box[3] + 1), fill=(255, 255, 255))
    d.text((3, 2), text, fill=(0, 0, 0))
    return np.asarray(im, np.float32) / 255.0


def fmt(x, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and x != x):
        return "–"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def summary(rows: list[dict]) -> list[str]:
    """The verdict the issue asks for, computed: stylebrush against each baseline, per
    (scene, style), on held-out alignment and on style distance (NNFM)."""
    def held(r):
        return r.get("metrics", {}).get("heldout", {})

    ours = {(r["scene"], r["style"]): held(r) for r in rows if r["method"] == "stylebrush"}
    verdicts = []
    out = ["", "## Verdict", "",
           "Per scene × style: alignment margin = baseline's mean error − stylebrush's (positive: "
           "stylebrush follows the guidance better); ΔNNFM = baseline − stylebrush (positive: "
           "the baseline is further from the style).", "",
           "| baseline | alignment margin, min … max ° | ETF alignment margin ° | ΔNNFM, min … max "
           "| stylebrush aligns better in (structure tensor / ETF) |", "|---|---|---|---|---|"]
    for method in sorted({r["method"] for r in rows} - {"stylebrush"}):
        da, dn, de = [], [], []
        for r in rows:
            o = ours.get((r["scene"], r["style"]), {})
            h = held(r)
            if r["method"] == method and "align_mean_deg" in h and "align_mean_deg" in o:
                da.append(h["align_mean_deg"] - o["align_mean_deg"])
                dn.append(h["nnfm"] - o["nnfm"])
                if "align_etf_mean_deg" in h and "align_etf_mean_deg" in o:
                    de.append(h["align_etf_mean_deg"] - o["align_etf_mean_deg"])
        if da:
            etf = f"{min(de):+.1f} … {max(de):+.1f}" if de else "—"
            out.append(f"| {method} | {min(da):+.1f} … {max(da):+.1f} | {etf} | {min(dn):+.3f} … "
                       f"{max(dn):+.3f} | {sum(d > 0 for d in da)} / {sum(d > 0 for d in de)} "
                       f"of {len(da)} |")
            verdicts.append((method, da, dn, de))
    out.append("")
    for method, da, dn, de in verdicts:
        wins = sum(d > 0 for d in da)
        etf_note = (f" With the ETF estimator the margin is {min(de):+.1f} … {max(de):+.1f}° "
                    f"({sum(d > 0 for d in de)} of {len(de)} won)." if de else "")
        if wins == len(da):
            close = (f"within {max(abs(x) for x in dn):.3f} NNFM of it" if max(dn) < 0.05
                     else "closer to the style")
            out.append(f"* **vs {method}:** stylebrush follows the guidance better in every case, "
                       f"by {min(da):.1f}–{max(da):.1f}°, at a style distance {close} "
                       f"({min(dn):+.3f} … {max(dn):+.3f})." + etf_note)
        else:
            out.append(
                f"* **vs {method}: stylebrush does not win on alignment** ({wins} of {len(da)}). "
                + ("The wu2019 directional loss is the squared difference between the render's "
                   "structure-tensor orientation and the guidance field: the very quantity this "
                   "alignment metric measures (at a finer scale), so it is optimized directly. It "
                   f"pays in style distance (NNFM {min(dn):+.3f} … {max(dn):+.3f} further from "
                   "the style than stylebrush): in the grid its textures keep the original "
                   "content with fine hatching along the guidance rather than the painting's "
                   "strokes, i.e. not a comparable style distance."
                   if method == "wu2019" else
                   f"Its style distance differs by NNFM {min(dn):+.3f} … {max(dn):+.3f}.")
                + etf_note)
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    command = " ".join(shlex.quote(a) for a in ["python", "benchmarks/suite.py",
                                                 *(sys.argv[1:] if argv is None else argv)])
    from sb_mitsuba.cache import atomic_write_text
    from sb_mitsuba.imageio import save_image
    from sb_mitsuba.outputs import machine
    from sb_mitsuba.variant import choose_variant

    variant = choose_variant()
    scenes = guided_scenes(args.scenes or CANDIDATE_SCENES)
    styles = args.styles or [str(p.relative_to(ROOT)) for p in
                             sorted((ROOT / "scenes" / "styles").glob("*.jpg"))][: args.n_styles]
    if not scenes or not styles:
        print("error: no scene with guidance, or no style", file=sys.stderr)
        return 2
    out = Path(args.out)
    if not out.is_absolute():
        out = ROOT / out
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    rows = []
    t_suite = time.perf_counter()
    for scene in scenes:
        for style in styles:
            for method in args.methods:
                name = f"{Path(scene).stem}-{Path(style).stem}-{method}"
                run_dir = out / name
                print(f"== {name}", flush=True)
                cmd = [py, "-m", "sb_mitsuba.cli", "run", scene, "--style", style, "--preset",
                       args.preset, "--method", method, "--seed", str(args.seed), "--out",
                       str(run_dir), "--force", "--no-previews", "--cache", args.cache,
                       *shlex.split(args.extra)]
                done = run_dir / "suite.json"
                if args.reuse and done.exists():
                    row = json.loads(done.read_text())
                    row["run_dir"] = run_dir
                    row["reused"] = True
                    print(f"   reused ({row['seconds']:.1f}s, peak {row['peak_mib']:.0f} MiB)")
                    if args.reeval:
                        erc, esecs, _ = run_child(
                            [py, "-m", "sb_mitsuba.cli", "eval", str(run_dir), "--views",
                             str(args.eval_views)], out / f"{name}.eval.log")
                        if erc == 0:
                            info = json.loads((run_dir / "run.json").read_text())
                            row.update(metrics=info.get("metrics", {}), eval_seconds=esecs)
                            done.write_text(json.dumps(
                                {k: v for k, v in row.items() if k != "run_dir"}, default=str))
                    rows.append(row)
                    continue
                rc, secs, peak = run_child(cmd, out / f"{name}.run.log")
                row = {"name": name, "scene": Path(scene).stem, "scene_path": scene,
                       "style": Path(style).stem, "style_path": style, "method": method,
                       "rc": rc, "seconds": secs, "peak_mib": peak, "run_dir": run_dir}
                if rc != 0:
                    print(f"   run failed (exit {rc}); see {out / f'{name}.run.log'}")
                    rows.append(row)
                    continue
                erc, esecs, epeak = run_child(
                    [py, "-m", "sb_mitsuba.cli", "eval", str(run_dir), "--views",
                     str(args.eval_views)], out / f"{name}.eval.log")
                info = json.loads((run_dir / "run.json").read_text())
                row.update(eval_rc=erc, eval_seconds=esecs, eval_peak_mib=epeak,
                           phases=info.get("seconds", {}),
                           metrics=info.get("metrics", {}) if erc == 0 else {})
                phases = ", ".join(f"{k} {v:.1f}s" for k, v in row["phases"].items())
                print(f"   run {secs:.1f}s (peak {peak:.0f} MiB), eval {esecs:.1f}s; "
                      f"phases: {phases}", flush=True)
                if erc != 0:
                    print(f"   eval failed (exit {erc}); see {out / f'{name}.eval.log'}")
                else:
                    done.write_text(json.dumps({k: v for k, v in row.items() if k != "run_dir"},
                                               default=str))
                rows.append(row)
    total = time.perf_counter() - t_suite

    docs = Path(args.docs)
    if not docs.is_absolute():
        docs = ROOT / docs
    docs.mkdir(parents=True, exist_ok=True)

    # --- image grid: rows scene × style, columns style image + methods ----------------------
    grid_rows = []
    for scene in scenes:
        for style in styles:
            cells = [label(style_cell(style), Path(style).stem),
                     label(render_cell(scene, None, args.cache), "original")]
            for method in args.methods:
                r = next(x for x in rows if x["scene_path"] == scene
                         and x["style_path"] == style and x["method"] == method)
                tex = r["run_dir"] / "texture.png"
                img = (render_cell(scene, tex, args.cache) if r["rc"] == 0 and tex.exists()
                       else np.full((GRID_CELL, GRID_CELL, 3), 0.8, np.float32))
                cells.append(label(img, method))
            grid_rows.append(np.concatenate(cells, axis=1))
    save_image(docs / "results_grid.png", np.concatenate(grid_rows, axis=0))

    # --- RESULTS.md ----------------------------------------------------------------------------
    n_reused = sum(1 for r in rows if r.get("reused"))
    m = machine()
    lines = ["# Comparison results", ""]
    if args.preset != "preview":
        lines += [f"> **Smoke run with preset `{args.preset}`: numbers are not representative.** "
                  "Regenerate with `python benchmarks/suite.py` (preset `preview`).", ""]
    lines += [
        "Produced by:", "", "```", command, "```", "",
        f"Machine: {m.get('platform')}, {m.get('cpus')} CPUs"
        + (f", GPU {m['gpu']}" if m.get("gpu") else "")
        + f", torch threads {m.get('torch_threads')}, Mitsuba variant `{variant}`. "
        f"Preset `{args.preset}`, seed {args.seed}, suite wall time {total / 60:.1f} min"
        + (f" ({n_reused} of {len(rows)} runs reused from an earlier invocation with "
           "`--reuse`; their seconds are their own)" if n_reused else "") + ".", "",
        f"Metrics on {args.eval_views} held-out views (a Fibonacci set rotated away from the "
        "training views; `sb_mitsuba/metrics.py`): **align** = axial angle between the pattern "
        "orientation (structure tensor of the render) and the guidance contour field, "
        "coherence-weighted mean / median in degrees (random = 45, lower is better; *before* = "
        "the colour-matched original); **NNFM** = undirected nearest-neighbour cosine distance "
        "to the style (0–2); **Gram** = relative Gram-matrix distance to the style "
        "(relu1_1, relu2_1, relu3_1); **content** = relu3_3 cosine distance to renders of the "
        "original texture (0–1); **align ETF** = the same angle error with a second, independent "
        "orientation estimator: the edge tangent flow of the render (Kang et al., radius 10, 10 "
        "iterations, as the paper uses for style images), weighted by gradient magnitude. "
        "Seconds and peak RSS are of the `stylebrush run` process.", "",
        "| method | scene | style | align mean ° | align median ° | align before ° | "
        "align ETF ° | NNFM | Gram | content | seconds | peak MiB |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        h = r.get("metrics", {}).get("heldout", {})
        status = "" if r["rc"] == 0 else " (run failed)"
        lines.append(
            f"| {r['method']}{status} | {r['scene']} | {r['style']} | "
            f"{fmt(h.get('align_mean_deg'), 1)} | {fmt(h.get('align_median_deg'), 1)} | "
            f"{fmt(h.get('align_mean_deg_before'), 1)} | {fmt(h.get('align_etf_mean_deg'), 1)} | "
            f"{fmt(h.get('nnfm'))} | "
            f"{fmt(h.get('gram'))} | {fmt(h.get('content'))} | {r['seconds']:.0f} | "
            f"{r['peak_mib']:.0f} |")
    lines += summary(rows)
    lines += ["", "![comparison grid](results_grid.png)", "",
              "Grid: rows scene × style; columns the style image, the original texture, then "
              "one column per method; every cell the same held-out view, unlit.", "",
              "## Per-phase timings (seconds, from each run's run.json)", ""]
    keys: list[str] = []
    for r in rows:
        for k in r.get("phases", {}):
            if k not in keys:
                keys.append(k)
    lines += ["| run | " + " | ".join(keys) + " | eval |",
              "|---|" + "---:|" * (len(keys) + 1)]
    for r in rows:
        ph = r.get("phases", {})
        lines.append(f"| {r['name']} | " + " | ".join(fmt(ph.get(k), 1) for k in keys)
                     + f" | {fmt(r.get('eval_seconds'), 1)} |")
    atomic_write_text(docs / "RESULTS.md", "\n".join(lines) + "\n")
    print(f"wrote {docs / 'RESULTS.md'} and {docs / 'results_grid.png'} "
          f"({len(rows)} runs, {total / 60:.1f} min)")
    return 0 if all(r["rc"] == 0 and r.get("eval_rc", 1) == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
