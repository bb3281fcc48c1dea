"""Scenes with several shapes (scene/shapes.py): textures packed into one atlas and cut back
out, each shape's UVs in its texture's box, untextured shapes as occluders that hide what
they cover from the views, ``--shape`` to stylize some."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sb_mitsuba.errors import InputError
from sb_mitsuba.scene.scene import load_scene
from sb_mitsuba.scene.shapes import TexturePart, atlas_uvs, pack, part_map, paste, split

PAIR = Path(__file__).resolve().parents[2] / "scenes" / "pair" / "pair.xml"


def test_pack_paste_split_round_trip(rng):
    a, b = rng.random((20, 30, 3), np.float32), rng.random((40, 10, 3), np.float32)
    shape, boxes = pack([a.shape[:2], b.shape[:2]], gutter=4)
    assert shape == (48, 52) and boxes == [(4, 4, 20, 30), (4, 38, 40, 10)]
    atlas = paste([a, b], boxes, shape, 0.5)
    parts = [TexturePart(n, (n,), Path(n), None, img.shape[:2], box)
             for n, img, box in zip("ab", (a, b), boxes, strict=True)]
    back = split(atlas, parts, shape)
    assert np.array_equal(back[0], a) and np.array_equal(back[1], b)
    # the gutter repeats the nearest texture's edge: a bilinear tap over a border reads it
    assert np.array_equal(atlas[0, 4:34], a[0]) and np.array_equal(atlas[4:24, 0], a[:, 0])
    # each texel's texture (for the colour match per texture), at the atlas's size and half
    m = part_map(parts, shape, shape)
    assert (m[:, :36] == 0).all() and (m[:, 36:] == 1).all()  # gutter 34..38 split at 36
    assert (part_map(parts, shape, (24, 26))[:, :18] == 0).all()
    # UV (u, v) of a texture lands on the same texel of its box
    uv = np.array([[0.0, 0.0], [1.0, 1.0], [0.5, 0.25]], np.float32)
    got = atlas_uvs(uv, boxes[1], shape) * np.array([shape[1], shape[0]])
    assert np.allclose(got, [[38, 4], [48, 44], [43, 14]])


@pytest.fixture(scope="module")
def pair(variant):
    return load_scene(PAIR)


def test_two_textured_shapes_and_a_ground(pair):
    """spot and bob, each with its own texture and guide, and an untextured ground."""
    assert [p.name for p in pair.parts] == ["spot", "bob"]
    assert [p.size for p in pair.parts] == [(1024, 1024), (2048, 2048)]
    (y0, x0, h, w), (y1, x1, _, _) = (p.box for p in pair.parts)
    assert x0 + w < x1  # side by side, a gutter between
    assert pair.guide.shape == pair.texture.shape[:2]
    assert pair.mesh.occluders is not None and len(pair.mesh.occluders.faces) == 2
    H, W = pair.texture.shape[:2]
    # every stylized vertex's UV lies in (or, for spot's overhanging chart edges, next to)
    # its own texture's box, and the two shapes' UVs never share a column of the atlas
    col = pair.mesh.uvs[:, 0] * W
    n_spot = len(load_scene(PAIR.parent.parent / "spot" / "spot.xml").mesh.vertices)
    assert col[:n_spot].max() < x1 and col[n_spot:].min() > x0 + w
    from sb_mitsuba.scene.imageio import load_image

    spot_tex = load_image(pair.parts[0].path)
    assert np.array_equal(pair.texture[y0:y0 + h, x0:x0 + w], spot_tex)
    for k in ("texture:spot", "texture:bob", "guide:spot", "guide:bob"):
        assert k in pair.hashes


def test_the_ground_hides_what_it_covers(pair, tmp_path):
    """Fragments see only the stylized shapes, never through the ground: with it, every
    view's fragments are a subset of those without it, and views from below see nothing."""
    from sb_mitsuba.render.fragments import render_fragments
    from sb_mitsuba.scene.views import make_views

    text = PAIR.read_text()
    start = text.index('<shape type="rectangle"')
    no_ground = tmp_path / "pair.xml"
    text = text[:start] + text[text.index("</shape>", start) + len("</shape>"):]
    no_ground.write_text(text.replace("../", str(PAIR.parent.parent) + "/"))
    bare = load_scene(no_ground)
    assert bare.mesh.occluders is None
    views = make_views(pair.mesh.vertices, n=16, resolution=64)
    with_ground = render_fragments(pair.mesh, views).masks()
    without = render_fragments(bare.mesh, views).masks()
    assert not (with_ground & ~without).any()
    below = views.origins[:, 1] < -2.0  # well under the ground (y = -0.737), not past its edge
    assert below.any() and not with_ground[below].any() and without[below].any()
    assert with_ground[~below].sum() > 0.8 * without[~below].sum()


def test_shape_restricts_what_is_stylized(variant):
    only = load_scene(PAIR, shapes=["bob"])
    assert [p.name for p in only.parts] == ["bob"] and only.texture.shape[:2] == (2048, 2048)
    assert only.parts[0].box == (0, 0, 2048, 2048)  # one texture: no atlas
    assert len(only.mesh.occluders.faces) > 2  # spot and the ground now only occlude
    with pytest.raises(InputError, match="--shape nope: expected the id of a textured shape, "
                                         "one of spot, bob"):
        load_scene(PAIR, shapes=["nope"])
    with pytest.raises(InputError, match="must be that size"):
        load_scene(PAIR, guide=PAIR.parent.parent / "spot" / "spot_guidance_contours.png")
