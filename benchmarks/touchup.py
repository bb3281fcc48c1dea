"""How fast is a touch-up, and is it as good as redoing the whole texture? (the brush;
docs/PERFORMANCE.md "Touch-ups", README's before/after picture)

    python benchmarks/touchup.py --scene scenes/spot/spot.xml \\
        --style scenes/styles/starry_night.jpg --preset preview --out out/touchup \\
        [--shares 0.002 0.02 0.08] [--seeds 0 1 2] [--reuse] [--no-full] [--touchup-steps F]
        [--touchup-crop P] [--tag _VARIANT]

1. A full ``stylebrush run`` (``OUT/full``), timed.
2. For each share f: the scene's guide repainted with straight 45° lines inside a square of the
   chart covering f of it (``OUT/guide_f.png``, :func:`edited_guide`); ``stylebrush touchup
   OUT/full --guide guide_f.png`` as a new process with a warm cache, wall time measured around
   the process; and (unless ``--no-full``) a full run from scratch with that guide. "Warm": the
   fragments and style dictionaries are cached; the edited guide's contour sets are not (they
   are deleted before each timed process, as a real edit's would be new).
   With ``--seeds``, each touch-up and full rerun is made once per seed (``--seed S``; folders
   ``_sS`` for S ≠ 0): a seed moves the alignment by 2–7°, so compare means over seeds.
3. Per touch-up: wall seconds beside the full rerun's (both warm-cache processes), the
   region's share of the chart (run.json), alignment to the new guide on the suite's 16
   held-out views counted only where they see the changed texels (``stylebrush eval``'s
   metrics with a region) for the touch-up and the full rerun, and the border metrics: the
   texture's mean squared gradient in the blend band over the previous texture's there (1 =
   the band adds no edge) and over the touch-up's inside the region.

Prints a markdown table (means over the seeds, and the alignments' standard deviation over
them) and writes it to ``OUT/touchup.md``, with ``OUT/touchup.png``: crops of
the new guide, the previous result, the touch-up, the full rerun and the region, around the
largest edit.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from suite import run_child  # noqa: E402

from sb_mitsuba.evaluate.metrics import evaluate_run  # noqa: E402
from sb_mitsuba.render.variant import choose_variant  # noqa: E402
from sb_mitsuba.scene.charts import chart_texels  # noqa: E402
from sb_mitsuba.scene.imageio import load_image, save_image  # noqa: E402
from sb_mitsuba.scene.scene import load_scene  # noqa: E402


def edited_guide(guide: np.ndarray, chart: np.ndarray, share: float,
                 angle_deg: float = 45.0) -> tuple[np.ndarray, tuple]:
    """``guide`` repainted, as an artist would, inside the square around the chart's centre of
    mass that covers ``share`` of the chart texels: its lines there replaced by straight lines
    at ``angle_deg`` (image frame), as far apart as the guide's own (twice the chart texels'
    median distance to a line) and as wide as its lines; off-chart texels keep their grey.
    Returns (guide, (y0, x0, side))."""
    from scipy.ndimage import distance_transform_edt

    h, w = guide.shape
    line = guide < 0.4
    period = max(6.0, 2 * float(np.median(distance_transform_edt(~line)[chart & ~line])))
    width = max(1.0, float(line[chart].sum() / max(1, (chart & ~line).sum())) * period)
    ys, xs = np.nonzero(chart)
    cy, cx = int(ys.mean()), int(xs.mean())
    total = chart.sum()
    side = 8
    while side < min(h, w):
        y0, x0 = max(0, cy - side // 2), max(0, cx - side // 2)
        if chart[y0:y0 + side, x0:x0 + side].sum() >= share * total:
            break
        side += 4
    yy, xx = np.mgrid[y0:y0 + side, x0:x0 + side].astype(np.float64)
    a = np.radians(angle_deg)
    stripes = np.mod(-xx * np.sin(a) + yy * np.cos(a), period) < width
    new = guide.copy()
    box = new[y0:y0 + side, x0:x0 + side]
    m = chart[y0:y0 + side, x0:x0 + side]
    box[m] = np.where(stripes[:m.shape[0], :m.shape[1]][m], 0.0, 1.0)
    return new, (y0, x0, side)


def gradient_energy(texture: np.ndarray) -> np.ndarray:
    """(H, W) squared forward differences of ``texture`` (H, W, 3), summed over x, y and RGB."""
    return sum(np.square(np.diff(texture, axis=a, append=np.take(texture, [-1], axis=a)))
               for a in (0, 1)).sum(-1)


def border_ratios(texture: np.ndarray, previous: np.ndarray, region: np.ndarray,
                  chart: np.ndarray) -> tuple[float, float]:
    """The blend band's mean gradient energy (chart texels) ÷ the previous texture's there (1:
    the band adds no edges) and ÷ the touch-up's inside the region (the issue's "against the
    interior"; depends on what is painted where). ``region``: region.png (0.6 × the blend
    weight, 1 on the changed texels)."""
    g, g0 = gradient_energy(texture), gradient_energy(previous)
    inside = (region >= 0.6 - 0.5 / 255) & chart
    band = (region > 0) & ~inside & chart
    return (float(g[band].mean() / max(g0[band].mean(), 1e-12)),
            float(g[band].mean() / max(g[inside].mean(), 1e-12)))


def held_out_alignment(run_dir: Path, region: np.ndarray) -> float:
    m = evaluate_run(run_dir, 16, train_views=0, region=region)
    return float(m["heldout"].get("align_mean_deg", float("nan")))


def seed_means(runs: list[dict]) -> dict:
    """One table row from the per-seed rows of a share: the mean of every number, and the
    standard deviation over the seeds of each alignment (``align_*_sd``; 0 for one seed)."""
    row = {k: float(np.mean([r[k] for r in runs])) for k in runs[0] if k != "seed"}
    for k in ("align_touchup", "align_full"):
        if k in row:
            row[f"{k}_sd"] = float(np.std([r[k] for r in runs], ddof=1)) if len(runs) > 1 \
                else 0.0
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="scenes/spot/spot.xml")
    ap.add_argument("--style", default="scenes/styles/starry_night.jpg")
    ap.add_argument("--preset", default="preview")
    ap.add_argument("--out", default="out/touchup")
    ap.add_argument("--shares", type=float, nargs="+", default=[0.002, 0.02, 0.08],
                    help="shares of the chart whose guide lines are turned (the region, grown "
                         "by the loss's reach, is larger: run.json says how much)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0],
                    help="the touch-ups' and full reruns' seeds (the table shows means)")
    ap.add_argument("--reuse", action="store_true", help="keep finished runs in OUT")
    ap.add_argument("--touchup-steps", type=float, default=None,
                    help="the touch-ups' share of the iterations (default: the config's)")
    ap.add_argument("--touchup-crop", type=int, default=None,
                    help="the touch-ups' window parts in pixels (default: the config's)")
    ap.add_argument("--tag", default="", help="suffix of the touch-up folders (variants)")
    ap.add_argument("--no-full", action="store_true",
                    help="skip the full runs with the new guides (no alignment comparison)")
    args = ap.parse_args()
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    py = sys.executable
    cache = str(out / "cache")
    base = [py, "-m", "sb_mitsuba.cli", "run", args.scene, "--style", args.style, "--preset",
            args.preset, "--no-previews", "--cache", cache, "--force"]

    def run(name: str, cmd: list[str]) -> float:
        d = out / name
        info = d / "run.json"
        if args.reuse and info.is_file() and json.loads(info.read_text()).get("status") == "done":
            return json.loads((out / f"{name}.seconds").read_text())
        if name != "full":  # an edited guide's contour sets are new to a real cache
            made = (out / "full" / "run.json").stat().st_mtime
            for p in Path(cache).glob("contours-*.npz"):
                if p.stat().st_mtime > made:
                    p.unlink()
        rc, secs, _ = run_child(cmd, out / f"{name}.log")
        if rc != 0:
            raise SystemExit(f"{name} failed (exit {rc}); see {out / f'{name}.log'}")
        (out / f"{name}.seconds").write_text(json.dumps(secs))
        return secs

    choose_variant()
    scene = load_scene(args.scene)
    guide = scene.guide
    chart = chart_texels(scene.mesh, guide.shape)
    full_s = run("full", [*base, "--out", str(out / "full")])
    previous = load_image(out / "full" / "texture.png")
    rows = []
    for f in args.shares:
        new, box = edited_guide(guide, chart, f)
        gpath = out / f"guide_{f:g}.png"
        save_image(gpath, new)
        opts = [] if args.touchup_steps is None else ["--touchup-steps", str(args.touchup_steps)]
        opts += [] if args.touchup_crop is None else ["--touchup-crop", str(args.touchup_crop)]
        runs, pictured = [], None  # the first seed's touch-up and rerun make the picture
        for seed in args.seeds:
            tail = "" if seed == 0 else f"_s{seed}"
            name = f"touchup_{f:g}{args.tag}{tail}"
            secs = run(name, [py, "-m", "sb_mitsuba.cli", "touchup", str(out / "full"),
                              "--guide", str(gpath), "--out", str(out / name), "--no-previews",
                              "--force", "--seed", str(seed), *opts])
            if not (out / name / "run.json").is_file():  # the edit changed no contour field
                print(f"share {f:g}: nothing to do (see {out / f'{name}.log'})", flush=True)
                break
            info = json.loads((out / name / "run.json").read_text())
            region = load_image(out / name / "region.png", mode="gray")
            changed = region >= 0.99
            tex = load_image(out / name / "texture.png")
            band_prev, band_inside = border_ratios(tex, previous, region, chart)
            r = {"share": f, "seed": seed, "region": info["region"]["share"], "seconds": secs,
                 "of_full": secs / full_s, "band_vs_before": band_prev,
                 "band_vs_inside": band_inside,
                 "align_touchup": held_out_alignment(out / name, changed)}
            fname = None if args.no_full else f"full_{f:g}{tail}"
            if fname is not None:
                r["full_seconds"] = run(fname, [*base, "--guide", str(gpath), "--seed",
                                                str(seed), "--out", str(out / fname)])
                r["align_full"] = held_out_alignment(out / fname, changed)
            runs.append(r)
            pictured = pictured or (name, fname)
            print(json.dumps(r), flush=True)
        if not runs:
            continue
        rows.append(seed_means(runs))
        if f == max(args.shares):  # the largest edit makes the picture
            figure(out, new, box, *pictured)
    lines = [f"Full run: {full_s:.1f} s ({args.preset}, {Path(args.scene).name} × "
             f"{Path(args.style).name}). Seeds {' '.join(map(str, args.seeds))}: means over "
             "them (± the alignments' standard deviation).", "",
             "| edited | region | touch-up s | full rerun s | ratio | band ÷ before | "
             "band ÷ inside | align touch-up ° | align full rerun ° |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    nan = float("nan")
    for r in rows:
        rerun = r.get("full_seconds", nan)
        lines.append(f"| {r['share']:.1%} | {r['region']:.1%} | {r['seconds']:.1f} | "
                     f"{rerun:.1f} | {r['seconds'] / rerun:.2f} | {r['band_vs_before']:.2f} | "
                     f"{r['band_vs_inside']:.2f} | {r['align_touchup']:.1f} "
                     f"± {r['align_touchup_sd']:.1f} | {r.get('align_full', nan):.1f} "
                     f"± {r.get('align_full_sd', nan):.1f} |")
    text = "\n".join(lines)
    (out / f"touchup{args.tag}.md").write_text(text + "\n")
    print(text)


def figure(out: Path, guide: np.ndarray, box: tuple, touch: str, full: str | None) -> None:
    """OUT/touchup.png: crops of the new guide, the previous result, the touch-up and (if made)
    the full run with the new guide, and the touch-up's region, around the edited square."""
    y0, x0, side = box
    pad = side // 2
    h, w = guide.shape

    def crop(img: np.ndarray) -> np.ndarray:
        img = img if img.ndim == 3 else np.repeat(img[..., None], 3, -1)
        return img[max(0, y0 - pad):min(h, y0 + side + pad),
                   max(0, x0 - pad):min(w, x0 + side + pad)]

    tiles = [crop(guide), crop(load_image(out / "full" / "texture.png")),
             crop(load_image(out / touch / "texture.png"))]
    if full is not None:
        tiles.append(crop(load_image(out / full / "texture.png")))
    tiles.append(crop(load_image(out / touch / "region.png", mode="gray")))
    gap = np.ones((tiles[0].shape[0], 8, 3), np.float32)
    row = np.concatenate([x for t in tiles for x in (t, gap)][:-1], axis=1)
    save_image(out / "touchup.png", row)


if __name__ == "__main__":
    main()
