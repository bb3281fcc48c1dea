"""Shared fixtures. Tests run on the CPU ``llvm_ad_rgb`` variant."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import sb_mitsuba  # noqa: F401  (first: it sets OpenMP's spin before torch loads)

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"

# Tests never write into the user's cache folder: runs without --cache (and the subprocesses
# tests start) use the checkout's own .cache/sb_mitsuba unless SB_MITSUBA_CACHE says otherwise.
os.environ.setdefault("SB_MITSUBA_CACHE", str(ROOT / ".cache" / "sb_mitsuba"))


@pytest.fixture(scope="session")
def variant() -> str:
    from sb_mitsuba.render.variant import choose_variant

    return choose_variant("llvm_ad_rgb")


@pytest.fixture(scope="session")
def spot(variant):
    from sb_mitsuba.scene.scene import load_scene

    return load_scene(SCENES / "spot" / "spot.xml")


@pytest.fixture(scope="session")
def spot_rendering(spot):
    """A factory ``res -> (tex, views, renderer, frags)``, cached per resolution: spot's
    texture at 64², 6 Fibonacci views at ``res`` px, their :class:`TextureRenderer` (holding
    ``tex``) and fragments (the set-up of the renderer tests)."""
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.render.render import TextureRenderer
    from sb_mitsuba.scene.imageio import resize_image
    from sb_mitsuba.scene.views import make_views

    made: dict[int, tuple] = {}

    def make(res: int) -> tuple:
        if res not in made:
            tex = resize_image(spot.texture, (64, 64)).astype(np.float32)
            views = make_views(spot.mesh.vertices, n=6, resolution=res)
            renderer = TextureRenderer(spot.mesh, views, tex)
            made[res] = (tex, views, renderer, render_fragments(spot.mesh, views,
                                                                renderer=renderer))
        return made[res]

    return make


@pytest.fixture()
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def _central_difference(loss, tex: np.ndarray, r: int, c: int, ch: int, eps: float) -> float:
    import torch

    tp, tm = torch.tensor(tex), torch.tensor(tex)
    tp[r, c, ch] += eps
    tm[r, c, ch] -= eps
    with torch.no_grad():
        return (loss(tp) - loss(tm)).item() / (2 * eps)


@pytest.fixture(scope="session")
def central_difference():
    """``f(loss, tex, r, c, ch, eps)`` = (loss(tex + eps·e) − loss(tex − eps·e)) / 2eps for the
    texel channel e = (r, c, ch); ``loss`` maps a torch texture to a scalar tensor."""
    return _central_difference
