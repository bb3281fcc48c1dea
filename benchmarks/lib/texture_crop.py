"""``figures.py texture-crop``: a 100 % crop of a run's texture beside the painting's crop at the
same magnification.

    python benchmarks/figures.py texture-crop out/demo --out docs/images/texture_crop.png \
        [--size 160]

Reads the run folder (run.json, texture.png), renders (or loads from the cache) the fragments of
the run's training views, measures the texels per rendered pixel m, and writes the texture's
crop (the window of ``--size`` texels with the most chart texels) beside the style image as the
loss saw it magnified by m, both at 100 %; prints ``texture_metrics.texture_quality``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def best_window(mask: np.ndarray, size: int, stride: int = 16) -> tuple[int, int]:
    """Top-left (row, col) of the size × size window with the most True texels."""
    c = np.pad(mask.astype(np.int64).cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    h, w = mask.shape
    best, at = -1, (0, 0)
    for y in range(0, max(1, h - size + 1), stride):
        for x in range(0, max(1, w - size + 1), stride):
            s = c[y + size, x + size] - c[y, x + size] - c[y + size, x] + c[y, x]
            if s > best:
                best, at = s, (y, x)
    return at


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir")
    p.add_argument("--out", required=True)
    p.add_argument("--size", type=int, default=160)
    p.add_argument("--cache", default=str(ROOT / ".cache" / "sb_mitsuba"))


def run(a: argparse.Namespace) -> int:
    from sb_mitsuba.config import Config
    from sb_mitsuba.evaluate import texture_metrics as tm
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.render.variant import choose_variant
    from sb_mitsuba.scene.imageio import load_image, save_image
    from sb_mitsuba.scene.scene import load_scene
    from sb_mitsuba.scene.views import make_views

    choose_variant()
    run = Path(a.run_dir)
    info = json.loads((run / "run.json").read_text())
    cfg = Config(**info["config"])
    inv = info.get("invocation", {})
    scene = load_scene(inv.get("scene") or inv.get("mesh"))
    tex = load_image(run / "texture.png")
    style = load_image((inv.get("style") or info.get("styles"))[0])
    views = make_views(scene.mesh.vertices, cfg.n_views, cfg.render_size)
    frags = render_fragments(scene.mesh, views, cache_dir=a.cache)
    q = tm.texture_quality(scene.mesh, tex, [style], frags, cfg.style_size,
                           upscale=cfg.style_upscale)
    ref = tm.magnified_style(tm.style_as_seen(style, cfg.style_size, cfg.style_upscale),
                             q["texels_per_pixel"])
    mask = tm.chart_mask(scene.mesh, tex.shape[:2])
    s = a.size
    y, x = best_window(mask, s)
    ry, rx = max(0, (ref.shape[0] - s) // 2), max(0, (ref.shape[1] - s) // 2)
    out = np.ones((s, 2 * s + 4, 3), np.float32)
    out[:, :s] = tex[y:y + s, x:x + s]
    r = ref[ry:ry + s, rx:rx + s]
    out[:r.shape[0], s + 4:s + 4 + r.shape[1]] = r
    save_image(a.out, out)
    print(json.dumps({"run": str(run), "crop_at": [int(y), int(x)], **q}, indent=1))
    return 0
