"""Example driver script: a Mitsuba scene XML plus a few lines of Python.

    .venv/bin/python examples/driver.py [--preset preview] [--out out/driver]

Stylizes Spot with two styles (the head mask picks the second), then writes the texture,
a GLB and a lit preview. Everything a run needs is a SceneInput, a list of Styles and a
Config; progress arrives through a callback.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import sb_mitsuba as sb
from sb_mitsuba import (
    Event,
    Style,
    choose_variant,
    final_texture,
    lit_previews,
    load_image,
    load_scene,
    make_config,
    save_image,
    stylize,
)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="preview")
    ap.add_argument("--out", default="out/driver")
    a = ap.parse_args()

    print("variant:", choose_variant())  # cuda_ad_rgb on a GPU, else llvm_ad_rgb
    # The XML declares the texture, the guidance (id "guide") and the style mask
    # (id "style_mask", black = first style, white = second).
    scene = load_scene("scenes/spot/spot.xml")
    styles = [Style(load_image("scenes/styles/starry_night.jpg"), name="starry_night"),
              Style(load_image("scenes/styles/great_wave.jpg"), name="great_wave")]
    cfg = make_config(a.preset)

    def progress(ev: Event) -> None:
        if ev.loss is not None and ev.done % 50 == 0:
            print(f"{ev.phase}: step {ev.done}/{ev.total}, style loss {ev.loss['style']:.4f}")

    result = stylize(scene, styles, cfg, callback=progress, cache_dir=".cache/sb_mitsuba")
    out = Path(a.out)
    tex = final_texture(result.texture, result.used, scene.texture.shape[:2], scene)
    save_image(out / "texture.png", tex)
    from sb_mitsuba.outputs.export import export_mesh

    export_mesh(out, "stylized", scene.mesh, tex, **scene.sampling)
    lit_previews(scene, {"after": tex}, out, cfg)
    print(f"sb_mitsuba {sb.__version__}: wrote {out}/texture.png, stylized.glb, preview_after.png")


if __name__ == "__main__":
    main()
