"""Caches cannot poison results (issue #7): fragments, contour sets and style dictionaries.

A truncated or corrupted cache file is detected and rebuilt to the same values; cache keys
change when an input that the cached data depends on changes.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sb_mitsuba.config import make_config

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "scenes" / "spot" / "spot.xml"
STYLE = ROOT / "scenes" / "styles" / "starry_night.jpg"
CFG = {"n_views": 3, "render_size": 48, "texture_size": 64, "style_size": 64}


def truncate(path: Path) -> None:
    """Cut a file to a third (an interrupted copy, a full disk)."""
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])


def flip_middle(path: Path) -> None:
    """Overwrite 64 bytes in the middle of a file (bit rot, a bad sector): same size."""
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid: mid + 64] = bytes(b ^ 0x5A for b in data[mid: mid + 64])
    path.write_bytes(bytes(data))


CORRUPTIONS = {"truncated": truncate, "flipped": flip_middle,
               "garbage": lambda p: p.write_bytes(np.random.default_rng(0).bytes(1000))}


@pytest.fixture(scope="module")
def views(spot):
    from sb_mitsuba.scene.views import make_views

    return make_views(spot.mesh.vertices, CFG["n_views"], CFG["render_size"])


@pytest.mark.parametrize("how", sorted(CORRUPTIONS))
def test_fragment_cache_rebuilt(spot, views, tmp_path, how):
    from sb_mitsuba.render.fragments import Fragments, render_fragments

    a = render_fragments(spot.mesh, views, cache_dir=tmp_path)
    (path,) = tmp_path.glob("fragments-*.npz")
    CORRUPTIONS[how](path)
    with pytest.raises(ValueError):
        Fragments.load(path)
    b = render_fragments(spot.mesh, views, cache_dir=tmp_path)
    np.testing.assert_array_equal(a.uv_q, b.uv_q)
    np.testing.assert_array_equal(a.mask_bits, b.mask_bits)
    c = Fragments.load(path)  # rewritten, whole again
    np.testing.assert_array_equal(c.uv_q, a.uv_q)


def test_fragment_key_changes_with_mesh_and_views(spot, views):
    from sb_mitsuba.render.fragments import cache_key
    from sb_mitsuba.scene.scene import MeshData

    k = cache_key(spot.mesh, views)
    moved = MeshData(spot.mesh.vertices + np.float32(1e-3), spot.mesh.faces, spot.mesh.uvs)
    assert cache_key(moved, views) != k
    assert cache_key(spot.mesh, views.with_resolution(64)) != k
    assert cache_key(spot.mesh, views) == k


@pytest.mark.parametrize("how", sorted(CORRUPTIONS))
def test_contour_cache_rebuilt(spot, views, tmp_path, how):
    from sb_mitsuba.guidance.contour_sets import contour_sets
    from sb_mitsuba.render.fragments import render_fragments

    cfg = make_config("tiny", **CFG)
    frags = render_fragments(spot.mesh, views)
    a = contour_sets(spot, frags, cfg, tmp_path, None)
    (path,) = tmp_path.glob("contours-*")
    CORRUPTIONS[how](path)
    b = contour_sets(spot, frags, cfg, tmp_path, None)
    assert b.dtype == a.dtype and (b == a).all()
    c = contour_sets(spot, frags, cfg, tmp_path, None)  # from the rebuilt file
    assert (c == a).all()
    assert [p.name for p in tmp_path.glob("contours-*")] == [path.name]


def test_contour_key_changes_with_guide_and_parameters(spot, views, tmp_path):
    import dataclasses

    from sb_mitsuba.guidance.contour_sets import contour_sets
    from sb_mitsuba.render.fragments import render_fragments

    cfg = make_config("tiny", **CFG)
    frags = render_fragments(spot.mesh, views)
    contour_sets(spot, frags, cfg, tmp_path, None)
    other = dataclasses.replace(spot, guide=np.ascontiguousarray(spot.guide[:, ::-1]))
    contour_sets(other, frags, cfg, tmp_path, None)
    contour_sets(spot, frags, cfg.replace(tau=30.0), tmp_path, None)
    assert len(list(tmp_path.glob("contours-*"))) == 3


@pytest.fixture(scope="module")
def extractor():
    from sb_mitsuba.style.features import get_extractor

    return get_extractor("cpu", 4)


@pytest.fixture(scope="module")
def small_style():
    from sb_mitsuba.scene.imageio import load_image, resize_image

    return resize_image(load_image(STYLE), (20, 32))


@pytest.mark.parametrize("how", sorted(CORRUPTIONS))
def test_dictionary_cache_rebuilt(small_style, extractor, tmp_path, how):
    from sb_mitsuba.cache import CorruptCacheError
    from sb_mitsuba.style.dictionary import StyleDictionary, build_or_load

    kw = {"tau": 45.0, "etf_radius": 2, "etf_iterations": 1, "extractor": extractor}
    a = build_or_load(small_style, cache_dir=tmp_path, **kw)
    (path,) = tmp_path.glob("style_dict_*.pt")
    CORRUPTIONS[how](path)
    with pytest.raises(CorruptCacheError):
        StyleDictionary.load(path)
    b = build_or_load(small_style, cache_dir=tmp_path, **kw)
    for name in ("features", "sets", "offsets", "mean"):
        assert (getattr(a, name) == getattr(b, name)).all(), name
    StyleDictionary.load(path)  # rewritten, whole again


def test_dictionary_key_changes_with_style_and_parameters(small_style):
    from sb_mitsuba.style.dictionary import cache_key

    k = cache_key(small_style, tau=45.0)
    other = small_style.copy()
    other[0, 0, 0] = 1 - other[0, 0, 0]
    mask = np.ones(small_style.shape[:2], bool)
    mask[:4] = False
    assert cache_key(other, tau=45.0) != k
    assert cache_key(small_style, mask, tau=45.0) != k
    assert cache_key(small_style, tau=30.0) != k
    assert cache_key(small_style, tau=45.0, downsample=2) != k
    assert cache_key(small_style, tau=45.0) == k


def test_cli_run_twice_with_a_corrupted_cache(tmp_path, capsys, variant):
    """Same --cache twice, every cache file damaged in between: identical texture."""
    from PIL import Image

    from sb_mitsuba.cli import main

    cache = tmp_path / "cache"
    flags = ["run", str(SPOT), "--style", str(STYLE), "--preset", "tiny", "--no-previews",
             "--cache", str(cache), "--iterations", "2", "--scales", "1", "--n-views", "3",
             "--render-size", "48", "--texture-size", "64", "--style-size", "64"]
    assert main([*flags, "--out", str(tmp_path / "a")]) == 0, capsys.readouterr().err
    files = sorted(cache.iterdir())
    assert {p.name.split("-")[0].split("_dict")[0] for p in files} >= {
        "fragments", "contours", "style"}
    for i, p in enumerate(files):
        (truncate, flip_middle)[i % 2](p)
    assert main([*flags, "--out", str(tmp_path / "b")]) == 0, capsys.readouterr().err
    a = np.asarray(Image.open(tmp_path / "a" / "texture.png"))
    b = np.asarray(Image.open(tmp_path / "b" / "texture.png"))
    np.testing.assert_array_equal(a, b)
    assert sorted(p.name for p in cache.iterdir()) == [p.name for p in files]
