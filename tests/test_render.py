"""Both texture renderers against each other and against finite differences (real Mitsuba)."""

import numpy as np
import pytest
import torch

from sb_mitsuba.fragments import render_fragments
from sb_mitsuba.imageio import resize_image
from sb_mitsuba.render import TextureRenderer, render_from_fragments, render_lit
from sb_mitsuba.views import make_views, turntable_views

RES = 48


@pytest.fixture(scope="module")
def setup(spot):
    tex = resize_image(spot.texture, (64, 64)).astype(np.float32)
    views = make_views(spot.mesh.vertices, n=6, resolution=RES)
    renderer = TextureRenderer(spot.mesh, views, tex)
    frags = render_fragments(spot.mesh, views, renderer=renderer)
    return tex, views, renderer, frags


def test_mitsuba_and_fragment_renders_agree(setup):
    tex, views, renderer, frags = setup
    t = torch.tensor(tex)
    for i in range(len(views)):
        mask = frags.mask(i)
        a = render_from_fragments(t, frags.uv(i), mask)
        b, cov = renderer.render_mitsuba(t, i, centered=True)
        assert mask.any()
        assert torch.equal(cov > 0.5, mask)
        # 16-bit UV storage: 3e-5 UV units, i.e. ~0.002 texels here.
        assert (a - b).abs()[mask].max() < 2e-3


def test_antialiased_render_has_soft_silhouettes(setup):
    tex, views, renderer, frags = setup
    rgb, cov = renderer.render_mitsuba(torch.tensor(tex), 0, spp=16, seed=3)
    frac = ((cov > 0.01) & (cov < 0.99)).sum().item()
    assert frac > 0, "jittered samples must give fractional coverage at the silhouette"
    inner = cov > 0.999
    a = render_from_fragments(torch.tensor(tex), frags.uv(0), frags.mask(0))
    assert (a - rgb).abs()[inner].mean() < 0.03


def _loss_weights(seed):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(RES, RES, 3, generator=g, dtype=torch.float64)


def _seen_texels(frags, h, w):
    return frags.used_texels(h, w)


@pytest.mark.parametrize("path", ["fragments", "mitsuba"])
def test_gradients_match_central_differences(setup, path):
    tex, views, renderer, frags = setup
    view = 2
    wts = _loss_weights(0).float()

    def loss(t):
        if path == "fragments":
            img = render_from_fragments(t, frags.uv(view), frags.mask(view))
        else:
            img, _ = renderer.render_mitsuba(t, view, centered=True)
        return (img * wts).sum()

    t = torch.tensor(tex, requires_grad=True)
    loss(t).backward()
    grad = t.grad.numpy()
    seen = np.argwhere(np.abs(grad).sum(-1) > 1e-3)
    assert len(seen) > 10
    rng = np.random.default_rng(0)
    eps = 1e-2
    for r, c in seen[rng.choice(len(seen), 5, replace=False)]:
        for ch in range(3):
            tp = torch.tensor(tex)
            tm = torch.tensor(tex)
            tp[r, c, ch] += eps
            tm[r, c, ch] -= eps
            with torch.no_grad():
                fd = (loss(tp) - loss(tm)).item() / (2 * eps)
            assert abs(fd - grad[r, c, ch]) < 2e-2 * max(1.0, abs(fd)), (r, c, ch, fd)


@pytest.mark.parametrize("path", ["fragments", "mitsuba"])
def test_gradients_vanish_on_unseen_texels(setup, path):
    tex, views, renderer, frags = setup
    used = frags.used_texels(*tex.shape[:2])
    assert 0.05 < used.mean() < 0.95
    t = torch.tensor(tex, requires_grad=True)
    for i in range(len(views)):
        if path == "fragments":
            img = render_from_fragments(t, frags.uv(i), frags.mask(i))
        else:
            img, _ = renderer.render_mitsuba(t, i, centered=True)
        # One backward pass per Mitsuba render (see TextureRenderer.render_mitsuba).
        img.sum().backward()
    g = t.grad.abs().sum(-1).numpy()
    assert g[~used].max() == 0.0
    assert (g[used] > 0).mean() > 0.5


def test_lit_preview_is_shaded(spot):
    tex = resize_image(spot.texture, (64, 64)).astype(np.float32)
    views = turntable_views(spot.mesh.vertices, n=2, size=48)
    imgs = render_lit(spot.mesh, tex, views, spp=4)
    assert len(imgs) == 2 and imgs[0].shape == (48, 48, 3)
    # Lit: the object is not flat — its brightness varies more than the texture alone would
    # make a uniform grey mesh do, and the image is in [0, 1].
    grey = render_lit(spot.mesh, np.full((8, 8, 3), 0.7, np.float32), views, spp=4)[0]
    centre = grey[12:36, 12:36].mean(-1)
    assert centre.std() > 0.02
    assert 0.0 <= imgs[0].min() and imgs[0].max() <= 1.0
