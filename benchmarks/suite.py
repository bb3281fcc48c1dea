"""Which method is best on which metric, by how much, beyond the seed spread? The comparison
suite (issues 6, 12): methods × scenes × styles × seeds, evaluated, written to docs/.

One command stylizes every bundled scene that has guidance with every method (stylebrush, nnfm,
gram, wu2019), a few styles and several seeds (default 3), with a named preset, evaluates each
run (``stylebrush eval``: held-out views that share no camera with training, see
``sb_mitsuba.scene.views.heldout_view_groups``) and writes

* ``docs/RESULTS.md``: per run and per (scene, style, method) mean ± standard deviation over the
  seeds of every metric, each labelled with the methods that optimize it; verdict sentences
  *computed* from those numbers (:func:`verdict_lines`: the winner of each metric per (scene,
  style) and its margin, "not significant" where the mean ± std intervals of the winner and
  the runner-up overlap); per-phase timings, the exact command and the machine;
* ``docs/tradeoff.png``: per (scene, style), alignment error (against the guide field that is
  not the project's ETF) against the unoptimized style distance (sliced Wasserstein on
  relu4_1), all methods, one point per seed (:func:`tradeoff_plot`), so that a method that
  aligns by washing the style out is visibly so;
* ``docs/results_grid.png``: rows scene × style, columns the style image then one method each
  (seed of the first ``--seeds``), every cell the same held-out view, unlit.

Each run and each evaluation is a separate ``python -m sb_mitsuba.cli`` process, so its peak
memory is its own (``ru_maxrss`` from ``os.wait4``).

Usage (not part of CI; the full ``preview`` suite, 2 scenes × 2 styles × 4 methods × 3 seeds =
48 runs, each ~2 min plus its evaluation, takes about 2–3 hours on an idle 2-core CPU)::

    python benchmarks/suite.py                      # preview preset, 2 styles, 3 seeds
    python benchmarks/suite.py --preset tiny --docs out/suite_smoke   # smoke run (minutes)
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
#: What a run executes or reads: a change there marks the run's commit ``+dirty``.
RUN_PATHS = ("sb_mitsuba", "scenes", "pyproject.toml")
GRID_CELL = 256
#: Which view of the grid: the first camera of the held-out "far" group (16 held-out views).
GRID_GROUP = "far"

#: The metrics of the tables and verdicts: (key in run.json's metrics, label, lower is better
#: (None: no better direction, no verdict)). Which methods optimize each:
#: ``sb_mitsuba.evaluate.metrics.OPTIMIZED_BY`` (:func:`optimized_by`).
METRICS = (
    ("align_dt_mean_deg", "align, DT guide °", True),
    ("align_mean_deg", "align, ETF guide °", True),
    ("align_etf_mean_deg", "align, ETF of render °", True),
    ("swd_relu4_1", "SWD relu4_1", True),
    ("swd_relu5_1", "SWD relu5_1", True),
    ("nnfm", "NNFM", True),
    ("gram", "Gram", True),
    ("content_cm_relu4_1", "content relu4_1", None),
    ("content", "content relu3_3", None),
    # The texture as written (run.json metrics["texture"]), against the painting at the scale
    # its strokes have there; issue 11's goal is 1.0 for both, so neither has a better side.
    ("noise_ratio", "texel noise ÷ painting", None),
    ("structure_ratio", "structure ÷ painting", None),
    ("periodicity_ratio", "periodicity ÷ painting", None),
    # Up close, against the painting magnified as much as the views magnify the texture
    # (bilinear, as the render resamples it): the 4× close-ups and the texel 1:1 group.
    ("closeup4_swd_relu4_1_mag", "SWD relu4_1, close-up 4× vs magnified painting", True),
    ("texel_swd_relu4_1_mag", "SWD relu4_1, texel 1:1 vs magnified painting", True),
)
#: Held-out groups whose metrics enter :data:`METRICS` under a prefix (``<prefix>_<key>``).
GROUP_PREFIX = {"close-up 4x": "closeup4", "texel 1:1": "texel"}


def optimized_by(key: str) -> str:
    """The methods whose loss optimizes metric ``key`` (``none`` when no entry says so)."""
    from sb_mitsuba.evaluate.metrics import OPTIMIZED_BY

    return OPTIMIZED_BY.get(key, "none")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="preview", help="config preset (default: preview)")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--scenes", nargs="+", default=None,
                   help="scene files (default: the bundled scenes that have a guidance texture)")
    p.add_argument("--styles", nargs="+", default=None,
                   help="style images (default: the first --n-styles of scenes/styles/*.jpg)")
    p.add_argument("--n-styles", type=int, default=2)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                   help="seeds per (scene, style, method) (default: 0 1 2)")
    p.add_argument("--eval-views", type=int, default=16, help="held-out views per evaluation")
    p.add_argument("--out", default="out/suite", help="folder of the runs")
    p.add_argument("--docs", default="docs", help="where RESULTS.md and results_grid.png go")
    p.add_argument("--cache", default=".cache/sb_mitsuba")
    p.add_argument("--reuse", action="store_true",
                   help="keep finished, evaluated runs already in --out (delete a run's folder "
                        "to redo it)")
    p.add_argument("--reeval", action="store_true",
                   help="with --reuse: evaluate reused runs again (new metrics)")
    p.add_argument("--note", default="", help="a scope note printed at the top of RESULTS.md "
                   "(what was left out and why)")
    p.add_argument("--extra", default="", help="extra `stylebrush run` flags, quoted")
    return p.parse_args(argv)


def guided_scenes(candidates) -> list[str]:
    """The candidate scene files that exist and have a guidance texture."""
    from sb_mitsuba.scene.scene import load_scene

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


def code_version() -> str:
    """The short commit of the code the runs use, ``+dirty`` if what a run executes or reads
    (the package, the bundled scenes, pyproject.toml) differs from it; edits to docs or other
    benchmarks do not count."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                              capture_output=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "-uno", "--", *RUN_PATHS],
                               cwd=ROOT, text=True, capture_output=True, check=True
                               ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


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


#: Training views of the suite's preset (set in main): the held-out grid view avoids them.
_N_VIEWS = 64


@functools.lru_cache(maxsize=4)
def _scene(path: str):
    from sb_mitsuba.scene.scene import load_scene

    return load_scene(path)


def render_cell(scene_path: str, texture: Path | None, cache: str) -> np.ndarray:
    """One held-out view (GRID_VIEW) of the scene's mesh with ``texture``, unlit, on white."""
    import torch

    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.render.render import render_from_fragments
    from sb_mitsuba.scene.imageio import load_image
    from sb_mitsuba.scene.views import heldout_view_groups, make_views

    scene = _scene(scene_path)
    train = make_views(scene.mesh.vertices, _N_VIEWS, GRID_CELL)
    group = next(g for g in heldout_view_groups(scene.mesh.vertices, train, 16)
                 if g.name == GRID_GROUP)
    views = group.views.subset([0])
    frags = render_fragments(scene.mesh, views, cache_dir=cache)
    tex = load_image(texture) if texture is not None else scene.texture
    t = torch.from_numpy(np.ascontiguousarray(tex, np.float32))
    return render_from_fragments(t, frags.uv(0), frags.mask(0), 1.0).numpy()


def style_cell(style: str) -> np.ndarray:
    from sb_mitsuba.scene.imageio import load_image, resize_image, scaled_size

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

    from sb_mitsuba.scene.imageio import to_uint8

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


def _held(row: dict) -> dict:
    """A run's metrics of :data:`METRICS`: the held-out views', the texture's and those of the
    groups of :data:`GROUP_PREFIX`, prefixed."""
    m = row.get("metrics", {})
    groups = {f"{GROUP_PREFIX[g['name']]}_{k}": v for g in m.get("groups", [])
              if g.get("name") in GROUP_PREFIX for k, v in g.get("metrics", {}).items()}
    return {**m.get("texture", {}), **m.get("heldout", {}), **groups}


def aggregate(rows: list[dict]) -> dict:
    """Seeds → statistics: ``{(scene, style): {method: {key: (mean, std, n)}}}``.

    Over the successful runs of each (scene, style, method), for every metric of
    :data:`METRICS` present in their held-out metrics; ``std`` is the sample standard
    deviation (ddof 1; 0 for one seed); NaN values are left out.
    """
    groups: dict = {}
    for r in rows:
        if r.get("rc", 1) != 0 or not _held(r):
            continue
        groups.setdefault((r["scene"], r["style"]), {}).setdefault(r["method"], []).append(
            _held(r))
    out: dict = {}
    for pair, by_method in groups.items():
        for method, hs in by_method.items():
            st = {}
            for key, _, _ in METRICS:
                vals = [h[key] for h in hs if isinstance(h.get(key), (int, float))
                        and h[key] == h[key]]
                if vals:
                    a = np.asarray(vals, np.float64)
                    st[key] = (float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0,
                               len(a))
            out.setdefault(pair, {})[method] = st
    return out


def _pm(stat: tuple[float, float, int], nd: int) -> str:
    m, sd, n = stat
    return f"{m:.{nd}f} ± {sd:.{nd}f}" if n > 1 else f"{m:.{nd}f} (1 seed)"


def _overlap(a: tuple[float, float, int], b: tuple[float, float, int]) -> bool:
    """True when the mean ± std intervals overlap (or a spread is unknown: one seed)."""
    if a[2] < 2 or b[2] < 2:
        return True
    return abs(a[0] - b[0]) <= a[1] + b[1]


def verdict_lines(stats: dict, focus: str = "stylebrush", rivals: tuple[str, ...] = ("nnfm",)
                  ) -> list[str]:
    """Verdict sentences computed from :func:`aggregate`'s statistics (Markdown lines).

    For each metric of :data:`METRICS` with a better direction: per (scene, style) the winner
    (best mean), its margin over the runner-up, and "not significant" where their mean ± std
    intervals overlap (or one has a single seed). Then, for ``focus`` against each of
    ``rivals``: in how many pairs it is better, and in how many by a margin outside the spread.
    """
    lines: list[str] = []
    pairs = sorted(stats)
    for key, label, lower in METRICS:
        if lower is None:
            continue
        parts = []
        for pair in pairs:
            have = {m: st[key] for m, st in stats[pair].items() if key in st}
            if len(have) < 2:
                continue
            order = sorted(have, key=lambda m: have[m][0], reverse=not lower)
            win, second = order[0], order[1]
            margin = abs(have[second][0] - have[win][0])
            nd = 1 if key.startswith("align") else 3
            sig = (" — not significant (spreads overlap)" if _overlap(have[win], have[second])
                   else "")
            parts.append(f"{pair[0]} × {pair[1]}: **{win}** {_pm(have[win], nd)}, "
                         f"ahead of {second} ({_pm(have[second], nd)}) by {margin:.{nd}f}{sig}")
        if parts:
            lines.append(f"* **{label}** ({'lower' if lower else 'higher'} is better; optimized "
                         f"by: {optimized_by(key)}): " + "; ".join(parts) + ".")
    for rival in rivals:
        for key, label, lower in METRICS:
            if lower is None:
                continue
            better = clear = total = 0
            for pair in pairs:
                st = stats[pair]
                if key not in st.get(focus, {}) or key not in st.get(rival, {}):
                    continue
                a, b = st[focus][key], st[rival][key]
                total += 1
                if (a[0] < b[0]) == lower and a[0] != b[0]:
                    better += 1
                    clear += not _overlap(a, b)
            if total:
                lines.append(f"* {focus} vs {rival} on {label}: better in {better} of {total} "
                             f"(scene, style) pairs, by a margin outside the seed spread in "
                             f"{clear}.")
    return lines


def tradeoff_plot(rows: list[dict], path: Path,
                  x_key: str = "swd_relu4_1", y_key: str = "align_dt_mean_deg") -> bool:
    """Scatter per (scene, style): ``y_key`` (alignment error) against ``x_key`` (style
    distance), one colour per method, one point per seed, the mean as a cross. Falls back
    to NNFM / the ETF-guide alignment when a run lacks the unoptimized metrics. Returns
    False (and writes nothing) when no run has both values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def xy(r):
        h = _held(r)
        x = h.get(x_key, h.get("nnfm"))
        y = h.get(y_key, h.get("align_mean_deg"))
        return (x, y) if x is not None and y is not None else None

    pts = [(r, xy(r)) for r in rows if r.get("rc", 1) == 0 and xy(r) is not None]
    if not pts:
        return False
    pairs = sorted({(r["scene"], r["style"]) for r, _ in pts})
    methods = [m for m in METHODS if any(r["method"] == m for r, _ in pts)]
    colors = dict(zip(METHODS, ("tab:red", "tab:blue", "tab:green", "tab:purple"),
                      strict=True))
    cols = min(len(pairs), 2)
    nrows = (len(pairs) + cols - 1) // cols
    fig, axes = plt.subplots(nrows, cols, figsize=(5.2 * cols, 4.2 * nrows), squeeze=False)
    for ax, pair in zip(axes.ravel(), pairs, strict=False):
        for m in methods:
            p = np.array([v for r, v in pts if (r["scene"], r["style"]) == pair
                          and r["method"] == m], np.float64)
            if not len(p):
                continue
            ax.scatter(p[:, 0], p[:, 1], color=colors[m], label=m, s=28, alpha=0.8)
            ax.scatter([p[:, 0].mean()], [p[:, 1].mean()], color=colors[m], marker="x", s=90)
        ax.axhline(45.0, color="0.6", lw=0.8, ls="--")
        ax.set_title(f"{pair[0]} × {pair[1]}")
        ax.set_xlabel(f"style distance ({x_key}; lower = closer to the style)")
        ax.set_ylabel(f"alignment error ° ({y_key}; random = 45)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes.ravel()[len(pairs):]:
        ax.axis("off")
    fig.suptitle("Trade-off: alignment vs style distance (points: seeds; ×: mean)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def run_command(py: str, scene: str, style: str, preset: str, method: str, seed: int,
                run_dir: Path, cache: str, extra: list[str]) -> list[str]:
    """The ``stylebrush run`` of one suite cell (no previews, ``run_dir`` overwritten), with the
    ``extra`` flags last."""
    return [py, "-m", "sb_mitsuba.cli", "run", scene, "--style", style, "--preset", preset,
            "--method", method, "--seed", str(seed), "--out", str(run_dir), "--force",
            "--no-previews", "--cache", cache, *extra]


def eval_command(py: str, run_dir: Path, views: int) -> list[str]:
    """The ``stylebrush eval`` of one run on ``views`` held-out views (no training views)."""
    return [py, "-m", "sb_mitsuba.cli", "eval", str(run_dir), "--views", str(views),
            "--train-views", "0"]


def _run_one(args, py: str, out: Path, scene: str, style: str, method: str, seed: int) -> dict:
    """Stylize and evaluate one (scene, style, method, seed), or reuse a finished one."""
    name = f"{Path(scene).stem}-{Path(style).stem}-{method}-s{seed}"
    run_dir = out / name
    print(f"== {name}", flush=True)
    eval_cmd = eval_command(py, run_dir, args.eval_views)
    done = run_dir / "suite.json"
    if args.reuse and done.exists():
        row = json.loads(done.read_text())
        row.update(run_dir=run_dir, reused=True)
        print(f"   reused ({row['seconds']:.1f}s, peak {row['peak_mib']:.0f} MiB)")
        if args.reeval:
            erc, esecs, _ = run_child(eval_cmd, out / f"{name}.eval.log")
            if erc == 0:
                info = json.loads((run_dir / "run.json").read_text())
                row.update(metrics=info.get("metrics", {}), eval_seconds=esecs)
                done.write_text(json.dumps({k: v for k, v in row.items() if k != "run_dir"},
                                           default=str))
        return row
    cmd = run_command(py, scene, style, args.preset, method, seed, run_dir, args.cache,
                      shlex.split(args.extra))
    rc, secs, peak = run_child(cmd, out / f"{name}.run.log")
    row = {"name": name, "scene": Path(scene).stem, "scene_path": scene,
           "style": Path(style).stem, "style_path": style, "method": method, "seed": seed,
           "rc": rc, "seconds": secs, "peak_mib": peak, "run_dir": run_dir,
           "commit": code_version()}
    if rc != 0:
        print(f"   run failed (exit {rc}); see {out / f'{name}.run.log'}")
        return row
    erc, esecs, epeak = run_child(eval_cmd, out / f"{name}.eval.log")
    info = json.loads((run_dir / "run.json").read_text())
    row.update(eval_rc=erc, eval_seconds=esecs, eval_peak_mib=epeak,
               phases=info.get("seconds", {}),
               metrics=info.get("metrics", {}) if erc == 0 else {})
    phases = ", ".join(f"{k} {v:.1f}s" for k, v in row["phases"].items())
    print(f"   run {secs:.1f}s (peak {peak:.0f} MiB), eval {esecs:.1f}s; phases: {phases}",
          flush=True)
    if erc != 0:
        print(f"   eval failed (exit {erc}); see {out / f'{name}.eval.log'}")
    else:
        done.write_text(json.dumps({k: v for k, v in row.items() if k != "run_dir"},
                                   default=str))
    return row


def _held_out_description(rows: list[dict]) -> str:
    """One sentence on the held-out cameras, from the first evaluated run's metrics."""
    m = next((r["metrics"] for r in rows if r.get("metrics", {}).get("groups")), None)
    if m is None:
        return "held-out views"
    parts = [f"{g['name']} ({g['n']} views, {g['distance']:.1f} radii, field of view "
             f"{g['fov_deg']:.0f}°, magnification {g['magnification']:.2g}"
             + (f", the {g['repeats']} cameras again" if g.get("repeats") else "") + ")"
             for g in m["groups"]]
    return (f"{m['n_views']} held-out views in groups " + ", ".join(parts)
            + f"; every up vector rolled 13–31°; each camera {m['heldout_min_angle_deg']:.1f}–"
            f"{m['heldout_max_angle_deg']:.1f}° from the nearest training camera")


def main(argv: list[str] | None = None) -> int:
    global _N_VIEWS
    args = parse_args(argv)
    command = " ".join(shlex.quote(a) for a in ["python", "benchmarks/suite.py",
                                                 *(sys.argv[1:] if argv is None else argv)])
    from sb_mitsuba.cache import atomic_write_text
    from sb_mitsuba.config import make_config
    from sb_mitsuba.outputs.outputs import machine
    from sb_mitsuba.render.variant import choose_variant
    from sb_mitsuba.scene.imageio import save_image

    variant = choose_variant()
    _N_VIEWS = make_config(args.preset).n_views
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
    rows = []
    t_suite = time.perf_counter()
    for scene in scenes:
        for style in styles:
            for method in args.methods:
                for seed in args.seeds:
                    rows.append(_run_one(args, sys.executable, out, scene, style, method, seed))
    total = time.perf_counter() - t_suite

    docs = Path(args.docs)
    if not docs.is_absolute():
        docs = ROOT / docs
    docs.mkdir(parents=True, exist_ok=True)

    # --- image grid: rows scene × style, columns style image + methods (first seed) ---------
    grid_rows = []
    for scene in scenes:
        for style in styles:
            cells = [label(style_cell(style), Path(style).stem),
                     label(render_cell(scene, None, args.cache), "original")]
            for method in args.methods:
                r = next(x for x in rows if x["scene_path"] == scene and x["style_path"] == style
                         and x["method"] == method and x.get("seed", 0) == args.seeds[0])
                tex = Path(r["run_dir"]) / "texture.png"
                img = (render_cell(scene, tex, args.cache) if r["rc"] == 0 and tex.exists()
                       else np.full((GRID_CELL, GRID_CELL, 3), 0.8, np.float32))
                cells.append(label(img, method))
            grid_rows.append(np.concatenate(cells, axis=1))
    save_image(docs / "results_grid.png", np.concatenate(grid_rows, axis=0))
    has_plot = tradeoff_plot(rows, docs / "tradeoff.png")

    # --- RESULTS.md ----------------------------------------------------------------------------
    stats = aggregate(rows)
    present = [mt for mt in METRICS if any(mt[0] in _held(r) for r in rows)]
    n_reused = sum(1 for r in rows if r.get("reused"))
    m = machine()
    lines = ["# Comparison results", ""]
    if args.preset != "preview":
        lines += [f"> **Smoke run with preset `{args.preset}`: numbers are not representative.** "
                  "Regenerate with `python benchmarks/suite.py` (preset `preview`).", ""]
    n_sc, n_st = len({r["scene"] for r in rows}), len({r["style"] for r in rows})
    full = (len(CANDIDATE_SCENES), args.n_styles, len(METHODS), 3)
    got = (n_sc, n_st, len(args.methods), len(args.seeds))
    if got != full or args.note:
        lines += [f"> **Scope.** {' × '.join(map(str, got))} (scenes × styles × methods × "
                  f"seeds; the full suite: {' × '.join(map(str, full))}). " + args.note, ""]
    lines += [
        "Produced by:", "", "```", command, "```", "",
        f"Machine: {m.get('platform')}, {m.get('cpus')} CPUs"
        + (f", GPU {m['gpu']}" if m.get("gpu") else "")
        + f", torch threads {m.get('torch_threads')}, Mitsuba variant `{variant}`. "
        f"Code: commit {', '.join(sorted({r.get('commit', 'unrecorded') for r in rows}))}. "
        f"Preset `{args.preset}`, seeds {', '.join(map(str, args.seeds))}, suite wall time "
        f"{total / 60:.1f} min"
        + (f" ({n_reused} of {len(rows)} runs reused from an earlier invocation with "
           "`--reuse`; their seconds are their own)" if n_reused else "") + ".", "",
        f"Metrics on {_held_out_description(rows)} (`sb_mitsuba/scene/views.py`, "
        "`sb_mitsuba/evaluate/metrics.py`). Alignment: axial angle in degrees between the pattern "
        "orientation of the render and a guidance field, coherence- or magnitude-weighted mean "
        "(random = 45, lower is better): **DT guide** = structure tensor of the render against "
        "the structure tensor of the distance to the rendered guide lines (no ETF anywhere); "
        "**ETF guide** = structure tensor of the render against the project's ETF contour "
        "field; **ETF of render** = Kang ETF of the render against the ETF field. Style: "
        "**SWD** = sliced Wasserstein distance between VGG-19 relu4_1 / relu5_1 features of "
        "render and style image (layers no loss uses); **NNFM** = undirected nearest-neighbour "
        "cosine distance (relu1_1…relu3_3 hypercolumns, 0–2); **Gram** = relative Gram distance "
        "(relu1_1, relu2_1, relu3_1). Content: cosine distance to renders of the colour-matched "
        "original at relu4_1 and of the original at relu3_3 (0–1, lower = more content kept; no "
        "better direction). Texture: **texel noise** = mean |T − median3×3(T)| over chart "
        "texels of `texture.png`, and **structure** = that of the 2×2-averaged texture ÷ "
        "that of the texture, each ÷ the same statistic of the painting magnified as much as "
        "its strokes are on the texture (1.0 = as clean as the painting; issue 11 asks ≤ 1.5 "
        "and ≥ 0.8). "
        "The *optimized by* column says whose loss optimizes each metric.",
        "",
        "| metric | lower is better | optimized by |", "|---|---|---|",
    ]
    for key, lab, lower in present:
        lines.append(f"| {lab} (`{key}`) | {'yes' if lower else '—'} | {optimized_by(key)} |")
    lines += ["", "## Mean ± standard deviation over the seeds", "",
              "| scene | style | method | seeds | " + " | ".join(lab for _, lab, *_ in present)
              + " |", "|---|---|---|---:|" + "---:|" * len(present)]
    for pair in sorted(stats):
        for method in args.methods:
            st = stats[pair].get(method)
            if not st:
                continue
            n = max((v[2] for v in st.values()), default=0)
            cells = [(_pm(st[k], 1 if k.startswith("align") else 3) if k in st else "–")
                     for k, *_ in present]
            lines.append(f"| {pair[0]} | {pair[1]} | {method} | {n} | " + " | ".join(cells)
                         + " |")
    lines += ["", "## Verdict (computed from the table above by `verdict_lines`)", ""]
    lines += verdict_lines(stats, rivals=tuple(mt for mt in args.methods if mt != "stylebrush"))
    if has_plot:
        lines += ["", "![trade-off](tradeoff.png)", "",
                  "Trade-off: per scene × style, alignment error against the DT guide (y) "
                  "against the relu4_1 sliced Wasserstein style distance (x); one point per "
                  "seed, × the mean; dashed: random orientation (45°)."]
    lines += ["", "![comparison grid](results_grid.png)", "",
              f"Grid: rows scene × style; columns the style image, the original texture, then "
              f"one column per method (seed {args.seeds[0]}); every cell the same held-out "
              "view, unlit.", "", "## Every run", "",
              "| run | " + " | ".join(lab for _, lab, *_ in present) + " | seconds | peak MiB |",
              "|---|" + "---:|" * (len(present) + 2)]
    for r in rows:
        h = _held(r)
        status = "" if r["rc"] == 0 else " (run failed)"
        lines.append(f"| {r['name']}{status} | "
                     + " | ".join(fmt(h.get(k), 1 if k.startswith("align") else 3)
                                  for k, *_ in present)
                     + f" | {r['seconds']:.0f} | {r['peak_mib']:.0f} |")
    lines += ["", "## Per-phase timings (seconds, from each run's run.json)", ""]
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
    print(f"wrote {docs / 'RESULTS.md'}, {docs / 'tradeoff.png'} and "
          f"{docs / 'results_grid.png'} ({len(rows)} runs, {total / 60:.1f} min)")
    return 0 if all(r["rc"] == 0 and r.get("eval_rc", 1) == 0 for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
