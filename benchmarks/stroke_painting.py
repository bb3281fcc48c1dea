"""A painting with detail at a high resolution: brush strokes with bristle streaks, made here.

Issue 32 asks whether a style given above ``style_size`` gives a texture more detail than the
same painting at 512 px. Every painting in scenes/styles and ../shared/data is at most 512 px a
side, and nothing can be downloaded, so this script paints one: strokes laid along the swirls of
*The Starry Night* (the structure tensor of scenes/styles/starry_night.jpg, enlarged), coloured
from it, each a band of bristle streaks (1.5-3 px apart at the full size) that fade out along
the stroke. At ``--side`` px (default 2048) the streaks are there; downscaled to 512 px they are
gone, so the two files are one painting at two resolutions.

    python benchmarks/stroke_painting.py --out out/hires [--side 2048] [--strokes 7000] \
        [--copies 512 912]

Writes ``OUT/strokes_<side>.png`` and ``OUT/strokes_<n>.png`` for each ``--copies`` n (the
painting area-downscaled to n px a side: 512, the size of the bundled paintings, and 912, as
the ``detail`` preset takes a larger one) and prints their paths. Deterministic (fixed seed);
23 s at 2048 px on 2 Zen 5 cores.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def flow_field(grey: np.ndarray, sigma: float) -> np.ndarray:
    """(H, W) stroke angle in radians: along the edges of ``grey`` (H, W) float, the dominant
    orientation of its structure tensor smoothed by ``sigma`` px (across the gradient)."""
    from skimage.feature import structure_tensor

    arr, arc, acc = structure_tensor(grey, sigma=sigma, order="rc")
    theta = 0.5 * np.arctan2(2 * arc, acc - arr)  # the gradient's axis (x = cols, y = rows)
    return theta + np.pi / 2


def trace(theta: np.ndarray, y: float, x: float, length: float, step: float) -> np.ndarray:
    """(n, 2) points (y, x) of a stroke's centre line from (y, x) along ``theta`` for
    ``length`` px in steps of ``step``, keeping its heading (the field is axial)."""
    h, w = theta.shape
    pts = [(y, x)]
    dy, dx = None, None
    for _ in range(max(1, int(length / step))):
        t = theta[int(np.clip(y, 0, h - 1)), int(np.clip(x, 0, w - 1))]
        ny, nx = np.sin(t), np.cos(t)
        if dy is not None and ny * dy + nx * dx < 0:
            ny, nx = -ny, -nx
        dy, dx = ny, nx
        y, x = y + step * dy, x + step * dx
        pts.append((y, x))
    return np.asarray(pts)


def paint_stroke(canvas: np.ndarray, pts: np.ndarray, half_width: float, colour: np.ndarray,
                 rng: np.random.Generator) -> None:
    """Composite one stroke onto ``canvas`` (H, W, 3) float in place: a band of ``half_width``
    px around the polyline ``pts`` (n, 2), its colour modulated across the band by bristle
    streaks, each streak running out at its own length, soft at the edges."""
    h, w = canvas.shape[:2]
    pad = half_width + 2
    y0, x0 = np.floor(pts.min(0) - pad).astype(int)
    y1, x1 = np.ceil(pts.max(0) + pad).astype(int)
    y0, x0, y1, x1 = max(y0, 0), max(x0, 0), min(y1, h), min(x1, w)
    if y1 <= y0 or x1 <= x0:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    p = np.stack([yy.ravel(), xx.ravel()], 1)                       # (k, 2)
    a, b = pts[:-1], pts[1:]                                        # (n, 2) segments
    ab = b - a
    seg = np.maximum((ab ** 2).sum(1), 1e-6)
    u = np.clip(((p[:, None] - a[None]) * ab[None]).sum(2) / seg[None], 0, 1)  # (k, n)
    near = a[None] + u[..., None] * ab[None]
    d2 = ((p[:, None] - near) ** 2).sum(2)
    j = d2.argmin(1)
    k = np.arange(len(p))
    d = np.sqrt(d2[k, j])
    off = p - near[k, j]
    cross = ab[j, 0] * off[:, 1] - ab[j, 1] * off[:, 0]             # which side of the line
    across = np.sign(cross) * d / half_width                        # -1 .. 1 across the band
    lens = np.sqrt(seg)
    along = (np.concatenate([[0], np.cumsum(lens)])[j] + u[k, j] * lens[j]) / lens.sum()
    # bristles: a random profile across the band, 1.5-3 px per streak at the full size
    n_br = max(3, int(2 * half_width / rng.uniform(1.5, 3.0)))
    prof = rng.normal(0, 1, n_br)
    ends = rng.uniform(0.55, 1.0, n_br)                             # where each bristle runs dry
    pos = np.clip((across + 1) / 2 * n_br, 0, n_br - 1e-3)
    i = pos.astype(int)
    streak = prof[i]
    dry = along > ends[i]
    edge = np.clip((1 - np.abs(across)) * half_width, 0, 1)         # a one-pixel soft edge
    start = np.clip(along * lens.sum() / 2.0, 0, 1)
    alpha = (edge * start * ~dry * (np.abs(across) <= 1)).reshape(yy.shape)
    shade = (1 + 0.16 * streak - 0.12 * along).reshape(yy.shape)[..., None]
    col = np.clip(colour[None, None] * shade + 0.03 * streak.reshape(yy.shape)[..., None], 0, 1)
    region = canvas[y0:y1, x0:x1]
    region += alpha[..., None] * (col - region)


def paint(source: np.ndarray, side: int, n_strokes: int, seed: int = 0) -> np.ndarray:
    """A painting (H, W, 3) float32 in [0, 1], long side ``side`` px, of ``n_strokes`` strokes
    along and coloured from ``source`` (h, w, 3) float (its layout, enlarged)."""
    from sb_mitsuba.scene.imageio import resize_image

    h, w = source.shape[:2]
    s = side / max(h, w)
    H, W = round(h * s), round(w * s)
    big = resize_image(source.astype(np.float32), (H, W))
    theta = flow_field(big.mean(2), sigma=6 * s)
    rng = np.random.default_rng(seed)
    canvas = resize_image(resize_image(big, (h // 4, w // 4)), (H, W))  # a blurred ground
    unit = side / 512                                              # px per px of a 512 px copy
    for r in np.linspace(1.0, 0.5, n_strokes):                      # large strokes first
        y, x = rng.uniform(0, H), rng.uniform(0, W)
        hw = r * rng.uniform(2.0, 4.0) * unit                       # 2-4 px at 512 px
        pts = trace(theta, y, x, length=hw * rng.uniform(4, 9), step=max(2.0, hw / 2))
        c = big[int(np.clip(y, 0, H - 1)), int(np.clip(x, 0, W - 1))]
        colour = np.clip(c * rng.uniform(0.85, 1.15) + rng.normal(0, 0.03, 3), 0, 1)
        paint_stroke(canvas, pts, hw, colour, rng)
    return np.clip(canvas, 0, 1).astype(np.float32)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--side", type=int, default=2048)
    ap.add_argument("--strokes", type=int, default=7000)
    ap.add_argument("--copies", type=int, nargs="*", default=[512, 912])
    ap.add_argument("--source", type=Path, default=ROOT / "scenes/styles/starry_night.jpg")
    args = ap.parse_args(argv)
    from sb_mitsuba.scene.imageio import load_image, resize_image, save_image

    img = paint(load_image(args.source), args.side, args.strokes)
    args.out.mkdir(parents=True, exist_ok=True)
    big = args.out / f"strokes_{args.side}.png"
    save_image(big, img)
    print(big)
    h, w = img.shape[:2]
    for n in args.copies:
        s = n / max(h, w)
        print(save_image(args.out / f"strokes_{n}.png",
                         resize_image(img, (round(h * s), round(w * s)))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
