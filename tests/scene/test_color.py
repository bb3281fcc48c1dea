"""Colour matching reproduces the style's mean and covariance on the used texels and maps
every texel with that map."""

import numpy as np
import torch

from sb_mitsuba.scene.color import color_transfer_matrix, match_colors, match_colors_regions


def stats(x):
    x = torch.as_tensor(x, dtype=torch.float64).reshape(-1, 3)
    mu = x.mean(0)
    return mu, (x - mu).T @ (x - mu) / x.shape[0]


def in_gamut(n, seed, centre, scale):
    g = torch.Generator().manual_seed(seed)
    mix = torch.tensor([[1.0, 0.3, 0.1], [0.2, 1.0, 0.4], [0.1, 0.2, 1.0]], dtype=torch.float64)
    noise = torch.randn(n, 3, generator=g, dtype=torch.float64)
    return torch.tensor(centre, dtype=torch.float64) + scale * noise @ mix


def test_transfer_matrix_matches_moments():
    src, dst = in_gamut(5000, 0, [0.3, 0.5, 0.4], 0.05), in_gamut(3000, 1, [0.6, 0.4, 0.5], 0.04)
    a, b = color_transfer_matrix(src, dst)
    y = src @ a.T + b
    for p, q in zip(stats(y), stats(dst), strict=True):
        assert torch.allclose(p, q, atol=1e-10)


def test_match_colors_fits_used_maps_all():
    h, w = 64, 64
    tex = in_gamut(h * w, 2, [0.5, 0.5, 0.5], 0.03).reshape(h, w, 3).float().numpy()
    used = np.zeros((h, w), bool)
    used[8:56, 4:60] = True
    style = in_gamut(4000, 3, [0.45, 0.55, 0.35], 0.06).float()
    assert float(style.min()) > 0 and float(style.max()) < 1
    out = match_colors(tex, used, style)
    assert isinstance(out, np.ndarray) and out.dtype == np.float32
    assert out[used].min() > 0 and out[used].max() < 1  # no clipping in this test
    for p, q in zip(stats(out[used]), stats(style), strict=True):
        assert torch.allclose(p, q, atol=1e-4)
    # the unused texels carry the same map (fitted on the used ones), not their own colours
    a, b = color_transfer_matrix(tex[used], style)
    want = (torch.from_numpy(tex[~used]).double() @ a.T + b).clamp(0, 1).numpy()
    assert np.abs(out[~used] - want).max() < 1e-6
    assert np.abs(out[~used] - tex[~used]).mean() > 0.02


def test_singular_source_is_finite():
    tex = torch.full((8, 8, 3), 0.5)
    tex[..., 0] = torch.linspace(0.2, 0.8, 64).reshape(8, 8)  # rank-1 colour covariance
    out = match_colors(tex, torch.ones(8, 8, dtype=torch.bool), in_gamut(500, 4, [.5] * 3, .05))
    assert torch.isfinite(out).all() and out.min() >= 0 and out.max() <= 1


def test_regions():
    h, w = 32, 32
    tex = in_gamut(h * w, 5, [0.5, 0.5, 0.5], 0.03).reshape(h, w, 3).float()
    used = torch.ones(h, w, dtype=torch.bool)
    used[:4] = False  # unused rows: mapped with their region's map, fitted on the used texels
    region = torch.full((h, w), -1, dtype=torch.int64)
    region[:, :12] = 0
    region[:, 20:] = 1
    s0, s1 = in_gamut(2000, 6, [0.3, 0.3, 0.6], 0.04), in_gamut(2000, 7, [0.7, 0.6, 0.3], 0.04)
    out = match_colors_regions(tex, used, region, [s0, s1])
    assert torch.equal(out[region == -1], tex[region == -1])
    for s, pix in ((0, s0), (1, s1)):
        fit = used & (region == s)
        for p, q in zip(stats(out[fit]), stats(pix), strict=True):
            assert torch.allclose(p, q, atol=1e-4)
        a, b = color_transfer_matrix(tex[fit], pix)
        rest = ~used & (region == s)
        want = (tex[rest].double() @ a.T.double() + b.double()).clamp(0, 1).float()
        assert torch.allclose(out[rest], want, atol=1e-6)
