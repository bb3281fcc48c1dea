"""``figures.py blender-seams``: the UV seams of a run's GLB up close in Blender Cycles, before
and after a change (what ``seam_figure.sh`` made).

For each of two camera azimuths, a row of four 3x close-ups (``blender/render_example.py --zoom
3``): the seams painted red (``figures.py seams --overlay``), the BEFORE run, the AFTER run, and
a uniform grey texture (what is shading or shadow, not texture). Crops of the neck/back region,
enlarged 2x. Needs .venv (make setup) and .venv-blender (make setup-blender); the subprocesses
run from the repository root, as the shell script ran them.

    python benchmarks/figures.py blender-seams BEFORE_RUN AFTER_RUN OUT.png
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
AZIMUTHS = (35, 80)
COLUMNS = (("red", "seams (red)"), ("before", "before"), ("after", "after"),
           ("grey", "grey texture"))


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("before", help="the run before the change (a run folder with its GLB)")
    p.add_argument("after", help="the run after the change")
    p.add_argument("out", help="the figure (PNG)")


def _call(cmd: list[str]) -> None:
    """``cmd`` from the repository root, stdout dropped, stopping on failure (``set -e``)."""
    subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL)


def sheet(tmp: Path, out: Path) -> None:
    """The 2 × 4 sheet of the close-ups in ``tmp`` (``<column>_<azimuth>.png``), labelled."""
    from PIL import Image, ImageDraw

    w, h, gap, top = 480, 480, 8, 22
    im_out = Image.new("RGB", (4 * w + 3 * gap, 2 * (h + top) + gap), "white")
    draw = ImageDraw.Draw(im_out)
    for r, az in enumerate(AZIMUTHS):
        y = r * (h + top + gap)
        for c, (name, label) in enumerate(COLUMNS):
            im = Image.open(tmp / f"{name}_{az}.png").convert("RGB").crop((280, 20, 520, 260))
            x = c * (w + gap)
            im_out.paste(im.resize((w, h), Image.LANCZOS), (x, y + top))
            draw.text((x + 4, y + 4), f"{label}, azimuth {az}", fill=(0, 0, 0))
    im_out.save(out)
    print(f"wrote {out}")


def run(a: argparse.Namespace) -> int:
    before, after, out = (str(Path(x).resolve()) for x in (a.before, a.after, a.out))
    blender = [str(ROOT / ".venv-blender/bin/python"), "blender/render_example.py"]
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        _call([sys.executable, "benchmarks/figures.py", "seams", after,
               "--overlay", str(tmp / "overlay.png")])
        for az in AZIMUTHS:
            args = ["--size", "300", "--samples", "16", "--zoom", "3", "--turn", "270",
                    "--azimuth", str(az)]
            _call([*blender, after, str(tmp / f"red_{az}.png"), *args,
                   "--texture", str(tmp / "overlay.png")])
            _call([*blender, before, str(tmp / f"before_{az}.png"), *args])
            _call([*blender, after, str(tmp / f"after_{az}.png"), *args])
            _call([*blender, after, str(tmp / f"grey_{az}.png"), *args, "--texture", "grey"])
        sheet(tmp, Path(out))
    return 0
