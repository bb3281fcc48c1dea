"""Fragments: pixel-centre UVs, compact storage, cache, used texels (real Mitsuba renders)."""

import numpy as np
import pytest

from sb_mitsuba.render.fragments import Fragments, dequantize_uv, quantize_uv, render_fragments
from sb_mitsuba.render.render import TextureRenderer
from sb_mitsuba.scene.views import make_views


def test_uv_quantization_is_accurate_over_the_extended_range():
    uv = np.linspace(-0.45, 1.45, 10001, dtype=np.float32)
    back = dequantize_uv(quantize_uv(uv)).numpy()
    assert np.abs(back - uv).max() < 2e-5  # 0.04 texel at 2048²


def test_fragments_are_exact_pixel_centre_hits(spot):
    import drjit as dr
    import mitsuba as mi

    views = make_views(spot.mesh.vertices, n=3, resolution=40)
    renderer = TextureRenderer(spot.mesh, views)
    frags = render_fragments(spot.mesh, views, renderer=renderer)
    for i in range(3):
        renderer.set_view(i)
        sensor = renderer.scene.sensors()[0]
        r = views.resolution
        jj, ii = np.meshgrid(np.arange(r), np.arange(r))
        pos = mi.Point2f(((jj.ravel() + 0.5) / r).astype(np.float32),
                         ((ii.ravel() + 0.5) / r).astype(np.float32))
        ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5))
        si = renderer.scene.ray_intersect(ray)
        hit = np.array(si.is_valid()).reshape(r, r)
        uv = np.stack([np.array(si.uv.x), np.array(si.uv.y)], -1).reshape(r, r, 2)
        assert np.array_equal(frags.mask(i).numpy(), hit)
        got = frags.uv(i).numpy()
        assert np.abs(got - uv)[hit].max() < 3e-5
        dr.eval()


def test_cache_roundtrip_and_corruption_rebuilds(spot, tmp_path):
    views = make_views(spot.mesh.vertices, n=2, resolution=32)
    a = render_fragments(spot.mesh, views, cache_dir=tmp_path)
    files = list(tmp_path.glob("fragments-*.npz"))
    assert len(files) == 1
    b = render_fragments(spot.mesh, views, cache_dir=tmp_path)
    assert np.array_equal(a.uv_q, b.uv_q) and np.array_equal(a.mask_bits, b.mask_bits)
    # Truncate the cache: loading refuses it, and render_fragments rebuilds it.
    data = files[0].read_bytes()
    files[0].write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError):
        Fragments.load(files[0])
    c = render_fragments(spot.mesh, views, cache_dir=tmp_path)
    assert np.array_equal(a.uv_q, c.uv_q)
    assert Fragments.load(files[0]).resolution == 32
    # Different views → different key.
    render_fragments(spot.mesh, views.with_resolution(24), cache_dir=tmp_path)
    assert len(list(tmp_path.glob("fragments-*.npz"))) == 2


def test_used_texels_cover_the_islands_only(spot):
    views = make_views(spot.mesh.vertices, n=24, resolution=96)
    frags = render_fragments(spot.mesh, views)
    used = frags.used_texels(128, 128)
    # spot's atlas leaves gutters: some texels are unused, most island texels are seen.
    assert 0.2 < used.mean() < 0.9
    # The grey guidance texture marks texels outside every chart with 128: none are used.
    from sb_mitsuba.scene.imageio import resize_image

    outside = resize_image(spot.guide, (128, 128), nearest=True)
    outside = np.abs(outside - 128 / 255) < 1e-3
    # Bilinear taps reach one texel past a chart's edge (plus one for the nearest resize).
    from scipy.ndimage import binary_erosion

    far_outside = binary_erosion(outside, iterations=2)
    assert far_outside.mean() > 0.2
    # spot's u dips to -0.052, which wraps to the right edge: a handful of texels there.
    assert (used & far_outside).sum() <= 0.002 * far_outside.sum()


def test_view_counts_count_the_views_that_reach_each_texel(spot):
    views = make_views(spot.mesh.vertices, n=12, resolution=64)
    frags = render_fragments(spot.mesh, views)
    counts = frags.view_counts(96, 96)
    assert counts.dtype == np.int32 and counts.max() <= 12
    assert np.array_equal(counts > 0, frags.used_texels(96, 96))
    # by hand: the sum over views of each view's own used-texel mask
    from sb_mitsuba.render.render import used_texel_mask

    want = sum(used_texel_mask(frags.uv(i), frags.mask(i), 96, 96).astype(np.int32)
               for i in range(len(frags)))
    assert np.array_equal(counts, want)
    assert counts.max() >= 4  # some texels are seen by several views

