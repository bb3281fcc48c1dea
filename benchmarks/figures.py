"""How do the docs' image figures get made? The figure-making tools, one subcommand each.

Each subcommand writes one image (or prints one table) that a doc shows; its body is in
``benchmarks/lib/`` and its options are those of the script it replaces
(``figures.py SUBCOMMAND --help``):

    python benchmarks/figures.py crops A/texture.png B/texture.png --box X0 Y0 X1 Y1 \\
        --out docs/images/NAME.png [--zoom 1] [--own-pixels]
        the same 100 % crop of several images side by side (README/DESIGN's crop figures:
        docs/images/rarely_seen.png, ablate_crops.png, …); was compare_crops.py
    python benchmarks/figures.py texture-crop RUN --out docs/images/texture_crop.png [--size 160]
        a run's texture at 100 % beside the painting at the same magnification, and the
        texture's noise figures as JSON (README "Clean at 100 %"); was texture_crop.py
    python benchmarks/figures.py seams RUN [RUN ...] [--scene S] | --overlay PNG | --time S
        the RMS difference across the UV seams per inset (a table, DESIGN's seam figures), or
        the texture with its seams painted red (for render_example.py --texture), or the seam
        term's cost; was seams.py
    python benchmarks/figures.py rows OUT.png RUN:LABEL [RUN:LABEL ...]
        the "after" rows of several runs' views.png, labelled (docs/images/weak_style.png);
        was weak_style_figure.py
    python benchmarks/figures.py blender-seams BEFORE_RUN AFTER_RUN OUT.png
        the GLB's UV seams up close in Blender Cycles, before and after (README/DESIGN's
        Blender seam figure); was seam_figure.sh

Run time: seconds each, but ``texture-crop`` (renders the run's fragments unless cached, a
minute) and ``blender-seams`` (eight Cycles renders, several minutes).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path[:0] = [str(BENCH.parent), str(BENCH)]

#: subcommand → module in benchmarks/lib.
SUBCOMMANDS = {
    "crops": "crops",
    "texture-crop": "texture_crop",
    "seams": "seams",
    "rows": "rows",
    "blender-seams": "blender_seams",
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="SUBCOMMAND")
    for name, mod in SUBCOMMANDS.items():
        module = importlib.import_module(f"lib.{mod}")
        summary = module.__doc__.split("\n\n")[0].split(": ", 1)[-1]
        sp = sub.add_parser(name, help=summary.replace("%", "%%"), description=module.__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
        module.configure(sp)
        sp.set_defaults(run=module.run)
    a = p.parse_args(argv)
    return a.run(a) or 0


if __name__ == "__main__":
    sys.exit(main())
