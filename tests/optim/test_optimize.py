"""End to end on the tiny preset (real Mitsuba, VGG and NNFM; seconds, not minutes)."""

import json

import numpy as np
import pytest

from sb_mitsuba.config import make_config, scale_factors
from sb_mitsuba.optim.optimize import stylize
from sb_mitsuba.optim.precompute import prepare, style_regions
from sb_mitsuba.render.footprint import scale_sizes
from sb_mitsuba.scene.imageio import load_image, scaled_size
from sb_mitsuba.style.style import Style

STYLE = "scenes/styles/starry_night.jpg"


def test_scale_factors_and_sizes():
    assert scale_factors(2) == [0.5, 1.0]
    assert scale_factors(3) == [0.25, 0.5, 1.0]
    assert scaled_size((1024, 512), 256) == (256, 128)
    cfg = make_config("preview")  # texture_size 1024: the long side at the last scale
    assert scale_sizes(256, (512, 256), 0.5, cfg.texture_size) == (128, (512, 256))
    assert scale_sizes(256, (512, 256), 1.0, cfg.texture_size) == (256, (1024, 512))
    assert scale_sizes(40, (300, 600), 0.5, 0) == (
        32, (150, 300))  # 0 = the input's size; 32 px at least


def test_style_regions_order_by_luminance():
    m = np.zeros((4, 4, 3), np.float32)
    m[:, 2:] = [1.0, 0.5, 0.0]  # orange: brighter than black
    m[0, 0] = [0.02, 0.02, 0.02]  # an antialiasing speck joins the nearest region
    ids = style_regions(m, 2)
    assert ids[:, :2].max() == 0 and ids[:, 2:].min() == 1


@pytest.fixture(scope="module")
def tiny_run(spot, tmp_path_factory):
    cfg = make_config("tiny", iterations=12)
    cache = tmp_path_factory.mktemp("cache")
    style = Style(load_image(STYLE))
    r1 = stylize(spot, [style], cfg, cache_dir=cache)
    r2 = stylize(spot, [style], cfg, cache_dir=cache)
    return cfg, r1, r2


def test_loss_falls_on_every_view(spot):
    """The objective, averaged over all views of the finest scale, is lower after optimizing
    than for the colour-matched start (views are random per step, so compare on all)."""
    import torch

    from sb_mitsuba.optim.objectives import objective_for
    from sb_mitsuba.optim.optimize import optimize
    from sb_mitsuba.render.render import render_from_fragments

    cfg = make_config("tiny", iterations=25, scales=1)
    scales, _, _ = prepare(spot, [Style(load_image(STYLE))], cfg)
    data = scales[-1]
    result = optimize(cfg, scales)
    objective = objective_for(cfg, data)

    def mean_loss(tex):
        t = torch.from_numpy(np.ascontiguousarray(tex, np.float32))
        total = 0.0
        for v in range(len(data.views)):
            img = render_from_fragments(t, data.fragments.uv(v), data.fragments.mask(v), 1.0)
            total += objective(img, v)[1]["style"]
        return total / len(data.views)

    before, after = mean_loss(data.original), mean_loss(result.texture)
    assert after < before - 0.01, (before, after)


def test_only_used_texels_change(tiny_run):
    _, r, _ = tiny_run
    diff = np.abs(r.texture - r.original).sum(-1)
    assert diff[~r.used].max() == 0.0
    assert (diff[r.used] > 1e-4).mean() > 0.3


@pytest.mark.parametrize("blur", ["grad_sigma", "step_sigma"])
def test_the_blurs_keep_unseen_texels_unchanged(spot, blur):
    """``grad_sigma`` blurs the gradient over the texture, ``step_sigma`` each step, but never
    onto a texel no view sees (they must stay the colour-matched original's); seen texels
    still move."""
    cfg = make_config("tiny", iterations=3, scales=1, **{blur: 1.5})
    r = stylize(spot, [Style(load_image(STYLE))], cfg)
    diff = np.abs(r.texture - r.original).sum(-1)
    assert diff[~r.used].max() == 0.0
    assert (diff[r.used] > 1e-4).mean() > 0.3


@pytest.mark.parametrize("opts", [{"footprint_blur": 0.35}, {"confident_views": 8.0}])
def test_rarely_seen_texel_blurs_keep_the_gutter_unchanged(spot, opts):
    """``footprint_blur`` and ``confident_views`` let the chart texels between the used ones
    take the blurred step (a mask of the used ones alone would stipple it again), but never a
    gutter texel; the seen texels still move."""
    from sb_mitsuba.scene.charts import chart_texels

    cfg = make_config("tiny", iterations=3, scales=1, **opts)
    r = stylize(spot, [Style(load_image(STYLE))], cfg)
    diff = np.abs(r.texture - r.original).sum(-1)
    gutter = ~(r.used | chart_texels(spot.mesh, r.texture.shape[:2]))
    assert gutter.mean() > 0.1 and diff[gutter].max() == 0.0
    assert (diff[r.used] > 1e-4).mean() > 0.3


def test_footprint_blur_smooths_the_steps_on_magnified_charts(spot):
    """A texture four times denser than the tiny views resolve (footprint ≈ 3–5 texels): with
    the steps blurred over each texel's footprint the result is far less speckled."""
    from sb_mitsuba.evaluate.texture_metrics import chart_mask, texel_noise

    cfg = make_config("tiny", iterations=4, scales=1, texture_size=512, texel_density=False,
                      lr=0.05)
    style = [Style(load_image(STYLE))]
    plain = stylize(spot, style, cfg)
    blurred = stylize(spot, style, cfg.replace(footprint_blur=0.5))
    chart = chart_mask(spot.mesh, plain.texture.shape[:2])
    n0 = texel_noise(plain.texture - plain.original, chart)
    n1 = texel_noise(blurred.texture - blurred.original, chart)
    assert n1 < 0.5 * n0, (n0, n1)


def test_footprint_gain_moves_magnified_charts_further(spot):
    """The same magnified texture (footprint ≈ 3–5 texels): with each texel's step scaled by
    its footprint (up to 3×) the chart moves further from its start."""
    from sb_mitsuba.scene.charts import chart_texels

    cfg = make_config("tiny", iterations=4, scales=1, texture_size=512, texel_density=False,
                      lr=0.02, footprint_blur=0.5)
    style = [Style(load_image(STYLE))]
    plain = stylize(spot, style, cfg)
    gained = stylize(spot, style, cfg.replace(footprint_gain=3.0))
    chart = chart_texels(spot.mesh, plain.texture.shape[:2])
    d0 = np.abs(plain.texture - plain.original).sum(-1)[chart].mean()
    d1 = np.abs(gained.texture - gained.original).sum(-1)[chart].mean()
    assert d1 > 1.8 * d0, (d0, d1)


def test_fixed_seed_reproduces(tiny_run):
    _, r1, r2 = tiny_run
    np.testing.assert_array_equal(r1.texture, r2.texture)


def test_supersampled_scales_hold_sub_pixel_fragments(spot):
    """supersample = 2: each scale holds the fragments of a 2R film; the used texels are the
    union of both films' taps (the sub-pixel taps get gradient); the render in the loop is
    (h, w, 3) at pixel resolution, and its window is the same crop of the full render."""
    import torch

    from sb_mitsuba.optim.optimize import _render
    from sb_mitsuba.render.window import foreground_window

    cfg = make_config("tiny", iterations=0, supersample=2)
    events = []
    scales, _, _ = prepare(spot, [Style(load_image(STYLE))], cfg, callback=events.append)
    # both films in one progress phase per scale, rising to 2V
    steps = [(e.done, e.total) for e in events if e.phase == "fragments 2/2"]
    assert steps == [(i, 2 * cfg.n_views) for i in range(1, 2 * cfg.n_views + 1)]
    for d in scales:
        r = d.fragments.resolution
        assert d.subpixel.resolution == 2 * r and len(d.subpixel) == len(d.views)
        one = d.fragments.used_texels(*d.tex_shape, **d.sampling)
        two = d.subpixel.used_texels(*d.tex_shape, **d.sampling)
        np.testing.assert_array_equal(d.used, one | two)
        assert (two & ~one).any()
    d = scales[-1]
    tex = torch.from_numpy(d.original)
    for v in range(3):
        full = _render(cfg, d, tex, v, 0, None)
        assert full.shape == (d.fragments.resolution,) * 2 + (3,)
        # pixels whose centre misses the mesh but a sub-pixel hits it: fractional coverage
        assert (((full - 1).abs().amax(-1) > 0) & ~d.fragments.mask(v)).any()
        for win in (foreground_window(d.fragments.mask(v), cfg.feature_downsample),
                    (slice(8, 72), slice(20, 84))):  # (one off the image's corner)
            assert torch.equal(_render(cfg, d, tex, v, 0, None, win), full[win]), (v, win)
    plain, _, _ = prepare(spot, [Style(load_image(STYLE))], cfg.replace(supersample=1))
    assert all(p.subpixel is None for p in plain)


def test_supersampled_run_is_bit_reproducible(spot):
    """Two runs with supersample = 2 (fragments rendered afresh each time) give the same
    texture bit for bit; it differs from supersample = 1's; only used texels change."""
    cfg = make_config("tiny", iterations=3, scales=1, supersample=2)
    style = Style(load_image(STYLE))
    r1 = stylize(spot, [style], cfg)
    r2 = stylize(spot, [style], cfg)
    np.testing.assert_array_equal(r1.texture, r2.texture)
    r0 = stylize(spot, [style], cfg.replace(supersample=1))
    assert np.abs(r1.texture - r0.texture).max() > 1e-3
    diff = np.abs(r1.texture - r1.original).sum(-1)
    assert diff[~r1.used].max() == 0.0


def test_colour_matching_moves_texture_statistics_to_the_style(spot):
    cfg = make_config("tiny", iterations=0)
    style = load_image(STYLE)
    scales, _, _ = prepare(spot, [Style(style)], cfg)
    data = scales[-1]
    px = data.original[data.used]
    from sb_mitsuba.scene.imageio import resize_image

    before = resize_image(spot.texture, data.tex_shape)[data.used]
    target = style.reshape(-1, 3)
    # Exact on in-gamut data (test_color.py); here clipping to [0, 1] costs a little.
    gap = np.abs(px.mean(0) - target.mean(0)).max()
    assert gap < 0.05 and gap < 0.25 * np.abs(before.mean(0) - target.mean(0)).max()
    # (Covariances are exact only in gamut: spot's white/black texture clips; see test_color.)


def test_cli_run_writes_all_outputs(tmp_path):
    from sb_mitsuba.cli import main

    out = tmp_path / "run"
    rc = main(["run", "scenes/spot/spot.xml", "--style", STYLE, "--preset", "tiny",
               "--out", str(out), "--cache", str(tmp_path / "cache"), "--iterations", "4",
               "--preview-spp", "2"])
    assert rc == 0
    for name in ("texture.png", "stylized.obj", "stylized.mtl", "stylized.glb",
                 "preview_before.png", "preview_after.png", "views.png", "loss.png",
                 "run.json", "config.toml", "texture_color_matched.png", "closeup.png"):
        assert (out / name).exists(), name
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "done" and run["config"]["iterations"] == 4
    assert {"mitsuba", "torch"} <= set(run["versions"])
    assert any(k.startswith("scale") for k in run["seconds"])
    tex = load_image(out / "texture.png")
    assert tex.shape == spot_texture_shape()
    # Refuses to overwrite without --force.
    assert main(["run", "scenes/spot/spot.xml", "--style", STYLE, "--preset", "tiny",
                 "--out", str(out)]) == 2


def spot_texture_shape():
    return load_image("scenes/spot/spot_texture.png").shape


def test_mitsuba_renderer_in_the_loop(spot):
    """The optimizer through Mitsuba's differentiable render (dr.wrap): only seen texels change,
    the objective falls, and a rerun agrees closely (LLVM atomics: not bit-exact)."""
    cfg = make_config("tiny", iterations=10, scales=1, renderer="mitsuba", spp=2)
    style = Style(load_image(STYLE))
    scales, _, _ = prepare(spot, [style], cfg)
    from sb_mitsuba.optim.optimize import optimize

    a = optimize(cfg, scales, mesh=spot.mesh)
    b = optimize(cfg, scales, mesh=spot.mesh)
    diff = np.abs(a.texture - a.original).sum(-1)
    changed = diff > 1e-4
    # Jittered samples also see texels between the pixel centres' bilinear footprints (this
    # tiny render is coarser than the texture), so changed texels may sit next to the
    # fragments' used-texel mask, but not far from it.
    from scipy.ndimage import binary_dilation

    near = binary_dilation(a.used, iterations=2)
    assert (changed & ~near).sum() <= 0.01 * changed.sum()
    assert changed[a.used].mean() > 0.3
    assert np.abs(a.texture - b.texture).max() < 1e-3


def test_style_shape_keeps_the_scale_ratio_for_small_styles():
    from sb_mitsuba.config import make_config
    from sb_mitsuba.style.style import style_shape

    cfg = make_config("paper", style_size=384)
    # a 300-px style with style_size 384: 150 then 300 (ratio 0.5), not 192 then 300
    assert [style_shape((300, 200), cfg, f)[0] for f in (0.5, 1.0)] == [150, 300]
    assert [style_shape((512, 256), cfg, f)[0] for f in (0.5, 1.0)] == [192, 384]
    assert style_shape((20, 20), cfg, 0.25) == (16, 16)
    # style_upscale: a style smaller than style_size is enlarged to it, at every scale
    up = cfg.replace(style_upscale=True)
    assert [style_shape((300, 200), up, f)[0] for f in (0.5, 1.0)] == [192, 384]
    assert style_shape((512, 256), up, 1.0) == (384, 192)  # a larger one is still cut down


@pytest.mark.parametrize("upscale", [False, True])
def test_the_noise_reference_is_the_painting_the_loss_saw(upscale):
    """texture_quality's painting (style_as_seen) has the shape of the finest scale's style
    image from prepare_style, with and without style_upscale."""
    from sb_mitsuba.config import make_config
    from sb_mitsuba.evaluate.texture_metrics import style_as_seen
    from sb_mitsuba.style.style import Style, prepare_style

    cfg = make_config("preview", style_size=600, style_upscale=upscale)
    img = np.random.default_rng(0).random((250, 400, 3)).astype(np.float32)
    _, scaled = prepare_style(Style(img, None, "noise"), cfg)
    seen = style_as_seen(img, cfg.style_size, cfg.style_upscale)
    assert seen.shape == scaled[-1][0].shape
    assert seen.shape[:2] == ((375, 600) if upscale else (250, 400))


def test_scene_bitmap_lookup_reaches_the_optimizers_renders(spot, monkeypatch):
    """The scene's ``filter_type``/``wrap_mode`` travel through ``ScaleData.sampling`` into the
    fragment render of every step and into the Mitsuba renderer of ``--renderer mitsuba``."""
    import dataclasses

    import torch

    from sb_mitsuba.optim import optimize as opt_mod
    from sb_mitsuba.render.render import render_from_fragments

    nearest = dataclasses.replace(spot, filter_type="nearest", wrap_mode="clamp")
    cfg = make_config("tiny", iterations=1, scales=1)
    scales, _, _ = prepare(nearest, [Style(load_image(STYLE))], cfg)
    data = scales[-1]
    assert data.sampling == {"filter_type": "nearest", "wrap_mode": "clamp"}
    tex = torch.from_numpy(np.ascontiguousarray(data.original, np.float32))
    uv, m = data.fragments.uv(0), data.fragments.mask(0)
    got = opt_mod._render(cfg, data, tex, 0, 0, None)
    torch.testing.assert_close(got, render_from_fragments(tex, uv, m, 1.0, **data.sampling))
    assert (got - render_from_fragments(tex, uv, m, 1.0)).abs().max() > 0.01

    made = []
    real = opt_mod.TextureRenderer
    monkeypatch.setattr(opt_mod, "TextureRenderer",
                        lambda *a, **k: made.append(k) or real(*a, **k))
    opt_mod.optimize(dataclasses.replace(cfg, renderer="mitsuba"), scales, mesh=spot.mesh)
    assert made and all(k == data.sampling for k in made)


def test_random_initial_texture_is_one_noise_at_every_scale(spot):
    """``init="random"`` draws the noise once at the input's size and resizes it per scale
    (issue 11, item 5): the coarse start upsampled correlates with the fine one, where noise
    drawn per scale would not (correlation ≈ 0)."""
    from sb_mitsuba.scene.imageio import resize_image

    cfg = make_config("tiny", init="random", color_match=False)
    scales, _, _ = prepare(spot, [Style(load_image(STYLE))], cfg)
    coarse, fine = scales[0].original, scales[1].original
    assert coarse.shape != fine.shape
    up = resize_image(coarse, fine.shape[:2])
    corr = np.corrcoef(up.ravel(), fine.ravel())[0, 1]
    assert corr > 0.5, corr


def test_release_frees_finished_scales_and_changes_nothing(spot):
    """optimize(release=True) (what stylize does) drops a finished scale's data before the
    next scale and gives the same texture as keeping it."""
    from sb_mitsuba.optim.optimize import optimize

    cfg = make_config("tiny", iterations=3, scales=2, search_precision="fp32",
                      vgg_precision="fp32")
    scales, _, _ = prepare(spot, [Style(load_image(STYLE))], cfg)
    kept = optimize(cfg, scales)
    assert all(s is not None for s in scales)
    released = optimize(cfg, scales, release=True)
    assert scales[0] is None and scales[1] is not None
    np.testing.assert_array_equal(released.texture, kept.texture)


def test_automatic_step_blur_follows_the_paintings_noise(spot, monkeypatch):
    """step_sigma = -1: each scale's blur comes from its style images' texel noise (the smoothest
    style sets it, over its partial-style mask), is what the optimizer applies to every step
    (the change of the texture, not its gradient), and is reported; an explicit σ is taken as
    given."""
    from sb_mitsuba.evaluate.texture_metrics import style_as_seen
    from sb_mitsuba.optim import pyramid
    from sb_mitsuba.optim.precompute import step_blur

    cfg = make_config("preview", step_sigma=-1)
    imgs = {n: style_as_seen(load_image(f"scenes/styles/{n}.jpg"), cfg.style_size)
            for n in ("starry_night", "great_wave", "the_scream")}
    sig = {n: step_blur(cfg, [im], [None]) for n, im in imgs.items()}
    # the smoothest painting gets the widest blur (The Scream's texel noise is 0.28x Starry Night's)
    assert sig["the_scream"] > sig["great_wave"] > sig["starry_night"] >= 0
    assert step_blur(cfg, [imgs["starry_night"], imgs["the_scream"]], [None, None]) \
        == sig["the_scream"]
    half = imgs["starry_night"].copy()
    w = half.shape[1]
    half[:, : w // 2] = 0.5  # a flat left half; the mask takes it and a strip of the painting
    mask = np.zeros(half.shape[:2], bool)
    mask[:, : 6 * w // 10] = True
    assert step_blur(cfg, [half], [mask]) > step_blur(cfg, [half], [None]) > 0
    assert step_blur(cfg.replace(step_sigma=0.4), [imgs["the_scream"]], [None]) == 0.4

    tiny = make_config("tiny", iterations=2, step_sigma=-1)
    styles = [Style(load_image("scenes/styles/the_scream.jpg"))]
    scales, _, notices = prepare(spot, styles, tiny)
    want = [step_blur(tiny, d.style_images, d.style_masks) for d in scales]
    assert [d.step_sigma for d in scales] == want and min(want) > 0
    assert any("step blur" in n and f"{want[-1]:.2f}" in n for n in notices)
    # a painting given smaller than it is taken (style_upscale): the finest scale, which
    # enlarges it 96/52×, blurs at least as that enlargement asks; the coarse one shrinks it
    small = [Style(load_image("scenes/styles/starry_night.jpg")[::10, ::10])]  # 52 x 32
    up, _, _ = prepare(spot, small, tiny.replace(style_upscale=True))
    assert up[-1].step_sigma == pytest.approx(pyramid.ENLARGED_STEP * 96 / 52)
    assert up[-1].step_sigma > step_blur(tiny, up[-1].style_images, up[-1].style_masks)
    seen = []
    real = pyramid.smooth_gradient  # what pyramid.blur_step calls
    monkeypatch.setattr(pyramid, "smooth_gradient",
                        lambda g, s: seen.append((s, float(g.abs().max()))) or real(g, s))
    res = stylize(spot, styles, tiny)
    assert [s for s, _ in seen] == [want[0]] * tiny.iterations + [want[1]] * tiny.iterations
    # what is blurred is a step, not a gradient: Adam's first step is lr·sign(g) on every
    # texel with a gradient, later ones at most about lr
    assert seen[0][1] == pytest.approx(tiny.lr, rel=1e-3)
    assert all(0 < g <= 1.01 * tiny.lr for _, g in seen)
    # and blurring it changes the result
    plain = stylize(spot, styles, tiny.replace(step_sigma=0.0))
    assert np.abs(res.texture - plain.texture).max() > 1e-3


def test_view_crop_draws_parts_of_the_windows(spot, monkeypatch):
    """``view_crop``: every render the loss sees is at most that many pixels a side, and the
    parts differ from draw to draw; 0 draws the whole windows."""
    from sb_mitsuba.optim import optimize as opt_mod

    sides = []
    real = opt_mod._render
    monkeypatch.setattr(opt_mod, "_render", lambda *a, **k: sides.append(
        (out := real(*a, **k)).shape[:2]) or out)
    cfg = make_config("tiny", iterations=6, scales=1, render_size=192)
    scales, _, _ = prepare(spot, [Style(load_image(STYLE))], cfg)
    opt_mod.optimize(cfg, scales)
    assert max(max(s) for s in sides) > 64
    sides.clear()
    opt_mod.optimize(cfg.replace(view_crop=64), scales)
    assert len(sides) == 6 and max(max(s) for s in sides) <= 64
