"""A short run on the bundled spot keeps its texture as clean as the painting (issue 11).

The texel-noise ratio (texture_metrics: mean |T − median3×3 T| over the chart texels, against
the style magnified as much as its strokes are on the texture) of a short tiny-preset run with
a texture four times denser than the renders resolve. Before the clean-texture work (one bilinear
tap per pixel, Adam on every texel, ``texel_density=false``) this run gave the ratio quoted in
docs/DESIGN.md, far over the bound.
"""

import pytest

from sb_mitsuba.evaluate import texture_metrics as tm

STYLE = "scenes/styles/starry_night.jpg"
RUN = dict(texture_size=384, iterations=30, scales=1, n_views=8, render_size=96)
#: Bound on the texel-noise ratio (issue 11: ≤ 1.5 is done, 1.0 the goal). This run gives 0.66
#: with the default cosine decay of the rate (``lr_end = 0.1``), 1.05 at the paper's constant
#: rate (``lr_end = 1``) and 4.26 without the density-matched texture (docs/DESIGN.md).
BOUND = 0.85


def noise_run(spot, cache, style_path: str = STYLE, **over) -> dict:
    from sb_mitsuba.config import make_config
    from sb_mitsuba.optim.optimize import Style, stylize
    from sb_mitsuba.outputs.outputs import final_texture
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.imageio import load_image, resize_image

    cfg = make_config("tiny", **{**RUN, **over})
    style = load_image(style_path)
    res = stylize(spot, [Style(style)], cfg, cache_dir=cache)
    shape = (RUN["texture_size"],) * 2
    tex = final_texture(res.texture, res.used, shape)
    used = resize_image(res.used, shape, nearest=True)
    mask = tm.chart_mask(spot.mesh, shape) & used
    m = tm.texels_per_pixel(render_fragments(spot.mesh, res.views, cache_dir=cache), shape)
    seen = tm.style_as_seen(style, cfg.style_size)
    return {"m": m, **tm.noise_report(tex, mask, tm.magnified_style(seen, m))}


@pytest.fixture(scope="module")
def report(spot, tmp_path_factory):
    return noise_run(spot, tmp_path_factory.mktemp("cache"))


def test_texel_noise_ratio_stays_under_the_bound(report):
    assert report["m"] > 2  # the set-up this test is about: a texture denser than the views
    assert report["noise_ratio"] < BOUND, report
    assert report["structure_ratio"] > 0.8, report


def test_a_smooth_painting_gets_the_blur_it_needs(spot, tmp_path):
    """*The Scream* is 3.6x smoother than *The Starry Night* at the texels (0.0089 against 0.0318
    at 384 px), while the optimizer's speckle is about the same for every style: this run gives
    1.07 with unblurred steps (``step_sigma = 0``, the code before the automatic blur), 0.54 with
    the automatic σ (``step_sigma = -1``, the default outside the tiny preset) from the
    painting's own texel noise (pyramid.auto_step_sigma)."""
    r = noise_run(spot, tmp_path, "scenes/styles/the_scream.jpg", step_sigma=-1)
    assert r["noise_ratio"] < BOUND, r
    assert r["structure_ratio"] > 0.8, r
