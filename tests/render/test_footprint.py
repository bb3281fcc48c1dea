"""Footprint cosine of the plane's views against the analytic cosine of the view angle."""

import numpy as np
import torch

from sb_mitsuba.render.footprint import footprint_cosine, obliqueness_weights, scale_gradient
from sb_mitsuba.scene import synthetic


def test_footprint_cosine_of_an_affine_map():
    # a pixel grid mapped by uv = A (x, y) with A = R · diag(1, 0.5): cos = 0.5 everywhere
    y, x = np.mgrid[0:16, 0:16].astype(np.float64)
    c, s = np.cos(0.4), np.sin(0.4)
    a = np.array([[c, -s], [s, c]]) @ np.diag([1.0, 0.5]) * 0.01
    uv = np.einsum("ij,jhw->hwi", a, np.stack([x, y]))
    m = np.ones((16, 16), bool)
    m[:, :3] = False
    cos = footprint_cosine(uv, m)
    np.testing.assert_allclose(cos[m], 0.5, atol=1e-6)
    assert (cos[~m] == 0).all()
    w = obliqueness_weights(uv, m, cos_min=0.6)
    assert (w == 0).all()


def test_footprint_cosine_on_plane_views(variant, tmp_path):
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.views import make_views

    mesh = synthetic.plane_mesh(2)
    views = make_views(mesh.vertices, 12, 64)
    frags = render_fragments(mesh, views, cache_dir=tmp_path)
    for i in range(len(views)):
        m = frags.mask(i).numpy()
        if m.sum() < 50:
            continue
        d = views.origins[i] - views.center
        analytic = abs(d[2]) / np.linalg.norm(d)  # at the plane's centre
        cos = footprint_cosine(frags.uv(i).numpy(), m, (256, 256))
        # perspective varies the angle across the plane (fov ≈ 48°): compare the median
        assert abs(float(np.median(cos[m])) - analytic) < 0.08, (i, analytic)


def test_scale_gradient_scales_only_the_backward_pass():
    x = torch.ones(2, 2, 3, requires_grad=True)
    w = torch.tensor([[0.0, 1.0], [0.5, 2.0]])
    y = scale_gradient(x * 3, w)
    assert torch.equal(y, torch.full((2, 2, 3), 3.0))
    y.sum().backward()
    assert torch.equal(x.grad[..., 0], 3 * w)


def test_widen_lines_makes_every_line_at_least_the_footprint_wide():
    from sb_mitsuba.render.footprint import widen_lines

    g = synthetic.line_guide(64, 0.0, period=16, width=2.0)  # 4 horizontal 2-texel lines
    dark = (g < 0.4).sum(0)  # dark texels per column
    w = widen_lines(g, 3.2)  # ceil → 4 → odd → a 5-texel erosion: each line 2 + 4 wide
    assert (dark == 4 * 2).all() and ((w < 0.4).sum(0) == 4 * 6).all()
    assert widen_lines(g, 1.2) is not None and (widen_lines(g, 1.2) == g).all()


def test_best_footprint_scales_with_the_texture_and_stays_under_the_median_view(spot):
    from sb_mitsuba.evaluate.texture_metrics import chart_mask
    from sb_mitsuba.render.footprint import best_footprint, texels_per_pixel
    from sb_mitsuba.render.fragments import Fragments, render_fragments
    from sb_mitsuba.scene.views import make_views

    views = make_views(spot.mesh.vertices, n=16, resolution=96)
    frags = render_fragments(spot.mesh, views)
    small, large = best_footprint(frags, (128, 128)), best_footprint(frags, (256, 256))
    assert small.dtype == np.float32 and small.shape == (128, 128)
    chart = chart_mask(spot.mesh, (128, 128))
    # twice the texels per side: twice the footprint, texel for texel
    from sb_mitsuba.scene.imageio import resize_image

    ratio = resize_image(large, (128, 128))[chart] / small[chart]
    assert abs(float(np.median(ratio)) - 2.0) < 0.2  # (the minimum of fewer splats at 256²)
    # a minimum over views: half the views see the texels coarser (on the median texel)
    half = Fragments(frags.uv_q[::2], frags.mask_bits[::2], frags.resolution)
    fewer = best_footprint(half, (128, 128))
    assert float(np.median(fewer[chart] / small[chart])) > 1.05
    assert 0.3 < texels_per_pixel(frags, (128, 128)) < float(small[chart].max())


def test_a_lower_density_quantile_gives_a_larger_texture_at_that_quantiles_density(spot):
    from sb_mitsuba.render.footprint import (
        density_matched_shape,
        pixel_texel_density,
        texels_per_pixel,
    )
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.views import make_views

    frags = render_fragments(spot.mesh, make_views(spot.mesh.vertices, n=8, resolution=96))
    shape = (1024, 1024)
    rho = np.concatenate([pixel_texel_density(frags.uv(i), frags.mask(i), shape)
                          for i in range(len(frags))])
    for q in (0.25, 0.5):  # the shape divides by the density at that share of the pixels
        m = texels_per_pixel(frags, shape, quantile=q)
        assert abs(float((rho < m).mean()) - q) < 0.01
        assert density_matched_shape(shape, frags, q) == (round(1024 / m),) * 2
    median, lower = density_matched_shape(shape, frags), density_matched_shape(shape, frags, 0.25)
    assert lower[0] > 1.2 * median[0]
