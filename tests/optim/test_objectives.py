"""The stylebrush objective (objectives.py). Its orientation term (``orient_weight``) adds
exactly ``orient_weight`` × the wu2019 direction loss of the same render pooled 2×2, only to
stylebrush; its gradient turns stripes towards the guide, and a hatching finer than the pooling
does not meet it. Its scale jitter (``scale_jitter``) draws a
factor per (seed, step, view) and shows VGG the render zoomed by it, each cell read where the
zoom moved it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from sb_mitsuba.scene.synthetic import sine_stripes

SCENES = Path(__file__).resolve().parents[2] / "scenes"


@pytest.fixture(scope="module")
def prepared(spot, tmp_path_factory):
    from sb_mitsuba.config import make_config
    from sb_mitsuba.optim.precompute import prepare
    from sb_mitsuba.scene.imageio import load_image
    from sb_mitsuba.style.style import Style

    cfg = make_config("tiny", scales=1)
    style = Style(load_image(SCENES / "styles" / "starry_night.jpg"), None, "starry_night")
    scales, _, _ = prepare(spot, [style], cfg, cache_dir=tmp_path_factory.mktemp("cache"))
    data = scales[0]
    m = data.fragments.masks() & (data.sets >= 0)
    return cfg, data, int(m.flatten(1).sum(1).argmax())


def _stripes(theta: float, size: int) -> torch.Tensor:
    return torch.from_numpy(sine_stripes(size, theta))


@pytest.mark.parametrize("block, sigma", [(None, None), (4, 6.0)])
def test_the_orientation_term_is_the_direction_loss_times_its_weight(prepared, block, sigma):
    """… on the render's orient_block² blocks with orient_sigma (0: feature_downsample)."""
    from sb_mitsuba.flow.etf import set_angles
    from sb_mitsuba.optim.objectives import direction_term, objective_for

    cfg, data, view = prepared
    r = data.fragments.resolution
    img = _stripes(0.3, r)
    if block is not None:  # a noisy render: on clean stripes every σ finds the same orientation
        cfg = cfg.replace(orient_block=block, orient_sigma=sigma)
        img = (0.5 * img + 0.5 * torch.rand(img.shape, generator=torch.Generator().manual_seed(0)))
    base, t0 = objective_for(cfg.replace(orient_weight=0.0), data)(img, view)
    loss, t1 = objective_for(cfg.replace(orient_weight=0.5), data)(img, view)
    assert "orient" not in t0
    want = direction_term(img, data.fragments.mask(view), data.sets[view].long(),
                          set_angles(cfg.tau), float(cfg.orient_sigma or cfg.feature_downsample),
                          cfg.orient_block)
    assert 0.05 < float(want) < 2
    assert t1["orient"] == pytest.approx(float(want), rel=1e-6)
    assert float(loss) == pytest.approx(float(base) + 0.5 * float(want), rel=1e-5)
    nnfm = cfg.replace(method="nnfm", orient_weight=0.5)
    _, tn = objective_for(nnfm, data)(img, view)
    assert "orient" not in tn  # undirected nnfm has no guide to follow


def test_the_pooled_orientation_term_is_not_met_by_a_hatching_finer_than_its_blocks(prepared):
    """Stripes 4 px apart (2 px dark, 2 px light) along the guide meet the term on the pixels,
    but averaged over 2×2 blocks they alternate block by block, which the Sobel derivative
    does not see: the pooled term gives them its "no pattern" ½. Stripes 12 px apart along the
    guide meet both."""
    from sb_mitsuba.flow.etf import set_angles
    from sb_mitsuba.flow.orientation import axial_difference
    from sb_mitsuba.optim.objectives import direction_term

    cfg, data, view = prepared
    r = data.fragments.resolution
    mask = data.fragments.mask(view)
    centres = set_angles(cfg.tau)
    k = int(axial_difference(centres, torch.zeros(())).argmin())  # the set nearest 0°
    sets = torch.where(mask, k, -1).long()
    rows = (torch.arange(r) // 2 % 2).float()[:, None, None].expand(r, r, 3)  # along x
    coarse = torch.from_numpy(sine_stripes(r, 0.0, period=12.0))

    def term(img, pool):
        return float(direction_term(img, mask, sets, centres, 4.0, pool))

    assert term(rows, 1) < 0.15
    assert term(rows, 2) > 0.4
    assert term(coarse, 2) < 0.15


def test_from_noise_the_orientation_term_draws_stripes_no_finer_than_its_blocks():
    """Grey noise stepped down the orientation term alone (60 Adam steps, a constant guide)
    turns into stripes along the guide. On the pixels they came 2.8–4.6 px apart, the hatching
    of the close-ups; with the default blocks (orient_block) they come over 6 px apart."""
    from sb_mitsuba.config import Config
    from sb_mitsuba.flow.etf import set_angles
    from sb_mitsuba.optim.objectives import direction_term

    r = 128
    centres = set_angles(5.0)
    mask = torch.ones(r, r, dtype=torch.bool)

    def stripes_apart(k: int, pool: int) -> float:
        torch.manual_seed(0)
        img = (0.5 + 0.03 * torch.randn(r, r, 3)).clamp(0, 1).requires_grad_(True)
        opt = torch.optim.Adam([img], lr=0.01)
        for _ in range(60):
            loss = direction_term(img, mask, torch.full((r, r), k), centres, 4.0, pool)
            opt.zero_grad()
            loss.backward()
            opt.step()
        g = img.detach().clamp(0, 1).mean(-1).numpy()
        power = np.abs(np.fft.fft2(g - g.mean())) ** 2
        fy, fx = np.unravel_index(np.argmax(power), power.shape)
        return r / math.hypot(min(fy, r - fy), min(fx, r - fx))  # the strongest period, px

    for k in (0, 12):  # guides at 0° and 60°
        assert stripes_apart(k, 1) < 5.0
        assert stripes_apart(k, Config().orient_block) > 6.0


def test_the_orientation_terms_gradient_turns_stripes_towards_the_guide(prepared):
    """A constant guide (one angle set on the whole mesh): stripes 30° off it, stepped down the
    orientation term's gradient alone, turn towards it, as an independent estimate (the
    structure tensor of ``texture_metrics``, the image's own) measures."""
    from sb_mitsuba.evaluate.texture_metrics import alignment_report
    from sb_mitsuba.flow.etf import set_angles
    from sb_mitsuba.optim.objectives import direction_term

    cfg, data, view = prepared
    r = data.fragments.resolution
    k = 6
    mask = data.fragments.mask(view)
    sets = torch.where(mask, k, -1).long()
    centres = set_angles(cfg.tau)
    theta = float(centres[k])
    img = _stripes(theta + math.radians(30), r).clone().requires_grad_(True)
    with torch.no_grad():
        before = float(direction_term(img, mask, sets, centres, 4.0))
    opt = torch.optim.Adam([img], lr=0.02)
    for _ in range(40):
        loss = direction_term(img, mask, sets, centres, 4.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(direction_term(img, mask, sets, centres, 4.0))
    assert before > 0.4  # 1 − cos 60° = 0.5 for a perfect 30° offset
    assert after < 0.5 * before
    m = mask.numpy()
    start = alignment_report(_stripes(theta + math.radians(30), r).numpy(), m, theta, 4.0)
    end = alignment_report(img.detach().clamp(0, 1).numpy(), m, theta, 4.0)
    assert start["error_deg"] == pytest.approx(30, abs=3)
    assert end["error_deg"] < 15


def test_the_scale_jitter_draws_a_factor_per_draw_spread_over_its_range():
    from sb_mitsuba.optim.objectives import jitter_scale

    a = 0.2
    draws = np.array([jitter_scale(a, 0, step, view) for step in range(40) for view in range(10)])
    assert jitter_scale(a, 0, 7, 3) == jitter_scale(a, 0, 7, 3)  # a resume draws the same
    assert jitter_scale(a, 1, 7, 3) != jitter_scale(a, 0, 7, 3)
    assert jitter_scale(0.0, 0, 7, 3) == 1.0
    u = np.log(draws)
    assert u.min() >= -a and u.max() <= a
    assert u.min() < -0.9 * a and u.max() > 0.9 * a  # the whole range, not a few values
    assert len(np.unique(draws.round(6))) > 300
    assert abs(u.mean()) < 0.02


def test_a_jittered_draw_shows_vgg_the_render_at_that_scale():
    """Stripes of period 8 px zoomed out by 0.75 (same canvas, cells read where the zoom moved
    them) give the hypercolumns (their mean over the central cells, blind to the stripes'
    phase) of stripes of period 6 at scale 1, much more than the unzoomed period-8 stripes."""
    from sb_mitsuba.optim.objectives import zoomed
    from sb_mitsuba.style.features import cell_matrix, get_extractor

    ext = get_extractor("cpu", 4)
    size, g = 128, 32

    def feats(period: float, scale: float) -> torch.Tensor:
        img = torch.from_numpy(sine_stripes(size, 0.4, period)).permute(2, 0, 1)[None]
        warp = None
        if scale != 1:
            (ch, _), (cw, _) = cell_matrix(g, 4, size, scale), cell_matrix(g, 4, size, scale)
            warp = (ch, cw)
            img = zoomed(img, scale)
        assert img.shape[-2:] == (size, size)
        return ext(img, None, warp)[0][:, 8:24, 8:24].flatten(1).mean(1)

    want = feats(6.0, 1.0)
    shrunk, as_is = feats(8.0, 0.75), feats(8.0, 1.0)

    def err(f: torch.Tensor) -> float:
        return float((f - want).norm() / want.norm())

    assert err(shrunk) < 0.5 * err(as_is), (err(shrunk), err(as_is))


def test_the_objective_with_a_scale_changes_only_the_style_term(prepared):
    from sb_mitsuba.optim.objectives import objective_for

    cfg, data, view = prepared
    obj = objective_for(cfg.replace(orient_weight=0.5), data)
    img = _stripes(0.3, data.fragments.resolution).requires_grad_(True)
    l1, t1 = obj(img, view)
    l0, t0 = obj(img, view, None, 1.0)
    assert float(l0.detach()) == float(l1.detach())
    ls, ts = obj(img, view, None, 1.2)
    assert abs(ts["style"] - t1["style"]) > 1e-4 * abs(t1["style"])
    assert ts["tv"] == t1["tv"] and ts["orient"] == t1["orient"]
    _, t8 = obj(img, view, None, 0.8)  # zoomed out
    assert math.isfinite(t8["style"]) and t8["style"] != t1["style"]
    (g,) = torch.autograd.grad(ls, img)
    assert torch.isfinite(g).all() and float(g.abs().sum()) > 0


def test_a_focus_keeps_the_style_term_to_its_cells(prepared):
    """``focus`` (a touch-up's pixels near its region): only the cells on it have a style term,
    so the render's gradient vanishes beyond VGG's reach of it; without it, it does not."""
    from sb_mitsuba.optim.objectives import objective_for
    from sb_mitsuba.render.window import RECEPTIVE_RADIUS

    cfg, data, view = prepared
    r = data.fragments.resolution
    obj = objective_for(cfg.replace(orient_weight=0.0, tv_weight=0.0), data)
    cols = torch.nonzero(data.fragments.mask(view))[:, 1].float()
    split = int(cols.quantile(0.3))  # the focus: the object's left 30 %
    focus = torch.zeros(r, r, dtype=torch.bool)
    focus[:, :split] = True
    far = slice(split + RECEPTIVE_RADIUS + cfg.feature_downsample, None)
    grads = []
    for f in (focus, None):
        img = _stripes(0.3, r).clone().requires_grad_(True)
        loss, terms = obj(img, view, focus=f)
        loss.backward()
        grads.append(img.grad.abs().sum(-1))
        assert terms["style"] > 0.05
    with_focus, without = grads
    assert float(with_focus[:, :split].sum()) > 0
    assert float(with_focus[:, far].max()) == 0.0
    assert float(without[:, far].sum()) > 0.1 * float(without.sum())
