"""Baseline objectives (issue #6): Gatys Gram (``gram``) and Wu et al. 2019 (``wu2019``)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from sb_mitsuba.scene.synthetic import sine_stripes

SCENES = Path(__file__).resolve().parents[2] / "scenes"


@pytest.fixture(scope="module")
def prepared(spot, tmp_path_factory):
    """One tiny prepared scale per baseline method (fragments, contour sets, style images)."""
    from sb_mitsuba.config import make_config
    from sb_mitsuba.optim.precompute import prepare
    from sb_mitsuba.scene.imageio import load_image
    from sb_mitsuba.style.style import Style

    cache = tmp_path_factory.mktemp("cache")
    style = Style(load_image(SCENES / "styles" / "starry_night.jpg"), None, "starry_night")
    out = {}
    for method in ("gram", "wu2019"):
        cfg = make_config("tiny", method=method, scales=1, lr=0.02)
        scales, _, _ = prepare(spot, [style], cfg, cache_dir=cache)
        out[method] = (cfg, scales[0])
    return out


def _view_with_most_guidance(data) -> int:
    m = data.fragments.masks() & (data.sets >= 0)
    return int(m.flatten(1).sum(1).argmax())


@pytest.mark.parametrize("method", ["gram", "wu2019"])
def test_prepare_keeps_style_images_and_skips_dictionaries(prepared, method):
    cfg, data = prepared[method]
    assert data.dictionaries == []
    assert len(data.style_images) == 1 and data.style_masks == [None]
    img = data.style_images[0]
    assert img.dtype == np.float32 and img.ndim == 3 and max(img.shape[:2]) == cfg.style_size


@pytest.mark.parametrize("method", ["gram", "wu2019"])
def test_loss_decreases_and_gradients_reach_the_texture(prepared, method):
    from sb_mitsuba.optim.objectives import GramObjective, Wu2019Objective, objective_for
    from sb_mitsuba.optim.optimize import _render

    cfg, data = prepared[method]
    obj = objective_for(cfg, data)
    assert type(obj) is {"gram": GramObjective, "wu2019": Wu2019Objective}[method]
    view = _view_with_most_guidance(data)
    tex = torch.tensor(data.original, requires_grad=True)
    opt = torch.optim.Adam([tex], lr=cfg.lr)
    losses = []
    for it in range(6):
        loss, terms = obj(_render(cfg, data, tex, view, it, None), view)
        losses.append(loss.item())
        opt.zero_grad()
        loss.backward()
        if it == 0:
            g = tex.grad
            assert torch.isfinite(g).all()
            used = torch.from_numpy(data.used)
            assert g[used].abs().sum() > 0  # gradients reach the texels the views see
            assert g[~used].abs().sum() == 0  # and only those
            assert terms["content"] == pytest.approx(0.0, abs=1e-6)  # starts at the original
            assert 0.1 < terms["style"] < 10  # O(1) by the normalization
            if method == "wu2019":
                assert 0.1 < terms["direction"] < 2
        opt.step()
        with torch.no_grad():
            tex.clamp_(0, 1)
    assert losses[-1] < 0.8 * losses[0]
    assert all(math.isfinite(x) for x in losses)


def _stripes(theta: float, size: int) -> torch.Tensor:
    return torch.from_numpy(sine_stripes(size, theta))


def test_direction_term_follows_the_guide(prepared):
    from sb_mitsuba.flow.etf import set_angles
    from sb_mitsuba.optim.objectives import objective_for

    cfg, data = prepared["wu2019"]
    r = data.fragments.resolution
    k = 2  # a constant guidance field: angle set 2 everywhere on the mesh
    masks = data.fragments.masks()
    const = dataclasses.replace(data, sets=torch.where(masks, k, -1).to(torch.int8))
    obj = objective_for(cfg, const)
    view = int(masks.flatten(1).sum(1).argmax())
    theta = float(set_angles(cfg.tau)[k])
    along = obj.direction_term(_stripes(theta, r), view)
    perp = obj.direction_term(_stripes(theta + math.pi / 2, r), view)
    flat = obj.direction_term(torch.full((r, r, 3), 0.5), view)
    assert along < 0.05
    assert perp > 1.8
    assert flat == pytest.approx(0.5, abs=0.05)  # no pattern: the render's vector is ~0


def test_direction_term_on_the_real_guidance(prepared):
    """Stripes along each view's own contour field score better than perpendicular ones."""
    from sb_mitsuba.flow.etf import set_angles
    from sb_mitsuba.optim.objectives import objective_for

    cfg, data = prepared["wu2019"]
    obj = objective_for(cfg, data)
    view = _view_with_most_guidance(data)
    r = data.fragments.resolution
    sets = data.sets[view].long()
    theta = set_angles(cfg.tau)[sets.clamp_min(0)]
    y, x = torch.meshgrid(torch.arange(r, dtype=torch.float32),
                          torch.arange(r, dtype=torch.float32), indexing="ij")
    # Piecewise stripes: each pixel takes the stripe pattern of its own set's angle.
    img_along = torch.zeros(r, r)
    img_perp = torch.zeros(r, r)
    for s in torch.unique(sets[sets >= 0]).tolist():
        t = float(set_angles(cfg.tau)[s])
        sel = sets == s
        img_along[sel] = _stripes(t, r)[..., 0][sel]
        img_perp[sel] = _stripes(t + math.pi / 2, r)[..., 0][sel]
    del theta, x, y
    along = obj.direction_term(img_along[..., None].expand(r, r, 3), view)
    perp = obj.direction_term(img_perp[..., None].expand(r, r, 3), view)
    assert along < perp - 0.5


def test_make_objective_keeps_the_nnfm_methods(prepared):
    from sb_mitsuba.optim.objectives import Objective, objective_for

    cfg, data = prepared["gram"]
    assert type(objective_for(cfg.replace(method="nnfm"), data)) is Objective


def test_wu2019_needs_guidance(spot):
    from sb_mitsuba.config import make_config
    from sb_mitsuba.errors import InputError
    from sb_mitsuba.optim.precompute import prepare
    from sb_mitsuba.style.style import Style

    no_guide = dataclasses.replace(spot, guide=None)
    style = Style(np.random.default_rng(0).random((64, 64, 3), dtype=np.float32))
    with pytest.raises(InputError, match="wu2019 needs a guidance texture"):
        prepare(no_guide, [style], make_config("tiny", method="wu2019"))

