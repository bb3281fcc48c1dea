"""Edge tangent flow: analytic directions, angle sets, batching and masking."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.ndimage import distance_transform_edt, gaussian_filter
from skimage.draw import line as draw_line

from sb_mitsuba.flow.etf import (
    _SPATIAL_MAX_RADIUS,
    _smooth_fft,
    _smooth_spatial,
    _wm_split,
    angle_sets,
    edge_tangent_flow,
    flow_norms,
    flow_reach,
    set_angles,
)

N = 128
MARGIN = 16


def axial_error(a, b):
    d = torch.remainder(torch.as_tensor(a, dtype=torch.float64) - torch.as_tensor(b), math.pi)
    return torch.minimum(d, math.pi - d)


def grid(n: int = N):
    rows, cols = np.mgrid[0:n, 0:n].astype(np.float64)
    return cols, rows  # x (column), y (row, downwards)


def stripes(theta: float, period: float = 11.3, n: int = N) -> np.ndarray:
    """Sinusoidal stripes running along direction (cos θ, sin θ) in (x, y) = (column, row).

    The period is not an integer so that no pixel row/column sits exactly on a crest, where the
    Sobel gradient would vanish and Kang's flow is undefined (stays 0, see test_flat_is_zero).
    """
    x, y = grid(n)
    normal = -math.sin(theta) * x + math.cos(theta) * y
    return (0.5 + 0.5 * np.sin(2 * np.pi * normal / period)).astype(np.float32)


def interior(a: torch.Tensor, margin: int = MARGIN) -> torch.Tensor:
    return a[..., margin:-margin, margin:-margin]


@pytest.mark.parametrize("deg", [0.0, 30.0, 45.0, 90.0, 135.0, 160.0])
def test_stripes_direction(deg):
    theta = math.radians(deg)
    angle, mag = edge_tangent_flow(stripes(theta), radius=10, iterations=10)
    assert angle.dtype == torch.float32 and angle.shape == (N, N)
    assert float(angle.min()) >= 0 and float(angle.max()) < math.pi
    assert float(mag.min()) >= 0 and float(mag.max()) == pytest.approx(1.0)
    err = axial_error(interior(angle), theta)
    assert math.degrees(float(err.mean())) < 5.0
    assert math.degrees(float(torch.quantile(err, 0.95))) < 10.0


def test_concentric_circles():
    x, y = grid()
    c = (N - 1) / 2
    rho = np.hypot(x - c, y - c)
    img = (0.5 + 0.5 * np.cos(2 * np.pi * rho / 10.0)).astype(np.float32)
    angle, _ = edge_tangent_flow(img, radius=5, iterations=5)
    expected = np.arctan2(y - c, x - c) + np.pi / 2  # tangent to the circle
    keep = (rho > 12) & (rho < c - 8)
    err = axial_error(angle, expected)[torch.from_numpy(keep)]
    assert math.degrees(float(err.mean())) < 5.0


@pytest.mark.parametrize("deg", [20.0, 100.0])
def test_distance_to_line(deg):
    theta = math.radians(deg)
    c, L = N / 2, N
    r0, c0 = int(c - L * math.sin(theta)), int(c - L * math.cos(theta))
    r1, c1 = int(c + L * math.sin(theta)), int(c + L * math.cos(theta))
    rr, cc = draw_line(r0, c0, r1, c1)
    keep = (rr >= 0) & (rr < N) & (cc >= 0) & (cc < N)
    edges = np.zeros((N, N), bool)
    edges[rr[keep], cc[keep]] = True
    dist = distance_transform_edt(~edges)
    angle, mag = edge_tangent_flow(dist / dist.max(), radius=5, iterations=5)
    valid = interior(mag) > 0
    err = interior(axial_error(angle, theta))[valid]
    assert valid.float().mean() > 0.9
    assert math.degrees(float(err.mean())) < 5.0


def test_flat_is_zero():
    img = np.zeros((32, 32), np.float32)
    img[:, 16:] = 1.0
    angle, mag = edge_tangent_flow(img, radius=4, iterations=3)
    assert float(mag[:, :10].abs().max()) == 0.0 and float(angle[:, :10].abs().max()) == 0.0
    # The step is vertical (gradient along +x), so the edge tangent is vertical: π/2.
    assert float(axial_error(angle[:, 15:17], math.pi / 2).max()) < 1e-6


@pytest.mark.parametrize("radius", [2, _SPATIAL_MAX_RADIUS, _SPATIAL_MAX_RADIUS + 1])
def test_fft_matches_direct(radius):
    """The default method (spatial disk convolutions up to _SPATIAL_MAX_RADIUS, FFTs above)
    against the literal per-offset sum."""
    rng = np.random.default_rng(0)
    img = gaussian_filter(rng.random((48, 56)), 2)
    img = (img - img.min()) / (img.max() - img.min())
    mask = np.ones(img.shape, bool)
    mask[10:20, 5:40] = False
    for m in (None, mask):
        a_fft, g_fft = edge_tangent_flow(img, radius=radius, iterations=4, mask=m)
        a_dir, g_dir = edge_tangent_flow(img, radius=radius, iterations=4, mask=m,
                                         method="direct")
        assert float(axial_error(a_fft, a_dir).max()) < 1e-3
        assert torch.allclose(g_fft, g_dir)


def test_wm_split_accuracy():
    pu, qv = _wm_split()
    g = np.linspace(0, 1, 501)
    s = 2 * g - 1
    basis = np.polynomial.chebyshev.chebvander(s, pu.shape[0] - 1)
    approx = (basis @ pu) @ (basis @ qv).T
    exact = (1 + np.tanh(g[:, None] - g[None, :])) / 2
    assert np.abs(approx - exact).max() < 1e-6


def test_angle_sets():
    deg = torch.tensor([0.0, 2.4, 2.6, 177.6, 90.0, 179.99, 7.4, 7.6])
    sets = angle_sets(torch.deg2rad(deg), tau_deg=5.0)
    assert sets.dtype == torch.int64
    assert sets.tolist() == [0, 0, 1, 0, 18, 0, 1, 2]
    centres = set_angles(5.0)
    assert centres.shape == (36,) and centres.dtype == torch.float32
    assert torch.equal(angle_sets(centres, 5.0), torch.arange(36))
    assert float(centres[18]) == pytest.approx(math.pi / 2)
    assert angle_sets(torch.deg2rad(torch.tensor([44.0])), 45.0).tolist() == [1]
    with pytest.raises(ValueError):
        angle_sets(torch.zeros(1), 7.0)


def test_batch_matches_single():
    imgs = np.stack([stripes(math.radians(d), n=64) for d in (10.0, 70.0, 125.0)])
    rng = np.random.default_rng(1)
    masks = rng.random(imgs.shape) > 0.2
    a_b, g_b = edge_tangent_flow(torch.from_numpy(imgs), radius=5, iterations=3, mask=masks)
    assert a_b.shape == imgs.shape
    for i in range(len(imgs)):
        a_s, g_s = edge_tangent_flow(imgs[i], radius=5, iterations=3, mask=masks[i])
        assert float(axial_error(a_b[i], a_s).max()) < 1e-4
        assert torch.allclose(g_b[i], g_s)


def test_spatial_and_fft_convolutions_agree():
    """The two ways of doing the rank-K rewrite's disk convolutions give the same flow, and the
    spatial one gives an image the same bits in a batch as alone (one conv2d per image)."""
    rng = np.random.default_rng(2)
    b, h, w = 3, 40, 52
    ang = torch.from_numpy(gaussian_filter(rng.random((b, h, w)), (0, 3, 3)) * 20).float()
    tx, ty = torch.cos(ang), torch.sin(ang)
    ghat = torch.from_numpy(rng.random((b, h, w))).float()
    fg = torch.from_numpy(rng.random((b, h, w)) > 0.1)
    for radius in (2, 5):
        sx, sy = _smooth_spatial(tx, ty, ghat, fg, radius, 3)
        fx, fy = _smooth_fft(tx, ty, ghat, fg, radius, 3)
        assert float(axial_error(torch.atan2(sy, sx), torch.atan2(fy, fx)).max()) < 1e-4
        for i in range(b):
            ox, oy = _smooth_spatial(tx[i:i + 1], ty[i:i + 1], ghat[i:i + 1], fg[i:i + 1],
                                     radius, 3)
            assert torch.equal(ox[0], sx[i]) and torch.equal(oy[0], sy[i])


def test_a_crop_with_its_images_norms_has_the_images_flow_away_from_its_border():
    """The flow of a crop, normalised by its image's maxima (flow_norms), is the image's
    farther than flow_reach from the crop's border; with the crop's own maxima it is not."""
    rng = np.random.default_rng(3)
    img = gaussian_filter(rng.random((96, 96)), 4).astype(np.float32)
    img[10:20, 60:80] *= 4  # the image's steepest gradient, outside the crop
    img /= img.max()
    mask = rng.random(img.shape) > 0.05
    full, full_mag = edge_tangent_flow(img, radius=5, iterations=5, mask=mask)
    ys, xs = slice(30, 90), slice(5, 70)
    crop = torch.from_numpy(img[ys, xs])
    norms = flow_norms(torch.from_numpy(img)[None], torch.from_numpy(mask)[None])
    a, mag = edge_tangent_flow(crop, radius=5, iterations=5, mask=mask[ys, xs], norms=norms)
    r = flow_reach(5, 5)
    inner = (slice(r, -r), slice(r, -r))
    assert float(axial_error(a[inner], full[ys, xs][inner]).max()) < 1e-5
    torch.testing.assert_close(mag[inner], full_mag[ys, xs][inner])
    own, own_mag = edge_tangent_flow(crop, radius=5, iterations=5, mask=mask[ys, xs])
    assert float((own_mag[inner] - full_mag[ys, xs][inner]).abs().max()) > 0.1
    # nearer the border than the reach, the crop's flow may differ (it cannot see beyond it)
    assert float(axial_error(a, full[ys, xs]).max()) > 1e-3


def test_mask_pixels_stay_out():
    img = stripes(math.radians(30.0), n=64)
    mask = np.zeros(img.shape, bool)
    mask[:, :32] = True
    angle, mag = edge_tangent_flow(img, radius=6, iterations=4, mask=mask)
    angle0, _ = edge_tangent_flow(img, radius=6, iterations=0, mask=mask)
    bg = torch.from_numpy(~mask)
    # Not updated: background keeps its initial tangent; magnitude is 0 there.
    assert torch.equal(angle[bg], angle0[bg])
    assert float(mag[bg].abs().max()) == 0.0
    # Do not contribute: changing the background (beyond the Sobel footprint) changes nothing
    # inside the mask, while without the mask it does.
    other = img.copy()
    other[:, 34:] = stripes(math.radians(100.0), n=64)[:, 34:]
    angle_o, _ = edge_tangent_flow(other, radius=6, iterations=4, mask=mask)
    fg = torch.from_numpy(mask)
    assert float(axial_error(angle_o[fg], angle[fg]).max()) < 1e-5
    free, _ = edge_tangent_flow(img, radius=6, iterations=4)
    free_o, _ = edge_tangent_flow(other, radius=6, iterations=4)
    assert float(axial_error(free_o[fg], free[fg]).max()) > 0.1


def test_device_and_types_follow_input():
    img = torch.from_numpy(stripes(0.3, n=32)).double()
    angle, mag = edge_tangent_flow(img, radius=3, iterations=2)
    assert angle.device == img.device and angle.dtype == torch.float32
    assert mag.dtype == torch.float32
    if torch.cuda.is_available():
        a_cuda, _ = edge_tangent_flow(img.cuda(), radius=3, iterations=2)
        assert a_cuda.is_cuda
        assert float(axial_error(a_cuda.cpu(), angle).max()) < 1e-3
