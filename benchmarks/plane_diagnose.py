"""Why strokes align only weakly on the plane: the ceiling of the UV metric and the chosen
neighbours' own stroke angles (issue 12; docs/DESIGN.md, "Local alignment").

    python benchmarks/plane_diagnose.py ceiling scenes/styles/*.jpg [--style-size 384]
    python benchmarks/plane_diagnose.py neighbours \\
        out/plane/starry_night_30_stylebrush/texture.png --angle 30 \\
        --style scenes/styles/starry_night.jpg --preset preview [--set key=value ...]
    python benchmarks/plane_diagnose.py regions \
        out/plane/starry_night_30_stylebrush/texture.png --angle 30 [--sigma 14.4]

``ceiling``: per style (at ``style_size``), the per-pixel disagreement between the ETF the
dictionary's labels come from and the structure-tensor orientation at σ px (the UV metric's
scale: σ = 2 m texels on a texture whose strokes are magnified m×): what a result made of
perfectly placed style patches would score; and the same over the pixels that pass the
dictionary's stroke check (``dictionary.stroke_agreement``).

``neighbours``: for a result texture of ``benchmarks/plane.py`` (lines at ``--angle``), every
4th training view of the finest scale: the stroke angle of the dictionary features the
restricted search chooses (structure tensor σ = 2 px of the style at the feature's cell,
rotated with it: the dictionary's bookkeeping replayed) against the query's set, and the set
the render's features would fall in without the restriction. Views with a footprint cosine
under 0.3 are left out, as the optimizer weights them out.

``guide``: the guidance itself, without any optimization: for every training view of the
finest scale (footprint cosine ≥ 0.3), each guided pixel's angle-set centre mapped back into the
texture through the fragments' UV Jacobian, against the lines' analytic angle: the signed
mean (the bias a perfectly obedient optimizer would inherit) and the mean absolute error, in
the texture's frame.

``regions``: the UV metric's per-texel error of a result texture split by the texture's colour
(blue: B − R > 0.15; yellow: R > 0.5 and B < 0.5; dark: mean < 0.25), each class's share of
the chart (the plane without its 20-texel border) and its mean error (σ: 2 m texels, 14.4 at
``--preset preview``).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sb_mitsuba import synthetic  # noqa: E402
from sb_mitsuba.config import make_config  # noqa: E402
from sb_mitsuba.evaluate import texture_metrics as tm  # noqa: E402
from sb_mitsuba.flow.etf import angle_sets, edge_tangent_flow, set_angles  # noqa: E402
from sb_mitsuba.scene.color import to_gray  # noqa: E402
from sb_mitsuba.scene.imageio import load_image, resize_image  # noqa: E402
from sb_mitsuba.style.dictionary import (  # noqa: E402
    STROKE_SIGMA,
    _rotation,
    cell_labels,
    rotate_image,
    stroke_agreement,
)


def style_angles(img: np.ndarray, radius: int, iterations: int) -> torch.Tensor:
    """(H, W) float32 ETF angle of a style image (H, W, 3)."""
    a, _ = edge_tangent_flow(to_gray(torch.from_numpy(np.ascontiguousarray(img))), radius=radius,
                             iterations=iterations)
    return torch.as_tensor(a)


def ceiling(paths: list[str], style_size: int) -> None:
    for p in paths:
        img = tm.style_as_seen(load_image(p), style_size)
        inner = np.zeros(img.shape[:2], bool)
        inner[8:-8, 8:-8] = True
        gray = to_gray(torch.from_numpy(img))
        row = []
        for radius, iters in ((10, 10), (5, 5)):
            etf = style_angles(img, radius, iters)
            for s in (1.0, 2.0, 4.0):
                r = tm.alignment_report(img, inner, etf.numpy(), sigma=s)
                row.append(f"ETF r{radius} σ={s:g}: {r['error_deg']:.1f}°")
        etf = style_angles(img, 10, 10)
        theta, _ = tm.uv_orientation(img, np.ones(img.shape[:2], bool), STROKE_SIGMA)
        err = tm.axial_difference_deg(theta, etf.numpy())
        for check in (10.0, 15.0, 20.0):
            ok = stroke_agreement(gray, etf, check).numpy()
            row.append(f"check {check:g}°: keeps {ok.mean():.0%}, {err[ok].mean():.1f}°")
        print(f"{Path(p).stem} {img.shape[1]}x{img.shape[0]}: " + "; ".join(row), flush=True)


def dictionary_stroke_angles(img_s: np.ndarray, d, cfg) -> np.ndarray:
    """(N,) radians: the structure-tensor stroke angle of each feature of dictionary ``d`` built
    from ``img_s`` with ``cfg``, in the dictionary's row order (build_dictionary's layout)."""
    etf = style_angles(img_s, cfg.style_etf_radius, cfg.style_etf_iterations)
    sets = angle_sets(etf, tau_deg=cfg.tau).long()
    gray = to_gray(torch.from_numpy(np.ascontiguousarray(img_s)))
    agree = (stroke_agreement(gray, etf, cfg.style_stroke_check)
             if cfg.style_stroke_check > 0 else None)
    theta, _ = tm.uv_orientation(img_s, np.ones(img_s.shape[:2], bool), STROKE_SIGMA)
    theta = torch.from_numpy(theta)
    n, tau, dd = cfg.n_sets, cfg.tau, cfg.feature_downsample
    valid = torch.ones(sets.shape, dtype=torch.bool)
    rots = [_rotation(sets, valid, k, tau, dd, agree) for k in range(n)]
    counts = sum(torch.bincount(r.sets, minlength=n) for r in rots)
    if not torch.equal(counts, d.counts.cpu()):
        raise SystemExit("the dictionary's layout could not be replayed")
    filled = torch.cumsum(counts, 0) - counts
    out = torch.empty(int(counts.sum()))
    for rot in rots:
        lab = rotate_image(theta[None], rot.k * tau, "nearest", rot.size)[0]
        cells = (rot.size[0] // dd, rot.size[1] // dd)
        a = (cell_labels(lab, cells)[rot.keep] - math.radians(rot.k * tau)) % math.pi
        order = torch.argsort(rot.sets, stable=True)
        c_k = torch.bincount(rot.sets, minlength=n)
        rank = torch.arange(order.numel()) - (torch.cumsum(c_k, 0) - c_k)[rot.sets[order]]
        dest = torch.empty_like(order)
        dest[order] = filled[rot.sets[order]] + rank
        out[dest] = a
        filled += c_k
    return out.numpy()


def neighbours(texture: str, angle: float, style_path: str, preset: str, over: dict) -> None:
    from sb_mitsuba.optim.optimize import Style
    from sb_mitsuba.optim.precompute import prepare
    from sb_mitsuba.precision import vgg_dtype
    from sb_mitsuba.render.footprint import footprint_cosine
    from sb_mitsuba.render.render import BACKGROUND, render_from_fragments
    from sb_mitsuba.render.variant import choose_variant
    from sb_mitsuba.style.features import feature_grid_labels, feature_grid_mask, get_extractor
    from sb_mitsuba.style.loss import nnfm_loss
    from sb_mitsuba.style.style import prepare_style

    choose_variant()
    cfg = make_config(preset, **over)
    scene = synthetic.plane_scene(synthetic.line_guide(cfg.texture_size, angle))
    style = load_image(style_path)
    scales, _, _ = prepare(scene, [Style(style)], cfg, cache_dir=ROOT / ".cache" / "sb_mitsuba")
    data, d = scales[-1], scales[-1].dictionaries[0]
    img_s = prepare_style(Style(style), cfg)[1][-1][0]
    strokes = dictionary_stroke_angles(img_s, d, cfg)
    centres = set_angles(cfg.tau).numpy()
    labels = d.sets.cpu().numpy()
    e = tm.axial_difference_deg(strokes, centres[labels])
    print(f"dictionary: {len(labels)} features; stroke angle vs set: mean {e.mean():.1f}°, "
          f"median {np.median(e):.1f}°, {np.mean(e > 30):.0%} beyond 30°")
    tex = torch.from_numpy(np.ascontiguousarray(resize_image(load_image(texture),
                                                             data.tex_shape), np.float32))
    ex = get_extractor("cpu", cfg.feature_downsample, vgg_dtype(cfg.vgg_precision, "cpu"))
    dd, frags, rows = cfg.feature_downsample, data.fragments, []
    for v in range(0, len(data.views), 4):
        mask = frags.mask(v)
        cos = footprint_cosine(frags.uv(v).numpy(), mask.numpy(), data.tex_shape)
        cos = feature_grid_labels(torch.from_numpy(np.round(cos * 1000).astype(np.int64)), dd)
        sets = feature_grid_labels(data.sets[v].long(), dd)
        keep = feature_grid_mask(mask, dd) & (sets >= 0) & (cos >= 300)
        if int(keep.sum()) < 50:
            continue
        img = render_from_fragments(tex, frags.uv(v), mask, BACKGROUND, **data.sampling)
        with torch.no_grad():
            f = ex(img.permute(2, 0, 1)[None], keep)
            _, idx = nnfm_loss(f, sets[keep], d, return_indices=True)
            _, free = nnfm_loss(f, sets[keep], d, directional=False, return_indices=True)
        q = centres[sets[keep].numpy()]
        rows.append((float(tm.axial_difference_deg(strokes[idx.numpy()], q).mean()),
                     float(tm.axial_difference_deg(centres[labels[idx.numpy()]], q).mean()),
                     float(tm.axial_difference_deg(centres[labels[free.numpy()]], q).mean())))
        print(f"view {v:3d} ({int(keep.sum())} cells): chosen strokes {rows[-1][0]:.1f}° off "
              f"the query's set (their labels {rows[-1][1]:.1f}°); unrestricted neighbours' "
              f"sets {rows[-1][2]:.1f}° off", flush=True)
    m = np.mean(rows, 0)
    print(f"mean over {len(rows)} views: chosen strokes {m[0]:.1f}°, labels {m[1]:.1f}°, "
          f"unrestricted sets {m[2]:.1f}°")


def guide(angle: float, preset: str, over: dict, period: float = 24.0) -> None:
    from sb_mitsuba.optim.optimize import Style
    from sb_mitsuba.optim.precompute import prepare
    from sb_mitsuba.render.footprint import footprint_cosine, uv_jacobian
    from sb_mitsuba.render.variant import choose_variant

    choose_variant()
    # wu2019 prepares the same guidance as stylebrush without building a style dictionary.
    cfg = make_config(preset, **over).replace(method="wu2019")
    scene = synthetic.plane_scene(synthetic.line_guide(cfg.texture_size, angle, period))
    style = np.full((64, 64, 3), 0.5, np.float32)
    scales, _, _ = prepare(scene, [Style(style)], cfg, cache_dir=ROOT / ".cache" / "sb_mitsuba")
    data = scales[-1]
    centres = set_angles(cfg.tau).numpy()
    a = math.radians(angle)
    signed, absolute, weights = [], [], []
    for v in range(len(data.views)):
        uv, mask = data.fragments.uv(v).numpy(), data.fragments.mask(v).numpy()
        cos = footprint_cosine(uv, mask, data.tex_shape)
        jac, measured = uv_jacobian(uv, mask, data.tex_shape)
        sets = data.sets[v].numpy().astype(np.int64)
        keep = measured & (sets >= 0) & (cos >= 0.3)
        if keep.sum() < 100:
            continue
        th = centres[sets[keep]]
        # the set centre's screen direction (x right, y down) mapped into the texture: J·s
        s_xy = np.stack([np.cos(th), np.sin(th)], -1)
        t = np.einsum("nij,nj->ni", jac[keep], s_xy)
        psi = np.arctan2(t[:, 1], t[:, 0])
        d = np.degrees(np.mod(psi - a + math.pi / 2, math.pi) - math.pi / 2)
        signed.append(float(d.mean()))
        absolute.append(float(np.abs(d).mean()))
        weights.append(int(keep.sum()))
        print(f"view {v:3d} ({weights[-1]} px, cos {np.median(cos[keep]):.2f}): signed "
              f"{signed[-1]:+.1f}°, |error| {absolute[-1]:.1f}°", flush=True)
    wt = np.asarray(weights, np.float64)
    print(f"lines at {angle:g}°, {len(wt)} views: guide bias {np.average(signed, weights=wt):+.1f}°"
          f", mean |error| {np.average(absolute, weights=wt):.1f}° (pixel-weighted)")


def regions(texture: str, angle: float, sigma: float) -> None:
    from sb_mitsuba.scene.imageio import load_image

    t = load_image(texture)[..., :3]
    m = np.zeros(t.shape[:2], bool)
    m[20:-20, 20:-20] = True
    theta, _ = tm.uv_orientation(t, m, sigma)
    err = tm.axial_difference_deg(theta, np.full(m.shape, math.radians(angle)))
    lum = t.mean(-1)
    print(f"all: {err[m].mean():.1f}°")
    for name, sel in (("blue", t[..., 2] - t[..., 0] > 0.15),
                      ("yellow", (t[..., 0] > 0.5) & (t[..., 2] < 0.5)), ("dark", lum < 0.25)):
        sel = sel & m
        print(f"{name}: {sel.sum() / m.sum():.0%} of the texels, error {err[sel].mean():.1f}°")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("ceiling")
    c.add_argument("styles", nargs="+")
    c.add_argument("--style-size", type=int, default=384)
    n = sub.add_parser("neighbours")
    n.add_argument("texture")
    n.add_argument("--angle", type=float, required=True)
    n.add_argument("--style", required=True)
    n.add_argument("--preset", default="preview")
    n.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    r = sub.add_parser("regions")
    r.add_argument("texture")
    r.add_argument("--angle", type=float, required=True)
    r.add_argument("--sigma", type=float, default=14.4)
    g = sub.add_parser("guide")
    g.add_argument("--angle", type=float, required=True)
    g.add_argument("--preset", default="preview")
    g.add_argument("--period", type=float, default=24.0, help="line spacing in texels")
    g.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE")
    a = p.parse_args(argv)
    if a.cmd == "guide":
        from plane import parse_overrides  # benchmarks/plane.py

        guide(a.angle, a.preset, parse_overrides(a.set), a.period)
    elif a.cmd == "ceiling":
        ceiling(a.styles, a.style_size)
    elif a.cmd == "regions":
        regions(a.texture, a.angle, a.sigma)
    else:
        from plane import parse_overrides  # benchmarks/plane.py

        neighbours(a.texture, a.angle, a.style, a.preset, parse_overrides(a.set))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
