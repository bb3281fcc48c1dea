"""Laplacian-pyramid Adam: exact decomposition, steps that land on coarse levels, restores."""

import math

import numpy as np
import pytest
import torch

from sb_mitsuba.optim.pyramid import PyramidAdam, decompose, default_levels, reconstruct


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
    from sb_mitsuba.optim.pyramid import cosine_lr

    lrs = [cosine_lr(0.01, 0.1, i, 200) for i in range(200)]
    assert lrs[0] == 0.01 and abs(lrs[-1] - 0.001) < 1e-12
    assert abs(lrs[100] - 0.01 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 100 / 199)))) < 1e-12
    assert all(a >= b for a, b in zip(lrs, lrs[1:], strict=False))  # never rises
    assert {cosine_lr(0.01, 1.0, i, 200) for i in range(200)} == {0.01}


def test_set_lr_reaches_plain_and_pyramid_adam():
    from sb_mitsuba.optim.pyramid import make_optimizer, set_lr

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
    from sb_mitsuba.optim.pyramid import smooth_gradient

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
    from sb_mitsuba.optim.pyramid import SPECKLE_NOISE, STEP_DAMPING, auto_step_sigma

    for noise in (0.005, 0.009, 0.02, 0.03):
        for target in (1.0, 1.5):
            s = auto_step_sigma(noise, target)
            ratio = SPECKLE_NOISE / noise * math.exp(-STEP_DAMPING * s * s)
            assert ratio == pytest.approx(min(target, SPECKLE_NOISE / noise), rel=1e-9)
    assert auto_step_sigma(SPECKLE_NOISE) == 0.0 and auto_step_sigma(0.1) == 0.0
    assert auto_step_sigma(0.005) > auto_step_sigma(0.01) > auto_step_sigma(0.02) > 0
    with pytest.raises(ValueError, match="style_noise"):
        auto_step_sigma(0.0)


def test_an_enlarged_painting_takes_at_least_the_blur_of_its_enlargement():
    """A painting enlarged u× above its own size has no detail finer than about u of its
    pixels: its blur is at least ENLARGED_STEP·u, the rule's own where that is wider; a painting
    taken at or below its own size gets the rule alone."""
    from sb_mitsuba.optim.pyramid import ENLARGED_STEP, auto_step_sigma

    noisy, smooth = 0.03, 0.001
    for u in (0.3, 1.0):
        assert auto_step_sigma(noisy, enlarged=u) == auto_step_sigma(noisy)
    assert auto_step_sigma(noisy) < ENLARGED_STEP
    assert auto_step_sigma(noisy, enlarged=912 / 512) == pytest.approx(1.1)  # detail's 512 px
    assert auto_step_sigma(noisy, enlarged=3.0) == pytest.approx(3 * ENLARGED_STEP)
    assert auto_step_sigma(smooth, enlarged=1.2) == auto_step_sigma(smooth) > 1.2 * ENLARGED_STEP


def test_step_confidence_is_the_smoothed_view_count_over_its_target():
    from sb_mitsuba.optim.pyramid import step_confidence

    counts = np.zeros((40, 40), np.int32)
    counts[:, :20] = 16  # seen by 16 views on the left, by 2 on the right
    counts[:, 20:] = 2
    c = step_confidence(counts, 8.0)
    assert c.dtype == np.float32 and c.shape == (40, 40)
    assert np.allclose(c[:, :8], 1.0) and np.allclose(c[:, 32:], 0.25, atol=1e-4)
    assert 0.25 < c[5, 23] < 1.0  # smoothed across the border
    with pytest.raises(ValueError, match="views"):
        step_confidence(counts, 0.0)


def test_blur_step_gives_rarely_seen_texels_their_neighbourhoods_mean_step():
    """A stipple of steps (every third texel, as where a view's pixel centres reach every third
    texel): kept (σ-blurred) where the confidence is 1, replaced by its wide-blurred mean where
    it is 0; the mask still holds the texels off it."""
    from sb_mitsuba.optim.pyramid import WIDE_SIGMA, blur_step, smooth_gradient

    before = torch.full((30, 60, 3), 0.5)
    step = torch.zeros(30, 60, 3)
    step[::3, ::3] = 0.3
    conf = torch.ones(30, 60, 1)
    conf[:, 30:] = 0.0
    mask = torch.ones(30, 60, 1)
    mask[:3] = 0.0
    tex = before + step
    blur_step(tex, before, 0.0, mask, conf)
    d = tex - before
    assert torch.equal(d[3:, :30], step[3:, :30])  # confident: its own step (σ = 0)
    wide = smooth_gradient(step, WIDE_SIGMA)
    assert torch.allclose(d[3:, 30:], wide[3:, 30:], atol=1e-6)
    assert float(d[3:, 36:54].std()) < 0.1 * float(step[3:, 36:54].std())  # no stipple left
    assert float(d[:3].abs().max()) == 0.0  # off the mask: unchanged
    tex = before + step  # without a confidence: the plain σ blur, as before
    blur_step(tex, before, 0.0, mask)
    assert torch.equal((tex - before)[3:], step[3:])


def test_varying_blur_takes_each_texels_own_sigma():
    from sb_mitsuba.optim.pyramid import MAX_VARYING_SIGMA, VaryingBlur, smooth_gradient

    x = torch.rand(40, 60, 3, generator=torch.Generator().manual_seed(0))
    sigma = torch.full((40, 60, 1), 1.0)
    assert torch.allclose(VaryingBlur(sigma)(x), smooth_gradient(x, 1.0))
    sigma[:, 30:] = 2.0  # levels 1 and 2 (composed: 1, then √3)
    out = VaryingBlur(sigma)(x)
    assert torch.allclose(out[:, :30], smooth_gradient(x, 1.0)[:, :30], atol=1e-6)
    far = smooth_gradient(x, 2.0)[5:-5, 36:-5]  # (away from the replicated edges)
    near = smooth_gradient(x, 1.0)[5:-5, 36:-5]
    err = float((out[5:-5, 36:-5] - far).abs().max())  # composed sampled kernels: not exact
    assert err < 6e-3 and err < 0.1 * float((near - far).abs().max())
    sigma[:, 30:] = 2 ** 0.5  # halfway in log σ between the levels 1 and 2: their mean
    sigma[:, 45:] = 2.0
    blur = VaryingBlur(sigma)
    assert blur.levels == [1.0, 2.0]
    out = blur(x)[5:-5, 33:42]
    a, b = smooth_gradient(x, 1.0)[5:-5, 33:42], smooth_gradient(x, 2.0)[5:-5, 33:42]
    assert float((out - 0.5 * (a + b)).abs().max()) < 0.1 * float((a - b).abs().max())
    sigma[:] = 10.0  # capped
    sigma[0, 0] = 0.5
    assert VaryingBlur(sigma).levels == [0.5, 1.0, 2.0, MAX_VARYING_SIGMA]


def test_step_blur_cropped_to_a_box_blurs_its_inside_as_the_whole():
    """A touch-up's blur of its region's box (StepBlur.crop, the box grown by the blur's
    reach) gives the texels of the region the values the whole texture's blur gives them, and
    leaves the steps outside the box as Adam took them."""
    from sb_mitsuba.optim.pyramid import StepBlur

    g = np.random.default_rng(0)
    h, w = 70, 90
    sigma_map = g.uniform(0.3, 4.0, (h, w)).astype(np.float32)
    conf = g.uniform(0.0, 1.0, (h, w)).astype(np.float32)
    gain = g.uniform(1.0, 3.0, (h, w)).astype(np.float32)
    used = g.random((h, w)) > 0.1
    full = StepBlur.plan(0.3, used, "cpu", sigma_map=sigma_map, confidence=conf, gain=gain)
    region = np.zeros((h, w), bool)
    region[30:41, 40:52] = True
    r = full.reach()
    assert r >= 8  # the σ = 4 texels level's Gaussians, composed
    box = (slice(30 - r, 41 + r), slice(40 - r, 52 + r))
    part = full.crop(box)
    before = torch.from_numpy(g.random((h, w, 3)).astype(np.float32))
    after = before + torch.from_numpy(g.normal(0, 0.1, (h, w, 3)).astype(np.float32))
    a, b = after.clone(), after.clone()
    full(a, before)
    part(b, before)
    torch.testing.assert_close(b[torch.from_numpy(region)], a[torch.from_numpy(region)],
                               atol=1e-6, rtol=0)
    outside = torch.ones(h, w, dtype=torch.bool)
    outside[box] = False
    assert torch.equal(b[outside], after[outside])


def test_step_gain_scales_each_texels_step_before_the_blur():
    """``footprint_gain``: each texel's step times its gain, then blurred; a gain alone (no σ,
    no σ map, no confidence) still makes a StepBlur."""
    from sb_mitsuba.optim.pyramid import StepBlur, blur_step, smooth_gradient

    g = torch.Generator().manual_seed(0)
    before = torch.rand(20, 30, 3, generator=g)
    step = 0.1 * torch.randn(20, 30, 3, generator=g)
    gain = torch.ones(20, 30, 1)
    gain[:, 15:] = 3.0
    mask = torch.ones(20, 30, 1)
    tex = before + step
    blur_step(tex, before, 0.0, mask, gain=gain)
    torch.testing.assert_close(tex - before, step * gain, atol=1e-6, rtol=0)
    tex = before + step
    blur_step(tex, before, 1.0, mask, gain=gain)
    torch.testing.assert_close(tex - before, smooth_gradient(step * gain, 1.0), atol=1e-6,
                               rtol=0)
    used = np.ones((20, 30), bool)
    blur = StepBlur.plan(0.0, used, "cpu", gain=gain[..., 0].numpy())
    assert blur is not None and StepBlur.plan(0.0, used, "cpu") is None
    tex = before + step
    blur(tex, before)
    torch.testing.assert_close(tex - before, step * gain, atol=1e-6, rtol=0)
