"""Laplacian-pyramid Adam: exact decomposition, steps that land on coarse levels, restores."""

import math

import pytest
import torch

from sb_mitsuba.pyramid import PyramidAdam, decompose, default_levels, reconstruct


def test_decompose_reconstruct_is_exact_for_odd_sizes():
    t = torch.rand(37, 50, 3)
    levels = decompose(t, 4)
    assert [tuple(x.shape[-2:]) for x in levels] == [(37, 50), (19, 25), (10, 13), (5, 7)]
    assert (reconstruct(levels) - t).abs().max() < 1e-6
    assert default_levels((1024, 1024)) == 7 and default_levels((16, 16)) == 1


def test_a_sparse_gradient_moves_a_neighbourhood_not_one_texel():
    tex = torch.full((32, 32, 3), 0.5, requires_grad=True)
    plain = tex.detach().clone().requires_grad_(True)
    for t, opt in ((tex, PyramidAdam([tex], lr=0.01)), (plain, torch.optim.Adam([plain], 0.01))):
        g = torch.zeros(32, 32, 3)
        g[16, 16] = 1e-6  # one tiny gradient on one texel
        t.grad = g
        opt.step()
    d_pyr = (tex.detach() - 0.5).abs()[..., 0]
    d_adam = (plain.detach() - 0.5).abs()[..., 0]
    # plain Adam: a full lr-sized step on that one texel and nothing elsewhere
    assert abs(float(d_adam[16, 16]) - 0.01) < 2e-4 and int((d_adam > 1e-9).sum()) == 1
    # pyramid: the change is spread over a neighbourhood (the coarse levels move)
    assert int((d_pyr > 1e-4).sum()) > 9
    assert float(d_pyr[16, 16]) > float(d_pyr[0, 0])


def test_outside_changes_are_kept_and_state_round_trips():
    torch.manual_seed(0)
    tex = torch.rand(16, 16, 3, requires_grad=True)
    opt = PyramidAdam([tex], lr=0.05)
    target = torch.rand(16, 16, 3)
    for _ in range(3):
        opt.zero_grad()
        (tex - target).square().sum().backward()
        opt.step()
        with torch.no_grad():
            tex.clamp_(0.2, 0.8)
    before = tex.detach().clone()
    state = opt.state_dict()
    opt.zero_grad()
    tex.grad = torch.zeros_like(tex)
    opt.step()  # a zero gradient (after Adam's moments decay) must not undo the clamp
    assert tex.detach().max() <= 0.8 + 0.05 and tex.detach().min() >= 0.2 - 0.05
    opt2 = PyramidAdam([before.clone().requires_grad_(True)], lr=0.05)
    opt2.load_state_dict(state)
    assert all(torch.equal(a, b) for a, b in zip(opt2.levels, state["levels"], strict=True))


def test_cosine_lr_runs_from_lr_to_its_end_fraction_and_is_constant_at_one():
    from sb_mitsuba.pyramid import cosine_lr

    lrs = [cosine_lr(0.01, 0.1, i, 200) for i in range(200)]
    assert lrs[0] == 0.01 and abs(lrs[-1] - 0.001) < 1e-12
    assert abs(lrs[100] - 0.01 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 100 / 199)))) < 1e-12
    assert all(a >= b for a, b in zip(lrs, lrs[1:], strict=False))  # never rises
    assert {cosine_lr(0.01, 1.0, i, 200) for i in range(200)} == {0.01}


def test_set_lr_reaches_plain_and_pyramid_adam():
    from sb_mitsuba.pyramid import make_optimizer, set_lr

    for name in ("adam", "pyramid"):
        tex = torch.full((64, 64, 3), 0.5, requires_grad=True)
        opt = make_optimizer(name, tex, 0.01)
        set_lr(opt, 0.002)
        tex.grad = torch.ones_like(tex)
        opt.step()
        # Adam's first step is lr · sign(g) on every texel (the pyramid's levels sum to it)
        step = float((0.5 - tex.detach()).abs().max())
        levels = 1 if name == "adam" else default_levels((64, 64))  # 3 for the pyramid
        assert 0.0015 < step < 0.0021 * levels, (name, step)


def test_smooth_gradient_is_a_normalised_gaussian_blur():
    from sb_mitsuba.pyramid import smooth_gradient

    g = torch.zeros(21, 21, 3)
    g[10, 10] = 1.0
    out = smooth_gradient(g, 1.0)
    assert abs(float(out.sum()) - 3.0) < 1e-5  # the impulse's mass is kept (away from edges)
    row = out[10, :, 0]
    assert abs(float(row[11] / row[10]) - math.exp(-0.5)) < 1e-5  # Gaussian of σ = 1 texel
    assert torch.allclose(out[10, 9], out[9, 10]) and torch.allclose(out[..., 0], out[..., 2])
    flat = torch.full((8, 9, 3), 0.25)
    assert torch.allclose(smooth_gradient(flat, 1.5), flat)  # edges replicated: constant kept
    assert smooth_gradient(g, 0.0) is g


def test_auto_step_sigma_damps_the_speckle_to_its_target():
    """The calibrated rule: the unblurred speckle SPECKLE_NOISE, damped by
    exp(−STEP_DAMPING·σ²), lands on target × the painting's noise; no blur for a painting as
    noisy as the speckle; a smoother painting gets a wider blur."""
    from sb_mitsuba.pyramid import SPECKLE_NOISE, STEP_DAMPING, auto_step_sigma

    for noise in (0.005, 0.009, 0.02, 0.03):
        for target in (1.0, 1.5):
            s = auto_step_sigma(noise, target)
            ratio = SPECKLE_NOISE / noise * math.exp(-STEP_DAMPING * s * s)
            assert ratio == pytest.approx(min(target, SPECKLE_NOISE / noise), rel=1e-9)
    assert auto_step_sigma(SPECKLE_NOISE) == 0.0 and auto_step_sigma(0.1) == 0.0
    assert auto_step_sigma(0.005) > auto_step_sigma(0.01) > auto_step_sigma(0.02) > 0
    with pytest.raises(ValueError, match="style_noise"):
        auto_step_sigma(0.0)
