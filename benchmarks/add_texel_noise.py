"""Does a metric reward speckle? Copy a finished run and add i.i.d. Gaussian noise to its
``texture.png`` (every texel and channel, clipped to [0, 1], seeded), so that ``stylebrush eval``
on the copy measures the same result made noisy::

    python benchmarks/add_texel_noise.py out/suite/spot-starry_night-stylebrush-s0 out/noisy \\
        --sigma 0.07
    python -m sb_mitsuba.cli eval out/noisy --views 16 --train-views 0

(docs/DESIGN.md "Then and now": σ = 0.07 gives about the texel noise of the code of issue 11's
day.)
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np

from sb_mitsuba.scene.imageio import load_image, save_image


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--sigma", type=float, default=0.07, help="noise σ, RGB in [0, 1]")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    if not (a.run / "texture.png").is_file():
        raise SystemExit(f"error: {a.run / 'texture.png'} not found: give a finished run")
    if a.out.exists():
        shutil.rmtree(a.out)
    shutil.copytree(a.run, a.out)
    (a.out / "suite.json").unlink(missing_ok=True)
    t = load_image(a.out / "texture.png", what="texture")
    rng = np.random.default_rng(a.seed)
    n = np.clip(t + rng.normal(0.0, a.sigma, t.shape).astype(np.float32), 0.0, 1.0)
    save_image(a.out / "texture.png", n)
    print(f"wrote {a.out / 'texture.png'} (σ = {a.sigma}, seed {a.seed})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
