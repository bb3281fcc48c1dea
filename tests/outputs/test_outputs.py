"""Tests of outputs (and the padding it applies): every gutter texel near a chart is a
copy of its nearest chart texel, the wide gutters are a smooth fill (no mosaic), and output
files are atomic.
(OBJ/GLB round trips: tests/test_export.py; atomic-write primitives: tests/test_cache.py.)"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sb_mitsuba.outputs import outputs
from sb_mitsuba.outputs.export import PAD_BAND, pad_texture, push_pull_fill
from sb_mitsuba.outputs.outputs import final_texture


def islands(h: int = 40, w: int = 48) -> tuple[np.ndarray, np.ndarray]:
    """A random texture with three UV islands (one touching the border, one a single texel)."""
    rng = np.random.default_rng(0)
    tex = rng.random((h, w, 3)).astype(np.float32)
    used = np.zeros((h, w), bool)
    used[3:11, 4:17] = True
    used[22:37, 28:47] = True
    used[0, w - 1] = True
    return tex, used


def nearest_distance(used: np.ndarray) -> np.ndarray:
    """(H, W) Euclidean distance from each texel to the nearest used texel (brute force)."""
    ur, uc = np.nonzero(used)
    r, c = np.mgrid[: used.shape[0], : used.shape[1]]
    d2 = (r[..., None] - ur) ** 2 + (c[..., None] - uc) ** 2
    return np.sqrt(d2.min(-1))


def test_gutter_texels_near_a_chart_copy_their_nearest_chart_texel():
    tex, used = islands()
    out = pad_texture(tex, used)
    assert out.shape == tex.shape and out.dtype == np.float32
    np.testing.assert_array_equal(out[used], tex[used])
    ur, uc = np.nonzero(used)
    dist = nearest_distance(used)
    band = ~used & (dist <= PAD_BAND)
    assert band.sum() > 100
    for r, c in zip(*np.nonzero(band), strict=True):
        d = np.sqrt((ur - r) ** 2 + (uc - c) ** 2)
        nearest = np.abs(d - dist[r, c]) < 1e-9  # all chart texels at the minimum distance
        # Exactly the colour of one of them: a copy, not a blend.
        assert (tex[ur[nearest], uc[nearest]] == out[r, c]).all(-1).any(), (r, c)


def test_the_wide_gutters_are_a_smooth_fill_not_a_mosaic():
    """Past the band, the gutter of a noisy texture is smooth (the texel-noise statistic of
    texture_metrics, far below the nearest-texel mosaic's) and a convex blend of chart colours;
    each island's band keeps its own colour, even where two islands are close."""
    from scipy.ndimage import distance_transform_edt

    from sb_mitsuba.evaluate.texture_metrics import texel_noise

    tex, used = islands(64, 64)
    out = pad_texture(tex, used)
    far = nearest_distance(used) > PAD_BAND + 2
    _, (rows, cols) = distance_transform_edt(~used, return_indices=True)
    mosaic = tex[rows, cols]
    assert texel_noise(out, far) < 0.1 * texel_noise(mosaic, far)
    lo, hi = tex[used].min(0), tex[used].max(0)
    assert (out >= lo).all() and (out <= hi).all()
    # two flat islands 5 texels apart: each band is its island's colour exactly
    two = np.zeros((12, 16, 3), np.float32)
    used2 = np.zeros((12, 16), bool)
    used2[2:10, 1:5] = True
    two[2:10, 1:5] = [0.9, 0.1, 0.3]
    used2[2:10, 10:14] = True
    two[2:10, 10:14] = [0.1, 0.7, 0.2]
    out2 = pad_texture(two, used2)
    np.testing.assert_array_equal(out2[2:10, 5:7], np.broadcast_to(two[2, 1], (8, 2, 3)))
    np.testing.assert_array_equal(out2[2:10, 8:10], np.broadcast_to(two[2, 10], (8, 2, 3)))


def test_push_pull_keeps_the_known_texels_and_fills_a_ramp_smoothly():
    """A linear ramp (1/63 a texel) known on a sparse grid every 8 texels: known texels
    unchanged, the fill in between close to the ramp and without steps (a nearest-texel mosaic
    jumps by 8/63 = 0.127 between cells)."""
    h = w = 64
    ramp = np.broadcast_to(np.linspace(0, 1, w, dtype=np.float32), (h, w)).copy()
    known = np.zeros((h, w), bool)
    known[3::8, 3::8] = True
    out = push_pull_fill(ramp, known)
    np.testing.assert_array_equal(out[known], ramp[known])
    inner = (slice(8, -8), slice(8, -8))
    assert np.abs(out - ramp)[inner].mean() < 0.01
    assert np.abs(np.diff(out, axis=1))[inner].max() < 0.04
    assert np.abs(np.diff(out, axis=0))[inner].max() < 0.01


def test_pad_grey_all_used_and_errors():
    tex = np.random.default_rng(2).random((4, 5, 3))
    np.testing.assert_array_equal(pad_texture(tex, np.ones((4, 5), bool)), tex.astype(np.float32))
    used = np.zeros((4, 5), bool)
    used[1, 1] = True
    g = pad_texture(np.full((4, 5), 0.25), used)
    assert g.shape == (4, 5)
    np.testing.assert_array_equal(g, np.float32(0.25))
    with pytest.raises(ValueError, match="all False"):
        pad_texture(tex, np.zeros((4, 5), bool))
    with pytest.raises(ValueError, match="share"):
        pad_texture(tex, np.ones((5, 4), bool))


def test_final_texture_pads_then_resizes():
    tex, used = islands()
    same = final_texture(tex, used, tex.shape[:2])
    np.testing.assert_array_equal(same, pad_texture(tex, used))
    big = final_texture(tex, used, (80, 96))
    assert big.shape == (80, 96, 3) and 0 <= big.min() and big.max() <= 1


def test_loss_plot_leaves_no_partial_file(tmp_path, monkeypatch):
    """An exception while the plot is written leaves the old file, and no temporary file."""
    path = tmp_path / "loss.png"
    outputs.loss_plot([{"scale": 0, "iteration": 0, "style": 1.0, "total": 1.0}], path)
    before = path.read_bytes()
    from PIL import Image

    def broken(self, fp, format=None, **kw):
        with open(fp, "wb") as f:
            f.write(b"\x89PNG partial")
        raise OSError("disk full")

    monkeypatch.setattr(Image.Image, "save", broken)
    with pytest.raises(OSError, match="disk full"):
        outputs.loss_plot([{"scale": 0, "iteration": 0, "style": 2.0, "total": 2.0}], path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["loss.png"]


def test_loss_plot_draws_each_scale_where_its_loss_is(tmp_path):
    """Scale 1's curve (blue) falls from the top left; scale 2's (orange) follows it on the
    right, rising: each scale's colour lies in its own steps' columns, at its loss's height."""
    from PIL import Image

    falls, rises = np.linspace(4.0, 1.0, 100), np.linspace(1.0, 2.5, 100)
    history = ([{"scale": 0, "iteration": i, "style": y} for i, y in enumerate(falls)]
               + [{"scale": 1, "iteration": i, "style": y} for i, y in enumerate(rises)])
    path = tmp_path / "loss.png"
    outputs.loss_plot(history, path, size=(600, 320))
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    assert img.shape == (320, 600, 3)
    for colour, cols, first_high in ((outputs.SCALE_COLOURS[0], slice(58, 325), True),
                                     (outputs.SCALE_COLOURS[1], slice(320, 590), False)):
        hit = (np.abs(img - np.array(colour)).sum(2) < 30)[40:, :]  # below the legend
        ys, xs = np.nonzero(hit)
        inside = (xs >= cols.start) & (xs < cols.stop)
        assert inside.mean() > 0.95, "the curve lies in its own scale's steps"
        left = ys[xs < (cols.start + cols.stop) // 2].mean()
        right = ys[xs >= (cols.start + cols.stop) // 2].mean()
        assert (left < right) == first_high, "rows grow downwards: a falling loss goes down"
    assert len(outputs.axis_ticks(0.0, 1.0)) <= 6
    np.testing.assert_allclose(outputs.axis_ticks(0.93, 4.07), [1, 2, 3, 4])


def test_the_closeup_sheet_shows_texture_and_painting_at_one_scale(spot, tmp_path):
    """closeup.png: the close-up cameras see the texture magnified by the factor the painting's
    tile is magnified by (texels per pixel = the training views' / that factor, measured from
    the fragments), none of them is a training camera, and the painting's tile is its centre
    magnified by that factor, bilinear as the render resamples the texture."""
    from sb_mitsuba.evaluate.texture_metrics import crop_origin, style_as_seen
    from sb_mitsuba.render.footprint import texels_per_pixel
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.imageio import load_image, resize_image
    from sb_mitsuba.scene.views import make_views, nearest_angle_deg, view_directions

    train = make_views(spot.mesh.vertices, 16, 64)
    views, mag = outputs.closeup_views(spot.mesh.vertices, train)
    assert mag == pytest.approx(6.0) and views.resolution == 128
    assert nearest_angle_deg(view_directions(views), view_directions(train)).min() > 5
    shape = (512, 512)
    m_train = texels_per_pixel(render_fragments(spot.mesh, train), shape)
    m_close = texels_per_pixel(render_fragments(spot.mesh, views), shape)
    assert m_close == pytest.approx(m_train / mag, rel=0.15)

    style = load_image("scenes/styles/the_scream.jpg")
    sheet = load_image(outputs.closeup_sheet(spot, spot.texture, [style], train, 96, tmp_path))
    assert sheet.shape == (128, 3 * 128 + 2 * 8, 3)
    seen = style_as_seen(style, 96)
    side = math.ceil(128 / mag)
    y, x = (seen.shape[0] - side) // 2, (seen.shape[1] - side) // 2
    want = resize_image(seen[y:y + side, x:x + side], (round(side * mag),) * 2)  # bilinear
    got = sheet[:, 2 * 136:2 * 136 + want.shape[1]][: want.shape[0]]
    np.testing.assert_allclose(got, want[:128, :128], atol=1.5 / 255)
    # a partial style: the painting's tile comes from inside its mask (here its right third)
    part = np.zeros(style.shape[:2], bool)
    part[:, 2 * style.shape[1] // 3:] = True
    sheet = load_image(outputs.closeup_sheet(spot, spot.texture, [style], train, 96, tmp_path,
                                             masks=[part]))
    yp, xp = crop_origin(seen.shape[:2], side,
                         resize_image(part.astype(np.float32), seen.shape[:2]) > 0.5)
    assert xp >= 2 * seen.shape[1] // 3 and yp == y  # inside the mask, nearest the centre
    want = resize_image(seen[yp:yp + side, xp:xp + side], (round(side * mag),) * 2)
    got = sheet[:, 2 * 136:2 * 136 + want.shape[1]][: want.shape[0]]
    np.testing.assert_allclose(got, want[:128, :128], atol=1.5 / 255)
