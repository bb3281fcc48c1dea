"""End-to-end ``stylebrush`` commands on the bundled scenes, with micro settings: several styles
chosen by a style-mask texture, a partial style (style-image mask), ``guidance preview`` and
``guidance generate``. Each checks that the outputs exist with the right sizes and that they
say what they should (styles land in their regions, the masked-out part of a painting is not
used, the guidance images show the guide and its directions)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sb_mitsuba.cli import main

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "scenes" / "spot"
BOB = ROOT / "scenes" / "bob"
STYLES = ROOT / "scenes" / "styles"
#: One scale, two steps, four views at 48², a 32² texture: seconds per run.
MICRO = ["--preset", "tiny", "--no-previews", "--iterations", "2", "--scales", "1",
         "--n-views", "4", "--render-size", "48", "--style-size", "64", "--texture-size", "32"]
RUN_OUTPUTS = ("texture.png", "texture_color_matched.png", "stylized.obj", "stylized.mtl",
               "stylized_texture.png", "stylized.glb", "views.png", "loss.png", "run.json",
               "config.toml", "checkpoint.pt", "closeup.png")


def rgb(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"), np.float32) / 255.0


def used_texels(scene_xml: Path, shape: tuple[int, int]) -> np.ndarray:
    """Texels of the full-resolution texture that the run's views (MICRO) look up."""
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.scene import load_scene
    from sb_mitsuba.scene.views import make_views

    scene = load_scene(scene_xml)
    frags = render_fragments(scene.mesh, make_views(scene.mesh.vertices, 4, 48))
    return frags.used_texels(*shape)


def check_run_outputs(out: Path, tex_shape: tuple[int, int]) -> dict:
    for name in RUN_OUTPUTS:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for name in ("texture.png", "texture_color_matched.png", "stylized_texture.png"):
        assert rgb(out / name).shape[:2] == tex_shape, name
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "done"
    return run


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


def test_two_styles_by_style_mask_texture_land_in_their_regions(tmp_path, cache, variant):
    """Spot's head (bright in the mask) gets the second style, the body the first: each
    region's colours are those of its own painting (The Starry Night: blue; The Scream:
    orange), not the other's."""
    from sb_mitsuba.optim.precompute import style_regions

    out = tmp_path / "two"
    first, second = STYLES / "starry_night.jpg", STYLES / "the_scream.jpg"
    mask_png = SPOT / "spot_head_mask.png"
    assert main(["run", str(SPOT / "spot.xml"), "--style", str(first), "--style", str(second),
                 "--style-mask-texture", str(mask_png), *MICRO, "--out", str(out),
                 "--cache", str(cache)]) == 0
    tex = rgb(out / "texture.png")
    run = check_run_outputs(out, tex.shape[:2])
    assert [Path(s).name for s in run["styles"]] == [first.name, second.name]

    regions = style_regions(rgb(mask_png), 2)  # 0 = darkest = first style
    used = used_texels(SPOT / "spot.xml", tex.shape[:2])
    means = [tex[used & (regions == k)].mean(0) for k in (0, 1)]
    assert all(((regions == k) & used).sum() > 200 for k in (0, 1))
    style_means = [rgb(first).reshape(-1, 3).mean(0), rgb(second).reshape(-1, 3).mean(0)]
    for k in (0, 1):
        own = np.linalg.norm(means[k] - style_means[k])
        other = np.linalg.norm(means[k] - style_means[1 - k])
        assert own < 0.5 * other, (k, means[k], style_means)
    # Blue body, orange head.
    assert means[0][2] > means[0][0] and means[1][0] > means[1][2] + 0.1


def test_a_scene_with_two_textured_shapes_and_a_ground(tmp_path, cache, variant):
    """Two spots with their own (small) textures on a ground plane, stylized together: each
    texture comes out at its own size, cut out of the atlas, stylized (scenes/pair is the
    bundled example of such a scene, tested in tests/scene/test_shapes.py)."""
    obj = SPOT / "spot_triangulated.obj"
    sizes = {"left": (64, 64), "right": (32, 48)}
    for name, (h, w) in sizes.items():  # the right one in inverted colours
        img = rgb(SPOT / "spot_texture.png")
        img = 1 - img if name == "right" else img
        Image.fromarray(np.uint8(img * 255)).resize((w, h)).save(tmp_path / f"{name}.png")
    shapes = "".join(
        f'<shape type="obj" id="{name}"><string name="filename" value="{obj}"/>'
        f'<transform name="to_world"><translate x="{x}"/></transform><bsdf type="diffuse">'
        f'<texture type="bitmap" name="reflectance"><string name="filename" '
        f'value="{name}.png"/></texture></bsdf></shape>'
        for name, x in (("left", -0.6), ("right", 0.6)))
    ground = ('<shape type="rectangle"><transform name="to_world"><scale value="2"/>'
              '<rotate x="1" angle="-90"/><translate y="-0.737"/></transform></shape>')
    (tmp_path / "two.xml").write_text(f'<scene version="3.0.0">{shapes}{ground}</scene>')
    out = tmp_path / "out"
    assert main(["run", str(tmp_path / "two.xml"), "--style", str(STYLES / "starry_night.jpg"),
                 *MICRO, "--texture-size", "0", "--method", "nnfm", "--out", str(out),
                 "--cache", str(cache)]) == 0
    atlas = rgb(out / "texture.png")
    run = check_run_outputs(out, atlas.shape[:2])
    assert [t["file"] for t in run["textures"]] == ["texture_left.png", "texture_right.png"]
    for t, name in zip(run["textures"], sizes, strict=True):
        got, before = rgb(out / t["file"]), rgb(tmp_path / f"{name}.png")
        assert got.shape[:2] == sizes[name], t
        y0, x0, h, w = t["atlas_box"]
        assert np.array_equal(got, atlas[y0:y0 + h, x0:x0 + w]), t  # cut out of the atlas
        assert np.abs(got - before).mean() > 0.05, t  # and stylized
    # each texture colour-matched to the painting on its own: both start near its mean
    start, paint = rgb(out / "texture_color_matched.png"), rgb(STYLES / "starry_night.jpg")
    for t in run["textures"]:
        y0, x0, h, w = t["atlas_box"]
        mean = start[y0:y0 + h, x0:x0 + w].reshape(-1, 3).mean(0)
        assert np.abs(mean - paint.reshape(-1, 3).mean(0)).max() < 0.12, (t, mean)  # pooled: 0.3


def red_stripes_left(n: int = 128) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An (n, n, 3) float32 painting with oblique red stripes (period 9 px) on its left half and
    black on the right, the (n, n) bool left half and the (n, n) stripe pattern in [0, 1]."""
    y, x = np.mgrid[0:n, 0:n]
    stripes = 0.5 + 0.5 * np.sin(2 * np.pi * (x + 0.5 * y) / 9.0)
    img = np.zeros((n, n, 3), np.float32)
    left = x < n // 2
    img[left] = np.stack([0.5 + 0.5 * stripes, 0.1 * stripes, 0.1 * stripes], -1)[left]
    return img, left, stripes


def test_partial_style_uses_only_the_masked_part_of_the_painting(tmp_path, cache, variant):
    """A painting half red stripes, half blue stripes, masked to its red half: the result
    has the red half's colours, not the purple mean of the whole painting."""
    img, left, stripes = red_stripes_left()
    img[~left] = np.stack([0.1 * stripes, 0.1 * stripes, 0.5 + 0.5 * stripes], -1)[~left]
    style, mask = tmp_path / "halves.png", tmp_path / "halves_mask.png"
    Image.fromarray((img * 255).round().astype(np.uint8)).save(style)
    Image.fromarray((left * 255).astype(np.uint8)).save(mask)

    out = tmp_path / "partial"
    assert main(["run", str(SPOT / "spot.xml"), "--style", str(style), "--style-image-mask",
                 str(mask), *MICRO, "--out", str(out), "--cache", str(cache)]) == 0
    tex = rgb(out / "texture.png")
    run = check_run_outputs(out, tex.shape[:2])
    assert run["invocation"]["style_image_mask"] == [str(mask)]
    used = used_texels(SPOT / "spot.xml", tex.shape[:2])
    mean = tex[used].mean(0)
    assert mean[0] > 0.5 and mean[2] < 0.2, mean  # red, as the kept half (whole: purple)


def test_min_contrast_takes_the_style_from_its_textured_part(tmp_path, cache, variant):
    """A painting of red stripes beside flat blue paper: ``--style-min-contrast`` (and the
    default, auto) makes a partial style of the stripes by itself (said in a notice), so the
    result is red, where the whole painting (``0``) gives a purple mean."""
    img, left, _ = red_stripes_left()
    img[~left] = (0.1, 0.1, 0.8)
    style = tmp_path / "paper.png"
    Image.fromarray((img * 255).round().astype(np.uint8)).save(style)
    means = []
    for t in ("0", "0.05", None):
        out = tmp_path / f"t{t}"
        opt = ["--style-min-contrast", t] if t else []
        assert main(["run", str(SPOT / "spot.xml"), "--style", str(style), *MICRO, *opt,
                     "--out", str(out), "--cache", str(cache)]) == 0
        tex = rgb(out / "texture.png")
        means.append(tex[used_texels(SPOT / "spot.xml", tex.shape[:2])].mean(0))
        notes = " ".join(check_run_outputs(out, tex.shape[:2])["notices"])
        assert ("partial style of its textured part" in notes) == (t != "0"), notes
    assert means[0][2] > 0.35, means
    assert all(m[0] > 0.5 and m[2] < 0.2 for m in means[1:]), means


def test_guidance_preview_shows_guide_directions_and_angle_sets(tmp_path, variant):
    out = tmp_path / "guide"
    views, size = 2, 64
    assert main(["guidance", "preview", str(SPOT / "spot.xml"), "--out", str(out), "--views",
                 str(views), "--size", str(size)]) == 0
    img = rgb(out / "guidance_preview.png")
    assert img.shape == (views * size, 3 * size, 3)
    for v in range(views):
        row = img[v * size:(v + 1) * size]
        guide, field, hue = row[:, :size], row[:, size:2 * size], row[:, 2 * size:]
        # Column 1: the rendered guide, grey, with dark lines on the light surface.
        assert np.abs(guide - guide[..., :1]).max() < 2 / 255
        assert (guide[..., 0] < 0.3).mean() > 0.005 and (guide[..., 0] > 0.7).mean() > 0.1
        # Column 2: the object with the direction field drawn over it (not just grey).
        assert not np.allclose(field, guide, atol=0.05)
        # Column 3: angle sets on a hue wheel: several saturated hues.
        sat = hue.max(-1) - hue.min(-1)
        assert (sat > 0.3).mean() > 0.05
        hues = np.round(np.degrees(np.arctan2(np.sqrt(3) * (hue[..., 1] - hue[..., 2]),
                                              2 * hue[..., 0] - hue[..., 1] - hue[..., 2]))
                        / 30)[sat > 0.3]
        assert len(np.unique(hues)) >= 3
    # An existing folder is refused without --force, kept as it was.
    assert main(["guidance", "preview", str(SPOT / "spot.xml"), "--out", str(out)]) == 2
    assert rgb(out / "guidance_preview.png").shape == img.shape


@pytest.mark.parametrize("kind", ["stripes", "rings"])
def test_guidance_generate_writes_a_usable_guide(tmp_path, kind, variant):
    png = tmp_path / f"bob_{kind}.png"
    assert main(["guidance", "generate", str(BOB / "bob_tri.obj"), "--kind", kind, "--size",
                 "256", "-o", str(png)]) == 0
    g = rgb(png)
    assert g.shape == (256, 256, 3)
    dark = g.mean(-1) < 0.5
    assert 0.005 < dark.mean() < 0.5  # lines on a light background
    # Several separate lines: the dark fraction along a row/column changes sign many times.
    assert (np.diff(dark.astype(int), axis=0) != 0).sum() > 20
    # Refused without --force; the file is kept.
    before = png.read_bytes()
    assert main(["guidance", "generate", str(BOB / "bob_tri.obj"), "--kind", kind, "--size",
                 "64", "-o", str(png)]) == 2
    assert png.read_bytes() == before
    # The generated texture is a guidance the preview accepts.
    assert main(["guidance", "preview", str(BOB / "bob_tri.obj"), "--guide", str(png),
                 "--out", str(tmp_path / "prev"), "--views", "1", "--size", "48"]) == 0
    assert rgb(tmp_path / "prev" / "guidance_preview.png").shape == (48, 144, 3)
