"""Laplacian-pyramid Adam: exact decomposition, steps that land on coarse levels, restores."""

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
