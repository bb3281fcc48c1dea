"""``figures.py crops``: the same 100 % crop of several runs' textures (or any images) side by
side, for a figure.

    python benchmarks/figures.py crops A/texture.png B/texture.png --box 350 700 750 1100 \\
        --out docs/images/rarely_seen.png [--zoom 1]

``--box x0 y0 x1 y1`` in pixels of the first image (the others are resized to its size first,
nearest, so the crop shows the same texels; with ``--own-pixels`` each image is cut at the box
in its own pixels, unresized: a texture beside a painting at another size); ``--zoom`` magnifies
the crops (nearest) so a texel is visible as such. A 4-pixel white gap separates the crops.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def crops(images: list[np.ndarray], box: tuple[int, int, int, int], zoom: int = 1,
          gap: int = 4, own_pixels: bool = False) -> np.ndarray:
    """(h, n·w + gaps, 3) float: ``box`` of each (H, W, 3) image, the others resized (nearest)
    to the first's size (``own_pixels``: not resized, the box must lie inside each), magnified
    ``zoom`` times (nearest), side by side."""
    from sb_mitsuba.scene.imageio import resize_image

    x0, y0, x1, y1 = box
    first = images[0].shape[:2]
    for img in images if own_pixels else images[:1]:
        h, w = img.shape[:2]
        if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
            raise SystemExit(f"error: --box {box} is not inside an image ({w}x{h})")
    parts = []
    for img in images:
        if img.shape[:2] != first and not own_pixels:
            img = resize_image(img, first, nearest=True)
        c = img[y0:y1, x0:x1]
        parts.append(np.repeat(np.repeat(c, zoom, 0), zoom, 1))
    h = parts[0].shape[0]
    white = np.ones((h, gap, 3), np.float32)
    out = [parts[0]]
    for p in parts[1:]:
        out += [white, p]
    return np.concatenate(out, 1)


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="+", type=Path)
    p.add_argument("--box", nargs=4, type=int, required=True, metavar=("X0", "Y0", "X1", "Y1"))
    p.add_argument("--zoom", type=int, default=1)
    p.add_argument("--own-pixels", action="store_true",
                   help="cut each image at the box in its own pixels (no resizing)")
    p.add_argument("--out", type=Path, required=True)


def run(a: argparse.Namespace) -> int:
    from sb_mitsuba.scene.imageio import load_image, save_image

    imgs = [load_image(f) for f in a.images]
    save_image(a.out, crops(imgs, tuple(a.box), a.zoom, own_pixels=a.own_pixels))
    print(f"wrote {a.out}")
    return 0
