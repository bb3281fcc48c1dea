"""Both texture renderers against each other and against finite differences (real Mitsuba)."""

import numpy as np
import pytest
import torch

from sb_mitsuba.render.fragments import render_fragments
from sb_mitsuba.render.render import (
    TextureRenderer,
    render_from_fragments,
    render_lit,
    render_supersampled,
    sample_texture,
    used_texel_mask,
)
from sb_mitsuba.scene.imageio import resize_image
from sb_mitsuba.scene.scene import FILTER_TYPES, WRAP_MODES, load_scene
from sb_mitsuba.scene.views import make_views, turntable_views

RES = 48
#: Every (filter_type, wrap_mode) pair of Mitsuba's bitmap plugin.
SAMPLINGS = [(f, w) for f in FILTER_TYPES for w in WRAP_MODES]


@pytest.fixture(scope="module")
def setup(spot_rendering):
    return spot_rendering(RES)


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


def test_one_sensor_reposed_for_every_view_renders_each_view_as_a_fresh_renderer_does(
        setup):
    """The differentiable render keeps one sensor per kind of sampler and re-poses it (a
    sensor per view kept each view's film: gigabytes over the paper preset's 250 views):
    rendering views and windows in any order gives what a renderer that never rendered
    another view gives, gradients included."""
    tex, views, renderer, frags = setup
    wins = [None, (slice(8, 40), slice(4, 44)), None, (slice(0, 24), slice(10, 48))]
    order = [(2, wins[1]), (0, None), (1, wins[3]), (2, wins[1]), (0, wins[3])]
    for view, win in order:
        out = []
        for r in (renderer, TextureRenderer(renderer.mesh, views, tex)):
            t = torch.tensor(tex, requires_grad=True)
            rgb, _ = r.render_mitsuba(t, view, spp=4, seed=5, window=win)
            rgb.sum().backward()
            out.append((rgb.detach(), t.grad))
        (a, ga), (b, gb) = out
        assert torch.equal(a, b), (view, win)
        assert torch.allclose(ga, gb, atol=1e-6) and ga.abs().sum() > 0
    assert len(renderer._ad_sensors) <= 3  # centred, jittered, stratified: not one per view


def test_windowed_mitsuba_render_is_the_window_of_the_whole_view(setup):
    """The loop renders only the loss's window (a film of its size, ``window_camera``): centred,
    it equals that window of the whole render, and its gradient reaches the same texels with
    the same values."""
    tex, views, renderer, frags = setup
    view = 1
    win = ys, xs = slice(8, 40), slice(4, 44)  # not square, off the corner, through the object
    assert frags.mask(view)[win].any() and not frags.mask(view)[win].all()
    wts = _loss_weights(1).float()[win]
    grads = []
    for w in (None, win):
        t = torch.tensor(tex, requires_grad=True)
        rgb, cov = renderer.render_mitsuba(t, view, centered=True, window=w)
        if w is None:
            full_rgb, full_cov = rgb.detach(), cov.detach()
            rgb, cov = rgb[win], cov[win]
        else:
            assert rgb.shape == (ys.stop - ys.start, xs.stop - xs.start, 3)
            assert torch.allclose(rgb.detach(), full_rgb[win], atol=1e-6)
            assert torch.equal(cov.detach(), full_cov[win])
        (rgb * wts).sum().backward()
        grads.append(t.grad.clone())
    assert grads[0].abs().sum() > 0
    # the same texels, the same values up to float rounding (gradients up to ~2 here)
    assert torch.equal(grads[0] != 0, grads[1] != 0)
    assert torch.allclose(grads[0], grads[1], rtol=1e-5, atol=1e-4)


def test_a_window_moved_in_its_view_compiles_no_kernel(setup):
    """A touch-up renders another part of a window at each step: a window of the same size at
    another place reuses the kernels of the forward and backward pass (its place is an opaque
    camera value, not a literal of the kernels as a film crop's offset is)."""
    import drjit as dr

    tex, views, renderer, frags = setup
    t = torch.tensor(tex, requires_grad=True)

    def render(y, x):
        rgb, _ = renderer.render_mitsuba(t, 1, spp=4, seed=3,
                                         window=(slice(y, y + 24), slice(x, x + 20)))
        rgb.sum().backward()

    render(4, 6)  # this size's kernels: compiled, or loaded from Dr.Jit's cache
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # returns and clears the history
        for y, x in [(10, 20), (0, 0), (24, 28)]:
            render(y, x)
        launched = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert launched and all(k["cache_hit"] for k in launched), \
        [k["cache_hit"] for k in launched]


def test_samples_per_pixel_cover_the_footprint():
    from sb_mitsuba.render.footprint import MAX_SPP, MIN_SPP, samples_per_pixel

    assert samples_per_pixel(0.5) == MIN_SPP == 4
    assert samples_per_pixel(2.0) == 4 and samples_per_pixel(2.01) == 9
    assert samples_per_pixel(3.5) == 16 == MAX_SPP and samples_per_pixel(9.0) == MAX_SPP
    assert samples_per_pixel(float("nan")) == MIN_SPP


def _loss_weights(seed):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(RES, RES, 3, generator=g, dtype=torch.float64)


def _seen_texels(frags, h, w):
    return frags.used_texels(h, w)


@pytest.mark.parametrize("path", ["fragments", "mitsuba"])
def test_gradients_match_central_differences(setup, path, central_difference):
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
            fd = central_difference(loss, tex, r, c, ch, eps)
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


def _uvs_beyond_the_unit_square(n: int, seed: int = 0) -> torch.Tensor:
    """``(n, 2)`` float32 UVs in [-1.7, 2.6]²: inside, left/above and right/below [0, 1]."""
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, 2, generator=g) * 4.3 - 1.7


@pytest.mark.parametrize("filter_type,wrap_mode", SAMPLINGS)
def test_lookup_equals_mitsubas_bitmap(variant, filter_type, wrap_mode):
    """The fragment path's lookup equals Mitsuba's own ``bitmap`` plugin evaluated at the same
    UVs, for each filter and wrap mode, on a non-square texture and at UVs outside [0, 1]."""
    from sb_mitsuba.render.render import _bitmap, _mi

    mi = _mi()
    tex = np.random.default_rng(1).random((5, 7, 3), dtype=np.float32)
    uv = _uvs_beyond_the_unit_square(4000)
    bitmap = mi.load_dict(_bitmap(tex, filter_type=filter_type, wrap_mode=wrap_mode))
    si = mi.SurfaceInteraction3f()
    si.uv = mi.Point2f(uv[:, 0].numpy(), uv[:, 1].numpy())
    ref = np.array(bitmap.eval(si))
    ref = ref.T if ref.shape[0] == 3 else ref
    ours = sample_texture(torch.from_numpy(tex), uv, filter_type=filter_type,
                          wrap_mode=wrap_mode).numpy()
    assert ours.shape == ref.shape == (4000, 3)
    np.testing.assert_allclose(ours, ref, atol=2e-6)


@pytest.mark.parametrize("filter_type,wrap_mode", SAMPLINGS)
def test_used_texels_are_the_lookups_gradient_support(filter_type, wrap_mode):
    """``used_texel_mask`` marks exactly the texels the lookups read (nonzero gradient)."""
    h, w = 16, 16
    uv = _uvs_beyond_the_unit_square(30, seed=2)
    mask = torch.ones(30, dtype=torch.bool)
    mask[::5] = False
    t = torch.zeros(h, w, 3, requires_grad=True)
    sample_texture(t, uv[mask], filter_type=filter_type, wrap_mode=wrap_mode).sum().backward()
    support = t.grad.abs().sum(-1).numpy() > 0
    used = used_texel_mask(uv, mask, h, w, filter_type=filter_type, wrap_mode=wrap_mode)
    assert 0 < used.sum() < h * w
    np.testing.assert_array_equal(used, support)


def _scene_xml(tmp_path, spot, filter_type: str | None, wrap_mode: str | None):
    """spot's geometry with a 12² copy of its texture (texels span several pixels), the
    bitmap's ``filter_type`` / ``wrap_mode`` set where given."""
    from sb_mitsuba.scene.imageio import save_image

    save_image(tmp_path / "small.png", resize_image(spot.texture, (12, 12)))
    extra = "".join(f'<string name="{k}" value="{v}"/>' for k, v in
                    (("filter_type", filter_type), ("wrap_mode", wrap_mode)) if v)
    obj = (spot.source.parent / "spot_triangulated.obj").resolve()
    xml = tmp_path / f"spot_{filter_type}_{wrap_mode}.xml"
    xml.write_text(f'<scene version="3.0.0"><shape type="obj"><string name="filename" '
                   f'value="{obj}"/><bsdf type="diffuse"><texture type="bitmap" '
                   f'name="reflectance"><string name="filename" value="small.png"/>{extra}'
                   "</texture></bsdf></shape></scene>")
    return load_scene(xml)


def test_scene_with_nearest_filter_renders_differently(spot, tmp_path):
    """A scene XML whose bitmap says ``filter_type="nearest"`` renders blocky on both paths
    and in the lit previews, unlike the same scene with the default (bilinear)."""
    nearest = _scene_xml(tmp_path, spot, "nearest", "clamp")
    default = _scene_xml(tmp_path, spot, None, None)
    assert nearest.sampling == {"filter_type": "nearest", "wrap_mode": "clamp"}
    assert default.sampling == {"filter_type": "bilinear", "wrap_mode": "repeat"}
    views = make_views(spot.mesh.vertices, n=6, resolution=RES)
    frags = render_fragments(spot.mesh, views)
    tex = torch.from_numpy(nearest.texture)
    for i in (0, 3):
        m = frags.mask(i)
        a = {n: render_from_fragments(tex, frags.uv(i), m, **sc.sampling)
             for n, sc in (("nearest", nearest), ("default", default))}
        b = {n: TextureRenderer(sc.mesh, views, nearest.texture, **sc.sampling)
             .render_mitsuba(tex, i, centered=True)[0] for n, sc in (("nearest", nearest),
                                                                     ("default", default))}
        # Each path honours the setting ...
        for fr, mit in ((a["nearest"], b["nearest"]), (a["default"], b["default"])):
            off = ((fr - mit).abs().amax(-1) > 2e-3)[m]
            assert off.float().mean() < 0.02  # (16-bit UVs: a few pixels on a texel edge)
        # ... and nearest is another picture than bilinear.
        assert (a["nearest"] - a["default"]).abs()[m].mean() > 0.01
        assert (b["nearest"] - b["default"]).abs()[m].mean() > 0.01
    lit = turntable_views(spot.mesh.vertices, n=1, size=RES)
    ln = render_lit(spot.mesh, nearest.texture, lit, spp=4, **nearest.sampling)[0]
    ld = render_lit(spot.mesh, nearest.texture, lit, spp=4, **default.sampling)[0]
    # Same seed, same samples: only the lookup differs (measured 0.0053 over the whole image).
    assert np.abs(ln - ld).mean() > 0.002


def test_fragment_render_looks_up_covered_pixels_only_with_the_same_values():
    """render_from_fragments samples only covered pixels; values and gradients are those of
    sampling every pixel and masking (the formula it replaced), bit for bit."""
    import torch

    from sb_mitsuba.render.render import render_from_fragments, sample_texture

    g = torch.Generator().manual_seed(0)
    tex = torch.rand(16, 12, 3, generator=g, requires_grad=True)
    uv = torch.rand(20, 24, 2, generator=g) * 1.4 - 0.2
    mask = torch.rand(20, 24, generator=g) > 0.6
    out = render_from_fragments(tex, uv, mask, 0.25)
    m = mask[..., None].float()
    ref = sample_texture(tex, uv) * m + (1 - m) * 0.25
    assert torch.equal(out, ref)
    w = torch.rand(20, 24, 3, generator=g)
    (ga,) = torch.autograd.grad((out * w).sum(), tex)
    (gb,) = torch.autograd.grad((ref * w).sum(), tex)
    assert torch.allclose(ga, gb, atol=1e-6) and ga.abs().sum() > 0


def _composited(rgb, cov, background=1.0):
    return rgb + (1 - cov)[..., None] * background


@pytest.mark.parametrize("k", [1, 2, 3])
def test_supersampled_fragments_equal_mitsubas_stratified_render(setup, spot, k):
    """k×k sub-pixel fragments (a k·R film), averaged and composited, equal Mitsuba's render
    with a stratified, non-jittered k×k sampler over the white background: the same coverage
    (fractional on the silhouette) and the same colours, inside and on the silhouette; k = 1
    is the fragment render and Mitsuba's centred render."""
    tex, views, renderer, frags = setup
    t = torch.tensor(tex)
    sub = frags if k == 1 else render_fragments(spot.mesh, views.with_resolution(k * RES))
    for i in range(3):
        ours = render_supersampled(t, sub.uv(i), sub.mask(i), k, 1.0)
        rgb, cov = renderer.render_mitsuba(t, i, grid=k)
        ref = _composited(rgb, cov)
        ours_cov = sub.mask(i).float().reshape(RES, k, RES, k).mean((1, 3))
        assert torch.equal(ours_cov, cov)  # the same k² rays hit the mesh
        edge = (cov > 0) & (cov < 1)
        inner = cov == 1
        assert (edge.sum() > 40) == (k > 1) and inner.sum() > 200
        err = (ours - ref).abs().amax(-1)
        # 16-bit UV storage: 3e-5 UV units, ~0.002 texels; measured ≤ 4e-4.
        assert err[inner].max() < 2e-3 and err[edge | (cov == 0)].max() < 2e-3, k
        if k == 1:
            centred, ccov = renderer.render_mitsuba(t, i, centered=True)
            assert torch.equal(ccov, cov)
            assert torch.equal(ours, render_from_fragments(t, frags.uv(i), frags.mask(i), 1.0))
            assert (ours - _composited(centred, ccov)).abs().max() < 2e-3


def test_supersampled_render_gradients(setup, spot, central_difference):
    """The supersampled render's gradient w.r.t. the texture is the mean of its k² single-tap
    renders' gradients, equals central differences and Mitsuba's k×k stratified render's."""
    tex, views, renderer, frags = setup
    k, view = 2, 2
    sub = render_fragments(spot.mesh, views.with_resolution(k * RES))
    uv, mask = sub.uv(view), sub.mask(view)
    wts = _loss_weights(1).float()

    def loss(t):
        # background 0: the constant off the mesh would only cost float32 digits in the sum
        return (render_supersampled(t, uv, mask, k, 0.0) * wts).sum()

    t = torch.tensor(tex, requires_grad=True)
    loss(t).backward()
    grad = t.grad.numpy()
    taps = torch.zeros_like(t)
    for a in range(k):
        for b in range(k):
            s = torch.tensor(tex, requires_grad=True)
            (render_from_fragments(s, uv[a::k, b::k], mask[a::k, b::k]) * wts).sum().backward()
            taps += s.grad
    np.testing.assert_allclose(grad, taps.numpy() / k**2, atol=1e-6)
    m = torch.tensor(tex, requires_grad=True)
    rgb, cov = renderer.render_mitsuba(m, view, grid=k)
    (rgb * wts).sum().backward()  # Mitsuba's rgb is premultiplied (background 0)
    seen = np.abs(grad).sum(-1) > 1e-3
    assert seen.sum() > 10
    np.testing.assert_allclose(m.grad.numpy(), grad, atol=2e-3)
    rng = np.random.default_rng(0)
    cells = np.argwhere(seen)
    for r, c in cells[rng.choice(len(cells), 4, replace=False)]:
        for ch in range(3):
            fd = central_difference(loss, tex, r, c, ch, 1e-2)
            assert abs(fd - grad[r, c, ch]) < 2e-2 * max(1.0, abs(fd)), (r, c, ch, fd)
