"""Rotated style dictionary: direction bookkeeping, layout, masks, persistence and caching."""

import math

import pytest
import torch

from sb_mitsuba.cache import CorruptCacheError
from sb_mitsuba.errors import InputError
from sb_mitsuba.flow.etf import angle_sets, edge_tangent_flow
from sb_mitsuba.style.dictionary import (
    StyleDictionary,
    build_dictionary,
    build_or_load,
    cache_key,
    estimate_dictionary_bytes,
    rotated_features,
)
from sb_mitsuba.style.features import get_extractor
from sb_mitsuba.style.rotation import rotate_image

TAU = 15.0  # 12 sets: keeps the tests fast


def stripes(h, w, a_deg, period=8.0):
    """Grey stripes running along direction a (from +x toward +y, rows down), values in [.1, .9]."""
    y, x = torch.meshgrid(torch.arange(h, dtype=torch.float32),
                          torch.arange(w, dtype=torch.float32), indexing="ij")
    a = math.radians(a_deg)
    return 0.5 + 0.4 * torch.sin(2 * math.pi * (-x * math.sin(a) + y * math.cos(a)) / period)


@pytest.fixture(scope="module")
def ex():
    return get_extractor("cpu", downsample=4)


def test_ccw_rotation_subtracts_angle():
    """Rotating the picture by θ CCW on screen turns direction a into a − θ."""
    g = stripes(64, 64, 45)
    for theta, expected in [(0, 3), (15, 2), (30, 1), (60, 11)]:
        r = rotate_image(g[None], theta)[0]
        inside = rotate_image(torch.ones(1, 64, 64), theta)[0] > 0.999
        sets = angle_sets(edge_tangent_flow(r, 3, 2)[0], TAU)[inside]
        assert torch.bincount(sets, minlength=12).argmax() == expected
        assert (sets == expected).float().mean() > 0.8


def test_stripe_features_land_in_rotated_sets(ex):
    g = stripes(64, 64, 45)
    img = torch.stack([g, g, g]).contiguous()
    sets = angle_sets(edge_tangent_flow(g, 3, 2)[0], TAU)
    valid = torch.ones(64, 64, dtype=torch.bool)
    for k in (0, 1, 2, 5):
        fs, s = rotated_features(img, sets, valid, k, TAU, ex)
        assert fs.shape[1] == 1152 and fs.shape[0] == s.shape[0] > 0
        frac = (s == (3 - k) % 12).float().mean()
        assert frac > 0.8, (k, torch.bincount(s, minlength=12))


def test_layout_mean_and_estimate(ex):
    g = stripes(48, 40, 30)
    style = torch.stack([g, 1 - g, g * 0.5], -1)
    calls = []
    d = build_dictionary(style, tau=TAU, etf_radius=3, etf_iterations=2, extractor=ex,
                         progress=lambda a, b: calls.append((a, b)))
    assert calls[-1] == (12, 12) and len(calls) == 12
    n = d.features.shape[0]
    assert d.features.dtype == torch.float16 and d.features.shape[1] == 1152
    assert d.sets.shape == (n,) and bool((d.sets[1:] >= d.sets[:-1]).all())
    assert d.offsets[0] == 0 and d.offsets[-1] == n and d.n_sets == 12
    for a in range(12):
        assert bool((d.sets[d.offsets[a]: d.offsets[a + 1]] == a).all())
    assert torch.allclose(d.mean, d.features.float().mean(0), rtol=1e-3, atol=1e-2)
    assert d.nbytes <= estimate_dictionary_bytes(48, 40, TAU, 4, torch.float16)
    # at most (48·40/16) cells per rotation; the unrotated image gives exactly 12·10
    assert n <= 12 * 120
    with pytest.raises(InputError):
        build_dictionary(style, tau=TAU, etf_radius=3, etf_iterations=2, extractor=ex,
                         max_bytes=1000)


def test_partial_mask_keeps_only_masked_features(ex):
    g = stripes(48, 48, 90)
    style = torch.stack([g, g, g], -1)
    mask = torch.zeros(48, 48, dtype=torch.bool)
    mask[:, :24] = True
    full = build_dictionary(style, tau=45.0, etf_radius=3, etf_iterations=1, extractor=ex)
    half = build_dictionary(style, mask, tau=45.0, etf_radius=3, etf_iterations=1, extractor=ex)
    assert 0.3 < half.features.shape[0] / full.features.shape[0] < 0.6
    # rotation 0: the kept cells are exactly the masked half's 12×6 blocks
    sets = angle_sets(edge_tangent_flow(g, 3, 1)[0], 45.0)
    fs, _ = rotated_features(style.permute(2, 0, 1), sets, mask, 0, 45.0, ex)
    assert fs.shape[0] == 12 * 6


def test_save_load_and_corruption(tmp_path, ex):
    g = stripes(32, 32, 0)
    d = build_dictionary(torch.stack([g, g, g], -1), tau=45.0, etf_radius=2, etf_iterations=1,
                         extractor=ex)
    p = tmp_path / "d.pt"
    d.save(p)
    e = StyleDictionary.load(p)
    assert torch.equal(e.features, d.features) and torch.equal(e.offsets, d.offsets)
    assert e.layer_slices == d.layer_slices and e.tau == d.tau
    raw = p.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CorruptCacheError):
        StyleDictionary.load(tmp_path / "trunc.pt")
    # flip bytes inside the feature payload (the zip stays readable)
    data = bytearray(raw)
    pos = raw.find(d.features.numpy().tobytes()[:64])
    assert pos > 0
    data[pos + 10: pos + 20] = bytes(10)
    (tmp_path / "flip.pt").write_bytes(bytes(data))
    with pytest.raises(CorruptCacheError):
        StyleDictionary.load(tmp_path / "flip.pt")


def test_cache_key_and_build_or_load(tmp_path, ex):
    g = stripes(32, 32, 0)
    style = torch.stack([g, g, g], -1)
    kw = dict(tau=45.0, etf_radius=2, etf_iterations=1)
    k0 = cache_key(style, **kw)
    assert k0 == cache_key(style.numpy(), **kw)
    assert k0 != cache_key(style, **{**kw, "tau": 90.0})
    assert k0 != cache_key(style, torch.ones(32, 32, dtype=torch.bool), **kw)
    style2 = style.clone()
    style2[0, 0, 0] += 0.01
    assert k0 != cache_key(style2, **kw)
    d1 = build_or_load(style, cache_dir=tmp_path, extractor=ex, **kw)
    files = list(tmp_path.glob("*.pt"))
    assert len(files) == 1
    d2 = build_or_load(style, cache_dir=tmp_path, extractor=ex, **kw)
    assert torch.equal(d1.features, d2.features)
    files[0].write_bytes(b"garbage")  # corrupt cache is rebuilt
    d3 = build_or_load(style, cache_dir=tmp_path, extractor=ex, **kw)
    assert torch.equal(d1.features, d3.features)


def test_feature_cell_labels_are_those_of_their_own_pixels():
    """A feature's angle-set label is the label of the pixels its hypercolumn samples, also on
    rotated canvases whose size is not a multiple of d (issue 11, item 5)."""
    import torch

    from sb_mitsuba.style.dictionary import rotated_features
    from sb_mitsuba.style.features import FeatureExtractor, feature_grid_labels, feature_grid_mask
    from sb_mitsuba.style.rotation import cell_labels, cell_mask

    class Coordinates:  # a "backbone" whose only layer is the image itself
        layer_channels = (3,)

        def forward_layers(self, img):
            return [img]

    d, h, w = 4, 45, 131
    ex = FeatureExtractor(Coordinates(), d)
    x = torch.arange(w, dtype=torch.float32).expand(h, w)
    img = torch.stack([x / w, torch.zeros(h, w), torch.zeros(h, w)])  # channel 0 = column / W
    cols = torch.arange(w).expand(h, w)  # labels = column index (tau 0.5 -> 360 sets)
    fs, labels = rotated_features(img, cols, torch.ones(h, w, dtype=torch.bool), 0, 0.5, ex)
    feature_col = fs[:, 0] * w  # the column each feature's hypercolumn was sampled at
    assert (feature_col - labels.float()).abs().max() <= 1.0
    # the block-centre labels drift by over 2 columns at the far edge of a 131-px canvas
    fh, fw = h // d, w // d
    drift = (feature_grid_labels(cols, d)[0].float() - cell_labels(cols, (fh, fw))[0].float())
    assert drift.abs().max() >= 2
    # for multiples of d both agree
    c2 = torch.arange(128).expand(44, 128)
    assert torch.equal(cell_labels(c2, (11, 32)), feature_grid_labels(c2, 4))
    m = torch.rand(44, 128) > 0.1
    assert torch.equal(cell_mask(m, (11, 32)), feature_grid_mask(m, 4))


# --- the build against a straightforward reference (issue 13: the fast build) ---------------
def _reference_build(style, mask, tau, extractor, dtype):
    """The dictionary as first written: each rotation's canvas, coverage, sets and validity
    rotated on their own, the full hypercolumns of the canvas, the kept cells copied out,
    every rotation concatenated and stably sorted by set. (sets, offsets, features, mean)."""
    from sb_mitsuba.scene.color import to_gray
    from sb_mitsuba.style.rotation import cell_labels, cell_mask, rotated_canvas_size

    h, w = style.shape[:2]
    n = round(180 / tau)
    img = style.permute(2, 0, 1).contiguous()
    valid = mask if mask is not None else torch.ones(h, w, dtype=torch.bool)
    sets = angle_sets(edge_tangent_flow(to_gray(style), 3, 2)[0], tau).long()
    chunks, chunk_sets, total, count = [], [], torch.zeros(1152, dtype=torch.float64), 0
    for k in range(n):
        theta = k * tau
        size = rotated_canvas_size(h, w, theta)
        fill = img[:, valid].mean(1).view(3, 1, 1)
        cover = rotate_image(torch.ones(1, h, w), theta, "bilinear", size)
        img_r = rotate_image(img, theta, "bilinear", size) + (1 - cover) * fill
        set_r = rotate_image(sets[None].float(), theta, "nearest", size)[0].round().long()
        val_r = rotate_image(valid[None].float(), theta, "nearest", size)[0] > 0.5
        with torch.no_grad():
            feats = extractor(img_r[None].clamp(0, 1))[0]
        cells = tuple(feats.shape[-2:])
        keep = cell_mask(val_r, cells)
        fs = feats[:, keep].T.contiguous()
        total += fs.sum(0, dtype=torch.float64)
        count += fs.shape[0]
        chunks.append(fs.to(dtype))
        chunk_sets.append((cell_labels(set_r, cells)[keep] - k) % n)
    feats, all_sets = torch.cat(chunks), torch.cat(chunk_sets)
    order = torch.argsort(all_sets, stable=True)
    offsets = torch.zeros(n + 1, dtype=torch.int64)
    offsets[1:] = torch.cumsum(torch.bincount(all_sets, minlength=n), 0)
    return all_sets[order], offsets, feats[order], (total / count).float()


@pytest.mark.parametrize(("masked", "backbone"), [(False, torch.float32), (True, torch.float32),
                                                (False, torch.bfloat16)])
def test_build_matches_the_reference(masked, backbone):
    """Sets, offsets and the order of features are the reference's; features and the mean
    agree to 1e-5 relative (the same extractor, float32 or bfloat16 backbone)."""
    ex = get_extractor("cpu", downsample=4, dtype=backbone)
    g = stripes(37, 50, 30, period=7.0)  # sizes not multiples of d: cell bins drift
    style = torch.stack([g, 1 - g * g, 0.3 + 0.5 * g.flip(1)], -1)
    mask = None
    if masked:
        yy, xx = torch.meshgrid(torch.arange(37), torch.arange(50), indexing="ij")
        mask = (yy - 18) ** 2 + (xx - 22) ** 2 < 16 ** 2
    for dtype in (torch.float32, torch.float16):
        d = build_dictionary(style, mask, tau=TAU, etf_radius=3, etf_iterations=2,
                             extractor=ex, dtype=dtype)
        sets, offsets, feats, mean = _reference_build(style, mask, TAU, ex, dtype)
        assert torch.equal(d.sets, sets) and torch.equal(d.offsets, offsets)
        assert d.features.dtype == dtype and d.features.shape == feats.shape
        scale = float(feats.float().abs().max())
        tol = 1e-5 if dtype == torch.float32 else 1e-3
        assert float((d.features.float() - feats.float()).abs().max()) <= tol * scale
        assert torch.allclose(d.mean, mean, rtol=1e-5, atol=1e-5 * float(mean.abs().max()))


def test_stroke_agreement_follows_the_local_strokes():
    """Pixels of stripes at a agree with an ETF angle a, not with a + 45° or a + 90°; pixels
    of a flat patch (no strokes) never agree."""
    from sb_mitsuba.style.dictionary import stroke_agreement

    g = stripes(48, 48, 30.0)
    for off, lo, hi in ((0.0, 0.95, 1.0), (45.0, 0.0, 0.05), (90.0, 0.0, 0.05)):
        a = torch.full((48, 48), math.radians(30.0 + off))
        frac = float(stroke_agreement(g, a, 15.0).float().mean())
        assert lo <= frac <= hi, (off, frac)
    flat = torch.full((48, 48), 0.5)
    assert not bool(stroke_agreement(flat, torch.zeros(48, 48), 15.0).any())


def test_stroke_check_keeps_only_the_stroked_features(ex):
    """A style of stripes beside a flat patch: the flat half's ETF angles are the stripes'
    carried across (Kang's smoothing), so without the check its features sit in the stripes'
    set; with it, only the stripe half's features are kept, in every rotation, and the cache
    key tells the two apart."""
    g = stripes(32, 64, 0.0)
    g[:, 32:] = 0.5
    style = torch.stack([g, g, g], -1)
    kw = dict(tau=45.0, etf_radius=3, etf_iterations=2, extractor=ex)
    full = build_dictionary(style, **kw)
    checked = build_dictionary(style, stroke_check=15.0, **kw)
    assert int(full.counts.sum()) > 1.6 * int(checked.counts.sum()), (full.counts, checked.counts)
    # rotation k = 0 keeps the stripe half (cell columns 0-7) and at most the flat half's
    # first column (its cell centres are within the structure tensor's σ of the stripes)
    from sb_mitsuba.style.dictionary import _rotation, stroke_agreement

    angle, _ = edge_tangent_flow(g, radius=3, iterations=2)
    angle = torch.as_tensor(angle)
    sets = angle_sets(angle, 45.0).long()
    rot = _rotation(sets, torch.ones(32, 64, dtype=torch.bool), 0, 45.0, 4,
                    stroke_agreement(g, angle, 15.0))
    assert not bool(rot.keep[:, 9:].any()) and int(rot.keep[:, :7].sum()) >= 0.9 * 7 * 8, rot.keep
    k = dict(tau=45.0, etf_radius=3, etf_iterations=2)
    assert cache_key(style, **k) != cache_key(style, stroke_check=15.0, **k)
    assert cache_key(style, **k) == cache_key(style, stroke_check=0.0, **k)


def test_loaded_dictionary_reuses_the_saved_search_basis(tmp_path, ex, monkeypatch):
    """The principal axes are computed once, at the build, and stored in the cache file: the
    loaded dictionary's search basis is the built one's and the former per-process formula's,
    bit for bit, and loading and searching never run the eigendecomposition."""
    g = stripes(40, 40, 30)
    style = torch.stack([g, 1 - g, g * 0.5], -1)
    kw = dict(tau=45.0, etf_radius=2, etf_iterations=1)
    built = build_or_load(style, cache_dir=tmp_path, extractor=ex, **kw)
    fresh = build_dictionary(style, extractor=ex, **kw)  # another build: the same axes
    # the formula search_basis used before the axes were saved, on the stored float16 features
    n = built.features.shape[0]
    x = torch.nn.functional.normalize(
        built.features[torch.arange(0, n, max(1, -(-n // 32768)))].float() - built.mean, dim=1)
    vecs = torch.linalg.eigh((x.T @ x).double())[1]

    def no_eigh(*a, **k):
        raise AssertionError("eigh called after the build")

    monkeypatch.setattr(torch.linalg, "eigh", no_eigh)
    loaded = build_or_load(style, cache_dir=tmp_path, extractor=ex, **kw)
    assert loaded is not built and torch.equal(loaded.features, built.features)
    assert torch.equal(loaded.axes, vecs.flip(1).float())
    for dims in (1, 16, 128):
        old = vecs[:, -dims:].flip(1).float().contiguous()
        p = loaded.search_basis(dims, "cpu")
        assert p.is_contiguous() and p.dtype == torch.float32 and p.shape == (1152, dims)
        assert torch.equal(p, old) and torch.equal(p, built.search_basis(dims, "cpu"))
        assert torch.equal(p, fresh.search_basis(dims, "cpu"))
    assert loaded.search_keys("cpu", torch.float32, 16).shape == (n, 16)
    assert torch.equal(loaded.to("cpu").search_basis(16, "cpu"), built.search_basis(16, "cpu"))


def test_rotation_step_keeps_every_other_rotation(ex):
    """rotation_step = 2: the rotations k = 0, 2, 4 … only, each the same features as in the
    full build; every set still filled (each from the pixels of its parity), half the rows;
    its own cache key."""
    g = stripes(40, 48, 20.0) * stripes(40, 48, 100.0, period=11.0)
    style = torch.stack([g, g.flip(0), g.flip(1)], -1).contiguous()
    kw = dict(tau=TAU, etf_radius=3, etf_iterations=2, extractor=ex, dtype=torch.float32)
    full = build_dictionary(style, **kw)
    calls = []
    half = build_dictionary(style, rotation_step=2, progress=lambda i, n: calls.append((i, n)),
                            **kw)
    assert calls == [(i, 6) for i in range(1, 7)]
    assert 0.4 < int(half.counts.sum()) / int(full.counts.sum()) < 0.6
    assert bool((half.counts > 0).all()), half.counts
    for a in range(12):
        rows_full = {tuple(r) for r in full.set_features(a).tolist()}
        assert all(tuple(r) in rows_full for r in half.set_features(a).tolist()), a
    k = dict(tau=TAU, etf_radius=3, etf_iterations=2)
    assert cache_key(style, **k) != cache_key(style, rotation_step=2, **k)
    assert cache_key(style, **k) == cache_key(style, rotation_step=1, **k)
