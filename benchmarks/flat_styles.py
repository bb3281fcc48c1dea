"""How much of each style image is flat ground, and a mask of its textured part.

Prints, per style at ``style_size`` (default 512 px, as the optimization sees it), the fraction
of pixels that ``style.textured`` keeps (9×9 luma standard deviation ≥ t) for several
thresholds t: the share of the painting that has strokes at all, and what the default
(``style_min_contrast = -1``, auto) takes: the whole painting, or the share of it its partial
style of the textured part keeps (``style.prepare_style``). With ``--mask-out`` it also
writes the style-image mask that ``--style-min-contrast T`` makes by itself (the mask
``style.prepare_style`` gives at ``--mask-threshold``: ``style.textured_part``), to look at or
to edit and pass as ``--style-image-mask`` (docs/DESIGN.md "Weak styles").

    python benchmarks/flat_styles.py [STYLE ...] [--mask-out M.png --mask-threshold 0.06]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
THRESHOLDS = (0.02, 0.03, 0.04, 0.06, 0.08, 0.1)


def prepared(path: str, size: int, min_contrast: float = 0.0):  # 0: the whole painting
    """``style.prepare_style`` of the style at ``style_size = size`` (and ``style_min_contrast``):
    the style (its ``mask`` the partial style a run would use) and the per-scale images."""
    from sb_mitsuba.config import make_config
    from sb_mitsuba.style.style import load_style, prepare_style

    return prepare_style(load_style(path), make_config("preview", style_size=size,
                                                        style_min_contrast=min_contrast))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("styles", nargs="*",
                   default=[str(s) for s in sorted((ROOT / "scenes" / "styles").glob("*.jpg"))])
    p.add_argument("--size", type=int, default=512, help="style_size (long side, px)")
    p.add_argument("--mask-out", default="", help="write the first style's textured mask here")
    p.add_argument("--mask-threshold", type=float, default=0.03)
    a = p.parse_args(argv)
    from sb_mitsuba.scene.color import to_gray
    from sb_mitsuba.style.style import AUTO_MIN_CONTRAST, textured, textured_part

    print("fraction of pixels with 9x9 luma std >= t:  t = "
          + "  ".join(f"{t:.2f}" for t in THRESHOLDS) + "   flat ground   default (auto) takes")
    for s in a.styles:
        img = prepared(s, a.size)[1][-1][0]  # as the finest scale's dictionary sees it
        fr = [float(textured(to_gray(img), t).mean()) for t in THRESHOLDS]
        flat = 1 - float(textured_part(img, AUTO_MIN_CONTRAST).mean())  # the auto rule's shapes
        auto = prepared(s, a.size, -1.0)[0].mask
        takes = "the whole painting" if auto is None else f"its textured part, {auto.mean():.1%}"
        print(f"{Path(s).stem:>40s}  " + "  ".join(f"{f:.2f}" for f in fr)
              + f"   {flat:10.1%}    {takes}")
    if a.mask_out:
        from sb_mitsuba.scene.imageio import save_image

        full = prepared(a.styles[0], a.size, a.mask_threshold)[0].mask  # the run's own mask
        save_image(Path(a.mask_out), np.repeat(full[..., None], 3, 2).astype(np.float32))
        print(f"wrote {a.mask_out}: {full.mean():.2f} of {Path(a.styles[0]).stem} textured at "
              f"t = {a.mask_threshold}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
