"""Directional guidance: contour fields, the guidance generator and preview pictures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from sb_mitsuba.flow.etf import angle_sets
from sb_mitsuba.guidance.guidance import (
    _edges,
    angle_hue_image,
    contour_field,
    contour_fields,
    direction_overlay,
    generate_guidance,
    rendered_guides,
)
from sb_mitsuba.scene.charts import texel_surface_points

ROOT = Path(__file__).resolve().parents[2]
N = 192


def disk_mask(n: int = N, radius: float = 80.0) -> np.ndarray:
    r, c = np.mgrid[0:n, 0:n]
    return np.hypot(r - (n - 1) / 2, c - (n - 1) / 2) < radius


def line_guide(deg: float, n: int = N, period: float = 22.0, width: float = 3.0,
               mask: np.ndarray | None = None, background: float = 0.0) -> np.ndarray:
    """Rendered guide: black parallel lines along direction deg on white, black background."""
    th = math.radians(deg)
    r, c = np.mgrid[0:n, 0:n].astype(np.float64)
    d = -math.sin(th) * c + math.cos(th) * r
    g = np.ones((n, n), np.float32)
    g[np.abs(d - period * np.round(d / period)) < width / 2] = 0.0
    if mask is not None:
        g[~mask] = background
    return g


def set_of(deg: float) -> int:
    return int(angle_sets(torch.tensor(math.radians(deg))))


# --------------------------------------------------------------------------------------------
# contour field
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("deg", [0.0, 30.0, 120.0])
def test_straight_lines_give_their_set(deg):
    mask = disk_mask()
    angle, sets = contour_field(line_guide(deg, mask=mask), mask)
    fg = torch.from_numpy(mask)
    assert angle.dtype == torch.float32 and sets.dtype == torch.int64
    assert sets.shape == (N, N)
    assert bool((sets[~fg] == -1).all())
    assert bool((sets[fg] >= 0).all())
    assert float(angle.max()) < math.pi and float(angle.min()) >= 0
    assert float((sets[fg] == set_of(deg)).float().mean()) > 0.85


@pytest.mark.parametrize("background", [0.0, 1.0])
def test_silhouette_is_not_an_edge(background):
    mask = disk_mask()
    blank = np.where(mask, 1.0, background).astype(np.float32)
    assert not _edges(blank, mask, 0.4).any()
    _, sets = contour_field(blank, mask)
    assert bool((sets == -1).all())  # no contour pixel: the caller decides
    # One horizontal line through the middle: with the silhouette as an edge, the band along
    # the circle would flow around the disk; it must follow the line instead.
    g = np.where(mask, 1.0, background).astype(np.float32)
    g[N // 2 - 1 : N // 2 + 2] = 0.0
    _, sets = contour_field(g, mask)
    r, c = np.mgrid[0:N, 0:N]
    rho = np.hypot(r - (N - 1) / 2, c - (N - 1) / 2)
    band = torch.from_numpy(mask & (rho > 60) & (np.abs(r - N // 2) > 30))
    assert float((sets[band] == 0).float().mean()) > 0.8


def test_between_lines_ridge_is_filled():
    # Odd gaps: the distance image has exact zero-gradient ridges midway between lines; those
    # pixels must still get the lines' direction.
    mask = np.ones((96, 96), bool)
    g = np.ones((96, 96), np.float32)
    g[:, 10::20] = 0.0  # vertical lines, gaps of 19 pixels
    angle, sets = contour_field(g, mask, radius=5, iterations=5)
    inner = sets[8:-8, 8:-8]
    assert float((inner == set_of(90.0)).float().mean()) > 0.97


def test_contour_fields_batch_and_progress():
    mask = disk_mask(96, 40.0)
    guides = np.stack([line_guide(d, n=96, mask=mask) for d in (15.0, 75.0, 140.0)]
                      + [np.where(mask, 1.0, 0.0).astype(np.float32)])
    masks = np.stack([mask] * 4)
    calls = []
    angle, sets = contour_fields(guides, masks, batch=3, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(3, 4), (4, 4)]
    assert angle.shape == sets.shape == (4, 96, 96)
    assert bool((sets[3] == -1).all())
    for i in range(3):
        a1, s1 = contour_field(guides[i], masks[i])
        assert torch.equal(s1, sets[i])
        assert torch.equal(a1, angle[i])  # radius 5: the ETF's per-image spatial path


# --------------------------------------------------------------------------------------------
# generator
# --------------------------------------------------------------------------------------------


def plane(k: int = 8, uv_lo: float = 0.0, uv_hi: float = 1.0, sx: float = 2.0, sy: float = 3.0):
    """Grid plane with UVs spanning [uv_lo, uv_hi]²; 3D = (sx·s, sy·t, s + t), s, t ∈ [0, 1]."""
    s, t = np.meshgrid(np.linspace(0, 1, k + 1), np.linspace(0, 1, k + 1), indexing="xy")
    s, t = s.ravel(), t.ravel()
    verts = np.stack([sx * s, sy * t, s + t], axis=1)
    idx = np.arange((k + 1) ** 2).reshape(k + 1, k + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    faces = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                            np.stack([a, d, c], -1).reshape(-1, 3)])
    uv = uv_lo + (uv_hi - uv_lo) * np.stack([s, t], axis=1)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv)
    return mesh


def test_a_views_field_inside_a_window_is_the_whole_views(spot):
    """contour_fields with windows (a touch-up's) gives, inside each window, the sets and angles
    of the whole view; outside, set −1. Each view's flow is computed on a crop (its foreground's
    box, cut to the window) normalised by the whole view's maxima."""
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.views import make_views

    frags = render_fragments(spot.mesh, make_views(spot.mesh.vertices, 3, 128))
    guides, masks = rendered_guides(spot.guide, frags)
    angle, sets = contour_fields(guides, masks)
    assert int((sets >= 0).sum()) > 0.9 * int(masks.sum())  # a guide seen by every view
    windows = [(slice(40, 72), slice(50, 90)), None, (slice(0, 128), slice(64, 100))]
    wa, ws = contour_fields(guides, masks, windows=windows)
    for v, win in enumerate(windows):
        win = win or (slice(None), slice(None))
        assert torch.equal(ws[v][win], sets[v][win])
        assert float((wa[v][win] - angle[v][win]).abs().max()) < 1e-5
        outside = torch.ones(128, 128, dtype=torch.bool)
        outside[win] = False
        assert bool((ws[v][outside] == -1).all())
    assert int((ws[0] >= 0).sum()) < int((sets[0] >= 0).sum())


def test_texel_points_match_analytic_map():
    size = 64
    pts, mask = texel_surface_points(plane(), size)
    assert pts.shape == (size, size, 3) and pts.dtype == np.float32 and mask.all()
    i, j = np.mgrid[0:size, 0:size]
    u, v = (j + 0.5) / size, 1 - (i + 0.5) / size
    expected = np.stack([2 * u, 3 * v, u + v], axis=-1)
    np.testing.assert_allclose(pts, expected, atol=1e-5)


def test_texels_outside_islands_are_grey():
    size = 64
    pts, mask = texel_surface_points(plane(uv_lo=0.25, uv_hi=0.75), size)
    assert mask[16:48, 16:48].all() and mask.sum() == 32 * 32
    g = generate_guidance(plane(uv_lo=0.25, uv_hi=0.75), "stripes", size=size, spacing=0.5)
    assert g.shape == (size, size, 3) and g.dtype == np.uint8
    assert (g[~mask] == 128).all()
    assert set(np.unique(g[mask])) <= {0, 255}


@pytest.mark.parametrize("sy", [3.0, 12.0])
def test_stripes_period_and_width(sy):
    size, spacing = 256, 0.5
    g = generate_guidance(plane(sy=sy), "stripes", size=size, axis=(0, 1, 0), center=(0, 0, 0),
                          spacing=spacing, line_width=3.0)[..., 0]
    # Height along y = sy·v: lines are image rows, every spacing/sy · size rows, constant along j.
    rows = (g == 0).all(axis=1)
    assert ((g == 0).any(axis=1) == rows).all()
    edges = np.diff(np.concatenate([[0], rows.astype(int), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    whole = (starts > 0) & (stops < size)  # bands not cut by the image border
    widths = (stops - starts)[whole]
    period = spacing / sy * size
    assert len(starts) == pytest.approx(size / period, abs=1.01)
    centres = ((starts + stops - 1) / 2)[whole]
    np.testing.assert_allclose(np.diff(centres), period, atol=1.01)
    assert all(2 <= w <= 4 for w in widths)  # width in texels, despite the UV stretch


def test_rings_and_spirals_follow_their_fields():
    size, spacing = 128, 0.25
    mesh = plane(sx=2.0, sy=2.0)
    center = np.array([1.0, 1.0, 1.0])
    pts, mask = texel_surface_points(mesh, size)
    rel = pts - center
    rho = np.linalg.norm(rel - rel[..., 1:2] * np.array([0, 1, 0]), axis=-1)
    rings = generate_guidance(mesh, "rings", size=size, center=center, spacing=spacing)[..., 0]
    on = rings == 0
    assert 0.05 < on.mean() < 0.4
    off = np.abs(rho - spacing * np.round(rho / spacing))
    assert off[on].max() < 0.03 and np.median(off[~on]) > 0.05
    spir = generate_guidance(mesh, "spirals", size=size, center=center, spacing=spacing,
                             turns=2)[..., 0]
    assert 0.05 < (spir == 0).mean() < 0.4
    assert not np.array_equal(spir == 0, on)
    with pytest.raises(ValueError):
        generate_guidance(mesh, "waves", size=size)


def test_real_mesh_coverage():
    mesh = trimesh.load(ROOT / "scenes/spot/spot_triangulated.obj", force="mesh", process=False)
    assert len(mesh.visual.uv) == len(mesh.vertices)
    pts, mask = texel_surface_points(mesh, 256)
    assert 0.35 < mask.mean() < 0.7
    lo, hi = mesh.bounds
    assert (pts[mask] >= lo - 1e-4).all() and (pts[mask] <= hi + 1e-4).all()
    g = generate_guidance(mesh, "stripes", size=256)[..., 0]
    assert (g[~mask] == 128).all()
    assert 0.01 < (g[mask] == 0).mean() < 0.3


# --------------------------------------------------------------------------------------------
# previews
# --------------------------------------------------------------------------------------------


def test_angle_hue_image():
    mask = np.ones((2, 3), bool)
    mask[1, 2] = False
    angle = np.array([[0.0, math.pi - 1e-4, math.pi / 2], [math.pi / 4, 0.3, 0.0]])
    img = angle_hue_image(angle, mask)
    assert img.shape == (2, 3, 3) and img.dtype == np.float32
    np.testing.assert_allclose(img[0, 0], [1, 0, 0], atol=1e-6)  # 0 → red
    np.testing.assert_allclose(img[0, 1], img[0, 0], atol=1e-3)  # π ≡ 0
    np.testing.assert_allclose(img[0, 2], [0, 1, 1], atol=1e-6)  # π/2 → opposite hue (cyan)
    np.testing.assert_allclose(img[1, 2], [1, 1, 1])  # background white
    sets = torch.tensor([[0, 18, -1]])
    img_s = angle_hue_image(sets, np.ones((1, 3), bool))
    np.testing.assert_allclose(img_s[0, :2], img[0, [0, 2]], atol=1e-6)
    np.testing.assert_allclose(img_s[0, 2], [1, 1, 1])


def test_direction_overlay_strokes_follow_angle():
    h = w = 48
    rgb = np.ones((h, w, 3), np.float32)
    mask = np.ones((h, w), bool)
    out = direction_overlay(rgb, np.zeros((h, w)), mask, spacing=12)
    assert out.shape == (h, w, 3) and out.dtype == np.float32
    drawn = (out != 1.0).any(axis=-1)
    assert set(np.flatnonzero(drawn.any(axis=1))) == {6, 18, 30, 42}  # horizontal strokes
    out_v = direction_overlay(rgb, np.full((h, w), math.pi / 2), mask, spacing=12)
    drawn_v = (out_v != 1.0).any(axis=-1)
    assert set(np.flatnonzero(drawn_v.any(axis=0))) == {6, 18, 30, 42}  # vertical strokes
    none = direction_overlay(rgb, np.zeros((h, w)), np.zeros((h, w), bool))
    assert np.array_equal(none, rgb)


def test_the_guide_is_rendered_with_the_scenes_bitmap_lookup(spot, monkeypatch):
    """The guidance texture is looked up like the texture (the scene XML's ``filter_type`` and
    ``wrap_mode``): nearest differs from bilinear on the guide's lines, and prepare passes the
    scene's settings (issue 11, item 5)."""
    import dataclasses

    from sb_mitsuba.config import make_config
    from sb_mitsuba.optim import precompute
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.render.render import sample_texture
    from sb_mitsuba.scene.imageio import load_image
    from sb_mitsuba.scene.views import make_views
    from sb_mitsuba.style.style import Style

    frags = render_fragments(spot.mesh, make_views(spot.mesh.vertices, 2, 64))
    near, masks = rendered_guides(spot.guide, frags, filter_type="nearest", wrap_mode="clamp")
    bil, _ = rendered_guides(spot.guide, frags)
    g = torch.from_numpy(np.asarray(spot.guide, np.float32))[..., None]
    want = sample_texture(g, frags.uv(1), filter_type="nearest", wrap_mode="clamp")[..., 0]
    torch.testing.assert_close(near[1][masks[1]], want[masks[1]])
    assert (near - bil)[masks].abs().max() > 0.1

    from sb_mitsuba.guidance import contour_sets

    seen = []
    real = contour_sets.rendered_guides
    monkeypatch.setattr(contour_sets, "rendered_guides",
                        lambda *a, **k: seen.append(k) or real(*a, **k))
    scene = dataclasses.replace(spot, filter_type="nearest", wrap_mode="mirror")
    precompute.prepare(scene, [Style(load_image(ROOT / "scenes/styles/starry_night.jpg"))],
                       make_config("tiny", iterations=0, scales=1), cache_dir=None)
    assert [{k: v for k, v in s.items() if k != "views"} for s in seen] == [
        {"filter_type": "nearest", "wrap_mode": "mirror"}]


# --------------------------------------------------------------------------------------------
# contour field in texture space (Config.guide_space = "texture")
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("max_size", [512, 256])
def test_texture_field_follows_lines_finer_than_any_view(max_size):
    from sb_mitsuba.guidance.guidance import texture_contour_field
    from sb_mitsuba.scene.synthetic import line_guide as uv_lines

    # 12 texels apart: under 2 rendered pixels at --preset preview's 7 texels per pixel
    field = texture_contour_field(uv_lines(512, 30.0, period=12.0), max_size=max_size)
    assert field.shape == (max_size, max_size) and field.dtype == torch.float32
    err = np.mod(field.numpy() - math.radians(30) + math.pi / 2, math.pi) - math.pi / 2
    assert np.degrees(np.abs(err[8:-8, 8:-8])).mean() < 3.0
    assert texture_contour_field(np.ones((64, 64), np.float32)) is None


@pytest.mark.parametrize("jac", [((1.5, 0.6), (-0.4, 0.9)), ((0.0, 2.0), (1.0, 0.3)),
                                 ((-1.2, 0.2), (0.5, 1.1))])  # the last one mirrors
def test_view_angles_through_an_affine_uv_map(jac):
    """A constant field θ seen through uv = (J·(x, y) + c) / size: the screen direction is
    J⁻¹·(cos θ, sin θ)."""
    from sb_mitsuba.guidance.guidance import view_angles_from_texture

    size, r, theta = 256, 48, math.radians(30)
    field = torch.full((size, size), theta)
    j = np.array(jac)
    y, x = np.mgrid[0:r, 0:r].astype(np.float64)
    colrow = np.einsum("ij,jhw->hwi", j, np.stack([x, y])) + size / 2
    uv = torch.from_numpy((colrow / size).astype(np.float32))
    mask = torch.ones((r, r), dtype=torch.bool)
    got = view_angles_from_texture(field, uv, mask).numpy()
    s = np.linalg.solve(j, [math.cos(theta), math.sin(theta)])
    want = math.atan2(s[1], s[0]) % math.pi
    err = np.degrees(np.abs(np.mod(got - want + math.pi / 2, math.pi) - math.pi / 2))
    assert err.max() < 0.5


def test_texture_space_sets_agree_with_the_rendered_guide_where_it_resolves(variant):
    """On the UV plane with lines the views resolve (48 texels apart, ~13 px at 96²), the
    texture-space sets match the paper's per-view contour field in the frontal views."""
    from sb_mitsuba.config import make_config
    from sb_mitsuba.guidance.contour_sets import contour_sets
    from sb_mitsuba.render.footprint import footprint_cosine
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.synthetic import line_guide as uv_lines
    from sb_mitsuba.scene.synthetic import plane_scene
    from sb_mitsuba.scene.views import make_views

    scene = plane_scene(uv_lines(256, 30.0, period=48.0, width=4.0))
    frags = render_fragments(scene.mesh, make_views(scene.mesh.vertices, 12, 96))
    cfg = make_config("tiny", tau=10.0)
    view = contour_sets(scene, frags, cfg.replace(guide_space="view"), None, None).long()
    tex = contour_sets(scene, frags, cfg.replace(guide_space="texture"), None, None).long()
    n, checked = cfg.n_sets, 0
    for i in range(len(frags)):
        m = frags.mask(i).numpy()
        assert ((tex[i] >= 0).numpy() == m).all()
        cos = footprint_cosine(frags.uv(i).numpy(), m, (256, 256))
        keep = torch.from_numpy(m & (cos > 0.7))
        if int(keep.sum()) < 500:
            continue
        d = (tex[i][keep] - view[i][keep]).remainder(n)
        near = torch.minimum(d, n - d) <= 1
        assert float(near.float().mean()) > 0.8, i
        checked += 1
    assert checked >= 2
