"""optim/adam.py: the same numbers as torch.optim.Adam, and checkpoints that load into either."""

import copy

import torch

from sb_mitsuba.optim.adam import Adam


def _grads(n: int, shape, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(shape, generator=g) * 10 ** (i % 3 - 1) for i in range(n)]


def _run(opt, params, grads, lrs) -> None:
    for k, gr in enumerate(grads):
        for g in opt.param_groups:
            g["lr"] = lrs[k]
        opt.zero_grad(set_to_none=True)
        for p in params:
            p.grad = gr.clone()
        opt.step()


def test_steps_are_bit_identical_to_torch_adam():
    shape = (17, 9, 3)
    ours = torch.rand(shape)
    theirs = ours.clone()
    grads, lrs = _grads(12, shape), [0.01 * (1 - k / 20) for k in range(12)]
    _run(Adam([ours], lr=0.01), [ours], grads, lrs)
    _run(torch.optim.Adam([theirs], lr=0.01), [theirs], grads, lrs)
    assert torch.equal(ours, theirs)


def test_groups_and_a_parameter_without_gradient():
    a, b = torch.rand(5, 4), torch.rand(3)
    opt = Adam([{"params": [a], "lr": 0.1}, {"params": [b], "lr": 0.02}], lr=0.5)
    assert [g["lr"] for g in opt.param_groups] == [0.1, 0.02]
    a0, b0 = a.clone(), b.clone()
    a.grad = torch.ones_like(a)
    opt.step()
    assert torch.allclose(a, a0 - 0.1)  # Adam's first step: lr · sign(grad)
    assert torch.equal(b, b0)  # no gradient: not moved, no state
    assert set(opt.state_dict()["state"]) == {0}


def test_state_dict_round_trips_with_torch_adam():
    shape = (8, 8, 3)
    grads = _grads(10, shape, seed=1)
    x = torch.rand(shape)
    y = x.clone()
    mine = Adam([x], lr=0.01)
    _run(mine, [x], grads[:5], [0.01] * 5)
    torch_opt = torch.optim.Adam([y.copy_(x)], lr=0.5)
    torch_opt.load_state_dict(copy.deepcopy(mine.state_dict()))  # ours → torch's
    back = Adam([x], lr=0.5)
    back.load_state_dict(copy.deepcopy(torch_opt.state_dict()))  # torch's → ours
    assert back.param_groups[0]["lr"] == 0.01
    _run(back, [x], grads[5:], [0.01] * 5)
    _run(torch_opt, [y], grads[5:], [0.01] * 5)
    assert torch.equal(x, y)


def test_zero_grad():
    x = torch.rand(4)
    opt = Adam([x])
    x.grad = torch.ones(4)
    opt.zero_grad(set_to_none=False)
    assert torch.equal(x.grad, torch.zeros(4))
    opt.zero_grad()
    assert x.grad is None
