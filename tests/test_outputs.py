"""Tests of sb_mitsuba.outputs (and the padding it applies): every gutter texel is a copy of its
nearest chart texel, nothing is blended across islands, and output files are atomic.
(OBJ/GLB round trips: tests/test_export.py; atomic-write primitives: tests/test_cache.py.)"""

from __future__ import annotations

import numpy as np
import pytest

from sb_mitsuba import outputs
from sb_mitsuba.export import pad_texture
from sb_mitsuba.outputs import final_texture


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


def test_every_gutter_texel_copies_its_nearest_chart_texel():
    tex, used = islands()
    out = pad_texture(tex, used)
    assert out.shape == tex.shape and out.dtype == np.float32
    np.testing.assert_array_equal(out[used], tex[used])
    ur, uc = np.nonzero(used)
    dist = nearest_distance(used)
    for r, c in zip(*np.nonzero(~used), strict=True):
        d = np.sqrt((ur - r) ** 2 + (uc - c) ** 2)
        nearest = np.abs(d - dist[r, c]) < 1e-9  # all chart texels at the minimum distance
        # Exactly the colour of one of them: a copy, not a blend.
        assert (tex[ur[nearest], uc[nearest]] == out[r, c]).all(-1).any(), (r, c)


def test_no_colour_is_blended_across_islands():
    tex = np.zeros((12, 12, 3), np.float32)
    used = np.zeros((12, 12), bool)
    used[2:5, 2:5] = True
    tex[2:5, 2:5] = [0.9, 0.1, 0.3]
    used[8:11, 8:11] = True
    tex[8:11, 8:11] = [0.1, 0.7, 0.2]
    out = pad_texture(tex, used)
    colours = {tuple(x) for x in out.reshape(-1, 3).tolist()}
    assert colours == {tuple(np.float32([0.9, 0.1, 0.3]).tolist()),
                       tuple(np.float32([0.1, 0.7, 0.2]).tolist())}
    np.testing.assert_array_equal(out[0, 0], tex[2, 2])
    np.testing.assert_array_equal(out[11, 11], tex[10, 10])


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
    import matplotlib.figure

    def broken(self, fname, **kw):
        with open(fname, "wb") as f:
            f.write(b"\x89PNG partial")
        raise OSError("disk full")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", broken)
    with pytest.raises(OSError, match="disk full"):
        outputs.loss_plot([{"scale": 0, "iteration": 0, "style": 2.0, "total": 2.0}], path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["loss.png"]
