"""Do the strokes follow the guide, and is the texture as clean as the painting, where the answer
is known exactly? Stroke direction and texel noise on a flat UV plane with an analytic guide.

For docs/DESIGN.md's plane figures (the per-angle alignment error, offset and texel-noise
tables measured on the plane, and the plane crops). Run time: one full stylization per (angle,
method), about 2 min each at ``--preset preview`` on the 2-core CPU (nnfm runs once: it ignores
the guide).

The plane is a square with UVs = xy (``sb_mitsuba.scene.synthetic.plane_scene``), the guide straight
parallel lines at angle a (image frame: from +u towards +v, v down the texture; or concentric
circles), the style a bundled painting or a synthetic one with strokes at a known angle. Each run
prints, for the texture as written (``outputs.final_texture``):

* texel noise and structure (``evaluate.texture_metrics``) over the chart texels, beside the
  same figures of the style image magnified as much as its strokes are on the texture, and their
  ratios;
* the UV structure-tensor stroke orientation against the guide's analytic line direction
  (per-texel mean error, dominant offset in the guide's frame and its coherence);

and writes ``<out>/<tag>/texture.png`` and ``crop.png``: a 100 % crop of the texture beside the
painting's crop at the same magnification (and a 3× nearest-neighbour zoom, ``crop_x3.png``),
``<out>/<tag>/figures.json`` and ``<out>/summary.json``.

Usage (each run is a full stylization; keep them small on a CPU):

    python benchmarks/plane.py --style scenes/styles/starry_night.jpg --angles 30 \\
        --methods stylebrush nnfm --preset preview [--set key=value ...] --out out/plane
    python benchmarks/plane.py --style synthetic:0 ...   # synthetic strokes at 0°
    python benchmarks/plane.py --content flat ...        # a uniform grey plane: no content edges
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sb_mitsuba.config import make_config  # noqa: E402
from sb_mitsuba.evaluate import texture_metrics as tm  # noqa: E402
from sb_mitsuba.scene import synthetic  # noqa: E402
from sb_mitsuba.scene.imageio import load_image, save_image  # noqa: E402

CROP = 128


def load_style(spec: str) -> tuple[np.ndarray, str]:
    """``synthetic:<deg>`` → stroke_style at that angle; else an image file."""
    if spec.startswith("synthetic"):
        deg = float(spec.split(":")[1]) if ":" in spec else 0.0
        return synthetic.stroke_style((256, 256), deg), f"synthetic{deg:g}"
    return load_image(spec), Path(spec).stem


def _crop(img: np.ndarray, size: int, inside: np.ndarray | None = None) -> np.ndarray:
    """The centre ``size``² crop of ``img``, or the one inside the ``inside`` (h, w) bool mask
    nearest the centre (``texture_metrics.crop_origin``, as the close-up sheet crops a partial
    style)."""
    from sb_mitsuba.evaluate.texture_metrics import crop_origin

    s = min(size, *img.shape[:2])
    y, x = crop_origin(img.shape[:2], s, inside)
    return img[y:y + s, x:x + s]


def side_by_side(texture: np.ndarray, reference: np.ndarray, size: int = CROP,
                 reference_texels: np.ndarray | None = None) -> np.ndarray:
    """A 100 % crop of each, side by side with a 4-px white gap (H, 2s + 4, 3); the
    reference's from inside ``reference_texels`` (a partial style's mask) when given."""
    a, b = _crop(texture, size), _crop(reference, size, reference_texels)
    h = max(a.shape[0], b.shape[0])
    out = np.ones((h, a.shape[1] + b.shape[1] + 4, 3), np.float32)
    out[:a.shape[0], :a.shape[1]] = a
    out[:b.shape[0], a.shape[1] + 4:] = b
    return out


def measure(scene, texture: np.ndarray, style: np.ndarray, cfg, frags, guide_angle,
            used: np.ndarray | None = None) -> dict:
    """Noise and alignment figures of a result texture on a scene (see the module docstring),
    the reference painting at the texture's magnification and, for a partial style, the
    reference texels it is measured over (else None)."""
    from sb_mitsuba.style.style import Style, prepare_style

    mask = tm.chart_mask(scene.mesh, texture.shape[:2])
    if used is not None:
        from sb_mitsuba.scene.imageio import resize_image

        mask &= resize_image(used, texture.shape[:2], nearest=True)
    m = tm.texels_per_pixel(frags, texture.shape[:2])
    ref = tm.magnified_style(tm.style_as_seen(style, cfg.style_size, cfg.style_upscale), m)
    # a partial style (style_min_contrast) is measured against the part it imitates
    part = prepare_style(Style(style), cfg)[0].mask
    ref_texels = tm.reference_mask(ref.shape[:2], part)
    out = {"texels_per_pixel": m, **tm.noise_report(texture, mask, ref, ref_texels)}
    if guide_angle is not None:
        out.update(tm.alignment_report(texture, mask, guide_angle, sigma=max(2.0, 2.0 * m)))
    return out, ref, (ref_texels if part is not None else None)


#: Content textures of the plane: ``blobs`` (the default, ``synthetic.plane_scene``'s smooth
#: colour blobs, whose borders the result keeps as colour edges) or ``flat`` (uniform grey: no
#: content edges, so every oriented texel of the result is a stroke).
CONTENTS = ("blobs", "flat")


def run_one(method: str, angle: float | None, style: np.ndarray, cfg, out: Path,
            cache: Path, guide_size: int, content: str = "blobs", period: float = 24.0,
            undirected: dict | None = None) -> dict:
    """One run (or, for ``nnfm`` when ``undirected`` holds an earlier nnfm run of this
    invocation, that run's texture measured against this angle: nnfm ignores the guide, so its
    texture is the same at every angle; ``undirected`` is filled on the first nnfm run)."""
    from sb_mitsuba.optim.optimize import Style, stylize
    from sb_mitsuba.outputs.outputs import final_texture
    from sb_mitsuba.render.fragments import render_fragments

    if angle is None:
        guide = synthetic.circle_guide(guide_size, period)
        gangle = synthetic.circle_angles(guide_size)
    else:
        guide, gangle = synthetic.line_guide(guide_size, angle, period), math.radians(angle)
    flat = np.full((*guide.shape, 3), 0.5, np.float32) if content == "flat" else None
    scene = synthetic.plane_scene(guide, flat)
    c = cfg.replace(method=method)
    if method == "nnfm" and undirected:
        tex, frags, seconds = undirected["tex"], undirected["frags"], 0.0
    else:
        t0 = time.perf_counter()
        res = stylize(scene, [Style(style)], c, cache_dir=cache)
        seconds = time.perf_counter() - t0
        tex = final_texture(res.texture, res.used, scene.texture.shape[:2])
        frags = render_fragments(scene.mesh, res.views, cache_dir=cache)
        if method == "nnfm" and undirected is not None:
            undirected.update(tex=tex, frags=frags)
    fig, ref, ref_texels = measure(scene, tex, style, c, frags, gangle)
    fig["seconds"] = seconds
    out.mkdir(parents=True, exist_ok=True)
    save_image(out / "texture.png", tex)
    pair = side_by_side(tex, ref, reference_texels=ref_texels)
    save_image(out / "crop.png", pair)
    save_image(out / "crop_x3.png", pair.repeat(3, 0).repeat(3, 1))
    (out / "figures.json").write_text(json.dumps(fig, indent=1))
    return fig


VARIANTS = ("ss2", "frontal", "roll")
#: Config overrides that restore the optimizer as it was before the clean-texture work.
LEGACY = {"texel_density": False, "view_weight_cos": 0.0, "widen_guide": False,
          "optimizer": "adam"}


def apply_variants(names: list[str], mesh_holder: dict) -> None:
    """Diagnostic variants patched into the optimizer (the fixes themselves are config fields:
    texel_density, view_weight_cos, widen_guide, optimizer; ``--legacy`` turns them all off):

    ss2: the fragment render 2×2-supersampled (fragments at 2R, box-averaged);
    frontal: only the views that see the plane within 53° of its normal;
    roll: every training camera rolled about its axis by a random angle (seeded), so the
    screen's pixel axes are not the texture's axes in every view (the training cameras all
    have world y up: on the plane, screen x always runs along u).
    """
    from sb_mitsuba.optim import optimize as O

    base_render = O._render
    sscache: dict = {}

    def render(cfg, data, tex, view, step, renderer, win=None):
        if "ss2" not in names:
            return base_render(cfg, data, tex, view, step, renderer, win)
        from sb_mitsuba.render.fragments import render_fragments
        from sb_mitsuba.render.render import render_from_fragments

        key = id(data)
        if key not in sscache:
            sscache[key] = render_fragments(mesh_holder["mesh"], data.views.with_resolution(
                2 * data.views.resolution), cache_dir=mesh_holder["cache"])
        fr = sscache[key]
        hi = render_from_fragments(tex, fr.uv(view), fr.mask(view), 0.0)
        cov = fr.mask(view).float()
        r = data.views.resolution
        hi = hi.reshape(r, 2, r, 2, 3).mean((1, 3))
        cov = cov.reshape(r, 2, r, 2).mean((1, 3))
        out = hi + (1 - cov)[..., None] * O.BACKGROUND
        return out if win is None else out[win]

    if "ss2" in names:
        O._render = render
    if "frontal" in names or "roll" in names:
        from sb_mitsuba.optim import precompute as P
        from sb_mitsuba.scene.views import Views, _rolled_ups

        base_views = P.make_views

        def make_views(vertices, n=250, resolution=0, **kw):
            v = base_views(vertices, n, resolution, **kw)
            d = v.origins - v.center
            if "roll" in names:
                dirs = d / np.linalg.norm(d, axis=1, keepdims=True)
                roll = np.random.default_rng(0).uniform(0.0, 360.0, len(dirs))
                v = Views(v.origins, _rolled_ups(dirs, roll), v.center, v.fov, v.resolution)
            if "frontal" in names:
                v = v.subset(np.flatnonzero(np.abs(d[:, 2]) / np.linalg.norm(d, axis=1) > 0.6))
            return v

        P.make_views = make_views


def parse_overrides(items: list[str]) -> dict:
    """``["key=value", ...]`` → config overrides (int, float, true/false or the string)."""
    over = {}
    for kv in items:
        k, v = kv.split("=", 1)
        for conv in (int, float):
            try:
                v = conv(v)
                break
            except ValueError:
                pass
        if v in ("true", "false"):
            v = v == "true"
        over[k] = v
    return over


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--style", default="scenes/styles/starry_night.jpg")
    p.add_argument("--angles", nargs="+", default=["30"],
                   help="line angles in degrees, or 'circles'")
    p.add_argument("--methods", nargs="+", default=["stylebrush", "nnfm"])
    p.add_argument("--preset", default="preview")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="config overrides (int/float/str parsed)")
    p.add_argument("--guide-size", type=int, default=0, help="guide/texture size; 0 = "
                   "texture_size")
    p.add_argument("--variant", nargs="*", default=[], choices=VARIANTS)
    p.add_argument("--legacy", action="store_true", help="turn the clean-texture fixes off "
                   f"({', '.join(f'{k}={v}' for k, v in LEGACY.items())}), before --set")
    p.add_argument("--content", default="blobs", choices=CONTENTS,
                   help="the plane's content texture (default: smooth colour blobs)")
    p.add_argument("--period", type=float, default=24.0,
                   help="guide line spacing in texels of the guide (default 24: about 3 "
                        "rendered pixels at --preset preview, finer than the views resolve; "
                        "docs/DESIGN.md 'The guide aliased')")
    p.add_argument("--out", default="out/plane")
    p.add_argument("--reuse", action="store_true",
                   help="take a directed run's figures from <out>/<tag>/figures.json when it "
                        "exists (an earlier invocation with the same settings)")
    p.add_argument("--cache", default=str(ROOT / ".cache" / "sb_mitsuba"))
    a = p.parse_args(argv)
    over = parse_overrides(a.set)
    cfg = make_config(a.preset, **({**LEGACY, **over} if a.legacy else over))
    style, sname = load_style(a.style)
    size = a.guide_size or cfg.texture_size or 512
    holder = {"mesh": synthetic.plane_mesh(), "cache": Path(a.cache)}
    apply_variants(a.variant, holder)
    rows = []
    undirected: dict = {}  # the one nnfm run, measured at every angle
    errs: dict[str, list[float]] = {}  # method → error per angle
    for ang in a.angles:
        angle = None if ang == "circles" else float(ang)
        for meth in a.methods:
            tag = (f"{sname}_{ang}_{meth}" + "".join(f"+{v}" for v in a.variant)
                   + ("+legacy" if a.legacy else "")
                   + ("" if a.content == "blobs" else f"+{a.content}")
                   + ("" if a.period == 24 else f"+p{a.period:g}"))
            done = Path(a.out) / tag / "figures.json"
            if a.reuse and meth != "nnfm" and done.exists():
                fig = json.loads(done.read_text())
            else:
                fig = run_one(meth, angle, style, cfg, Path(a.out) / tag, Path(a.cache), size,
                              a.content, period=a.period, undirected=undirected)
            rows.append((tag, fig))
            errs.setdefault(meth, []).append(fig["error_deg"])
            print(f"{tag:40s} noise {fig['noise']:.4f} (painting {fig['ref_noise']:.4f}, ratio "
                  f"{fig['noise_ratio']:.2f})  structure {fig['structure']:.2f} (painting "
                  f"{fig['ref_structure']:.2f}, ratio {fig['structure_ratio']:.2f})  "
                  f"err {fig['error_deg']:.1f}°  offset {fig['offset_deg']:+.1f}° coh "
                  f"{fig['coherence']:.3f}  m {fig['texels_per_pixel']:.2f}  "
                  f"{fig['seconds']:.0f} s", flush=True)
    means = {m: float(np.mean(e)) for m, e in errs.items()}
    print("mean error: " + ", ".join(f"{m} {e:.1f}°" for m, e in means.items())
          + ("" if not {"stylebrush", "nnfm"} <= set(means) else
             f"  (stylebrush / nnfm {means['stylebrush'] / means['nnfm']:.2f})"), flush=True)
    Path(a.out).mkdir(parents=True, exist_ok=True)
    (Path(a.out) / "summary.json").write_text(json.dumps(
        {"argv": sys.argv[1:] if argv is None else argv, "config": cfg.to_dict(),
         "rows": dict(rows)}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
