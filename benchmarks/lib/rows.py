"""``figures.py rows``: the "after" rows of several runs' ``views.png``, one above the other,
each labelled (docs/images/weak_style.png: the same views of the default and of
``--style-min-contrast`` runs).

    python benchmarks/figures.py rows OUT.png RUN_DIR:LABEL [RUN_DIR:LABEL ...]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("out")
    p.add_argument("runs", nargs="+", help="RUN_DIR:LABEL")


def run(a: argparse.Namespace) -> int:
    rows = []
    for spec in a.runs:
        run, _, label = spec.partition(":")
        sheet = np.asarray(Image.open(Path(run) / "views.png").convert("RGB"))
        row = Image.fromarray(sheet[sheet.shape[0] // 2:])  # bottom half: after
        ImageDraw.Draw(row).text((6, 4), label or Path(run).name, fill=(0, 0, 0))
        rows.append(np.asarray(row))
    Image.fromarray(np.concatenate(rows, 0)).save(a.out)
    print(f"wrote {a.out}: {len(rows)} rows")
    return 0
