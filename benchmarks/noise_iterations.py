"""Texel noise and structure of a run's texture as they evolve over the optimization.

    python benchmarks/noise_iterations.py scenes/spot/spot.xml scenes/styles/starry_night.jpg \
        --preset preview --every 50 [--set view_weight_cos=0 --set iterations=100] [--out DIR]

Runs the stylization once (``prepare`` + ``optimize``, the CLI's path) and, every ``--every``
steps of every scale, takes the texture of that moment, writes it as ``run`` would
(``outputs.final_texture``: gutter padding, resize to the input's resolution) and prints
``texture_metrics.texture_quality`` of it against the painting at the magnification of the
finest scale's views (the figure ``stylebrush eval`` prints for the final texture). One JSON
line per checkpoint. ``--out DIR`` also saves the final ``texture.png`` there, and the
optimized texture and its used-texel mask (``result.npz``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _value(text: str):
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def main(argv=None) -> int:
    import sb_mitsuba.optim.optimize as opt_mod
    from sb_mitsuba.config import make_config
    from sb_mitsuba.evaluate import texture_metrics as tm
    from sb_mitsuba.optim.precompute import prepare
    from sb_mitsuba.outputs.outputs import final_texture
    from sb_mitsuba.render.variant import choose_variant
    from sb_mitsuba.scene.imageio import save_image
    from sb_mitsuba.scene.scene import load_scene
    from sb_mitsuba.style.style import load_style

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("scene")
    p.add_argument("style")
    p.add_argument("--preset", default="preview")
    p.add_argument("--every", type=int, default=50)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--out")
    p.add_argument("--cache", default=str(ROOT / ".cache" / "sb_mitsuba"))
    a = p.parse_args(argv)
    over = {k: _value(v) for k, v in (s.split("=", 1) for s in a.set)}
    cfg = make_config(a.preset, checkpoint_every=a.every, **over)
    choose_variant()
    scene = load_scene(a.scene)
    style = load_style(a.style)
    scales, _, _ = prepare(scene, [style], cfg, cache_dir=a.cache)
    shape = scene.texture.shape[:2]
    frags = scales[-1].fragments
    mask = tm.chart_mask(scene.mesh, shape)
    m = tm.texels_per_pixel(frags, shape)
    ref = tm.magnified_style(tm.style_as_seen(style.image, cfg.style_size), m)
    print(json.dumps({"config": over, "preset": a.preset, "m": round(m, 3),
                      "tex_shapes": [list(s.tex_shape) for s in scales]}), flush=True)

    def report(s: int, it: int, tex) -> None:
        out = final_texture(tex, scales[s].used, shape)
        r = tm.noise_report(out, mask, ref)
        print(json.dumps({"scale": s + 1, "iteration": it,
                          **{k: round(v, 4) for k, v in r.items()}}), flush=True)

    def record(path, state) -> None:  # optimize's checkpoint hook, nothing written
        report(int(state["scale"]), int(state["iteration"]),
               state["texture"].detach().cpu().numpy())

    opt_mod.save_checkpoint = record
    t0 = time.perf_counter()
    res = opt_mod.optimize(cfg, scales, checkpoint_path="unused", mesh=scene.mesh)
    print(json.dumps({"seconds": round(time.perf_counter() - t0, 1),
                      "final_style": round(sum(h["style"] for h in res.history[-20:]) / 20, 4)}))
    if a.out:
        Path(a.out).mkdir(parents=True, exist_ok=True)
        save_image(Path(a.out) / "texture.png", final_texture(res.texture, res.used, shape))
        np.savez_compressed(Path(a.out) / "result.npz", texture=res.texture, used=res.used)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
