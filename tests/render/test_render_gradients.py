"""Mitsuba's differentiable render off the pixel centre: gradients against finite differences.

``tests/test_render.py`` checks the gradients of the centred render (one sample at each pixel
centre, the same lookups as the fragment path). The optimization's ``--renderer mitsuba``
renders with ``spp`` *jittered* samples per pixel through a box filter, so every pixel
averages lookups at off-centre UVs and silhouette pixels are partly covered.

Mitsuba's backward pass draws its own samples (seed ``seed_grad``, by default derived from
``seed``; equal seeds are refused), so the gradient returned with a render of seed ``a`` is the
exact gradient of the render of seed ``seed_grad``. Here, for several ``spp`` and two views,
that gradient of a random linear functional is compared with central differences of the
render of seed ``seed_grad``. The render is linear in the texture, so the differences are exact
up to float rounding.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sb_mitsuba.render.render import used_texel_mask

RES = 40
VIEWS = (1, 4)


@pytest.fixture(scope="module")
def setup(spot_rendering):
    tex, _, renderer, frags = spot_rendering(RES)
    return tex, renderer, frags


def _weights(seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(RES, RES, 3, generator=g, dtype=torch.float64)


def _default_seed_grad(seed: int) -> int:
    import mitsuba as mi

    return int(mi.sample_tea_32(seed, 1)[0])


@pytest.mark.parametrize("view", VIEWS)
@pytest.mark.parametrize("spp", [1, 3, 8])
def test_jittered_render_gradients_match_central_differences(setup, view, spp, central_difference):
    tex, renderer, frags = setup
    wts = _weights(view * 10 + spp)
    seed, seed_grad = 7 + spp, 1000 + spp

    def loss(t: torch.Tensor, s: int, s_grad: int | None = None) -> torch.Tensor:
        img, _ = renderer.render_mitsuba(t, view, spp=spp, seed=s, seed_grad=s_grad)
        return (img.double() * wts).sum()

    t = torch.tensor(tex, requires_grad=True)
    loss(t, seed, seed_grad).backward()
    grad = t.grad.numpy().astype(np.float64)

    # Off-centre for real: the jittered render differs from the centred one, and its
    # gradient reaches texels that this view's pixel-centre lookups never touch.
    with torch.no_grad():
        centred, _ = renderer.render_mitsuba(torch.tensor(tex), view, centered=True)
        jittered, cov = renderer.render_mitsuba(torch.tensor(tex), view, spp=spp,
                                                seed=seed_grad)
    assert (centred - jittered).abs().max() > 1e-3
    at_centres = used_texel_mask(frags.uv(view), frags.mask(view), *tex.shape[:2])
    seen = np.abs(grad).sum(-1) > 1e-6
    assert (seen & ~at_centres).any(), "jittered samples must reach beyond the centre lookups"
    if spp > 1:  # antialiased silhouette: some pixels are partly covered
        assert ((cov > 0.01) & (cov < 0.99)).any()

    # Texels to check: some that only off-centre samples read, the rest at random.
    rng = np.random.default_rng(view * 100 + spp)
    off = np.argwhere(seen & ~at_centres)
    anyg = np.argwhere(seen)
    picks = [tuple(p) for p in off[rng.choice(len(off), min(3, len(off)), replace=False)]]
    picks += [tuple(p) for p in anyg[rng.choice(len(anyg), 4, replace=False)]]
    eps = 0.05
    for r, c in picks:
        for ch in range(3):
            fd = central_difference(lambda t: loss(t, seed_grad), tex, r, c, ch, eps)
            assert abs(fd - grad[r, c, ch]) < 1e-3 + 1e-3 * abs(fd), (
                view, spp, (r, c, ch), fd, grad[r, c, ch])


@pytest.mark.parametrize("view", VIEWS)
def test_default_backward_samples_are_decorrelated_and_summed_exactly(setup, view):
    """With the default ``seed_grad`` the backward pass uses the samples of seed
    ``mi.sample_tea_32(seed, 1)[0]``: d(sum of the render)/d(texture), summed over all texels
    and channels, is 3 × the coverage of *that* render (each sample's bilinear weights sum to
    1), not of the returned one."""
    tex, renderer, _ = setup
    for spp in (2, 5):
        seed = 11 + spp
        t = torch.tensor(tex, requires_grad=True)
        img, cov_fwd = renderer.render_mitsuba(t, view, spp=spp, seed=seed)
        img.sum().backward()
        total = float(t.grad.double().sum())
        with torch.no_grad():
            _, cov_bwd = renderer.render_mitsuba(torch.tensor(tex), view, spp=spp,
                                                 seed=_default_seed_grad(seed))
        expected = 3.0 * float(cov_bwd.double().sum())
        assert abs(total - expected) < 1e-4 * expected, (spp, total, expected)
        # ... and the forward render's own coverage differs (other samples).
        assert abs(3.0 * float(cov_fwd.detach().double().sum()) - expected) > 1e-3
