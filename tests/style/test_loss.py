"""NNFM (directional and not), masked TV, and baseline losses."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from sb_mitsuba.style.dictionary import StyleDictionary
from sb_mitsuba.style.features import get_extractor
from sb_mitsuba.style.loss import (
    content_loss,
    gram_loss,
    gram_matrix,
    multi_style_nnfm_loss,
    nn_search,
    nnfm_loss,
    nonempty_set_map,
    tv_loss,
)


def make_dict(feats: torch.Tensor, sets: torch.Tensor, n_sets: int, slices=None):
    order = torch.argsort(sets, stable=True)
    feats, sets = feats[order], sets[order]
    offsets = torch.zeros(n_sets + 1, dtype=torch.int64)
    offsets[1:] = torch.cumsum(torch.bincount(sets, minlength=n_sets), 0)
    c = feats.shape[1]
    return StyleDictionary(feats.half(), sets, offsets, feats.float().mean(0),
                           slices or (slice(0, c),), 180.0 / n_sets)


def random_dict(n=300, c=16, n_sets=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    feats = torch.rand(n, c, generator=g) * 3
    return make_dict(feats, torch.randint(0, n_sets, (n,), generator=g), n_sets)


def test_zero_when_render_is_the_dictionary():
    d = random_dict()
    loss, idx = nnfm_loss(d.features.float(), d.sets, d, return_indices=True)
    assert loss.item() < 1e-5
    assert torch.equal(idx, torch.arange(d.features.shape[0]))


def test_only_same_set_neighbours():
    d = random_dict()
    r = torch.rand(200, 16) * 3
    for a in range(d.n_sets):
        _, idx = nnfm_loss(r, torch.full((200,), a), d, return_indices=True)
        assert bool(((idx >= d.offsets[a]) & (idx < d.offsets[a + 1])).all())
    # mixed sets: each feature stays in its own set
    sets = torch.randint(0, d.n_sets, (200,))
    _, idx = nnfm_loss(r, sets, d, return_indices=True)
    assert torch.equal(d.sets[idx], sets)


def test_hand_computation():
    # C = 3 in two "layers" [0:2], [2:3]; one set with two style features
    s = torch.tensor([[1.0, 0.0, 2.0], [0.0, 1.0, 0.0]])
    d = make_dict(s, torch.zeros(2, dtype=torch.int64), 1, (slice(0, 2), slice(2, 3)))
    r = torch.tensor([[2.0, 0.0, 1.0], [0.0, 2.0, 1.0], [1.0, 1.0, 4.0]])
    mu_s = s.mean(0)  # [.5, .5, 1]
    mu_r = r.mean(0)  # [1, 1, 2]
    rc, sc = r - mu_r, s - mu_s
    cos = (rc / rc.norm(dim=1, keepdim=True)) @ (sc / sc.norm(dim=1, keepdim=True)).T
    expected = (1 - cos.max(1).values).mean()
    loss, idx = nnfm_loss(r, torch.zeros(3, dtype=torch.int64), d, return_indices=True)
    assert torch.allclose(loss, expected, atol=1e-6)
    assert idx.tolist() == cos.argmax(1).tolist()


def test_gradcheck_nnfm():
    d = random_dict(n=40, c=6, n_sets=3)
    r = (torch.rand(12, 6, dtype=torch.float64) * 3).requires_grad_()
    sets = torch.randint(0, 3, (12,))
    assert torch.autograd.gradcheck(lambda x: nnfm_loss(x, sets, d), (r,), eps=1e-6, atol=1e-5)


def test_empty_set_falls_back_to_nearest_nonempty():
    # circular (set 0 neighbours set 5); ties go to α − δ
    assert nonempty_set_map(torch.tensor([0, 5, 0, 0, 0, 3])).tolist() == [5, 1, 1, 1, 5, 5]
    feats = torch.rand(20, 8)
    d = make_dict(feats, torch.tensor([1] * 10 + [4] * 10), 6)
    _, idx = nnfm_loss(torch.rand(5, 8), torch.full((5,), 0), d, return_indices=True)
    assert bool((d.sets[idx] == 1).all())
    _, idx = nnfm_loss(torch.rand(5, 8), torch.full((5,), 5), d, return_indices=True)
    assert bool((d.sets[idx] == 4).all())


def test_undirected_is_global_argmax():
    d = random_dict()
    r = torch.rand(50, 16) * 3
    _, idx = nnfm_loss(r, torch.zeros(50, dtype=torch.int64), d, directional=False,
                       return_indices=True)
    rc = F.normalize(r - r.mean(0), dim=1)
    sc = F.normalize(d.features.float() - d.mean, dim=1)
    assert torch.equal(idx, (rc @ sc.T).argmax(1))


def test_chunking_and_batched_agree():
    d = random_dict(n=500)
    r = torch.rand(300, 16) * 3
    sets = torch.randint(0, d.n_sets, (300,))
    l0, i0 = nnfm_loss(r, sets, d, return_indices=True)
    l1, i1 = nnfm_loss(r, sets, d, chunk=37, return_indices=True)
    l2, i2 = nnfm_loss(r, sets, d, mode="batched", chunk=1000, return_indices=True)
    assert torch.equal(i0, i1) and torch.equal(i0, i2)
    assert torch.allclose(l0, l1) and torch.allclose(l0, l2)


def test_nn_search_rerank_recovers_exact():
    q = F.normalize(torch.randn(64, 32), dim=1)
    k = F.normalize(torch.randn(1000, 32), dim=1)
    exact = nn_search(q, k)
    low = nn_search(q.bfloat16(), k.bfloat16(), rerank=8, keys_exact=k, queries_exact=q,
                    chunk=3000)
    assert torch.equal(exact, low)


def test_rerank_in_row_blocks_is_the_same(monkeypatch):
    import sb_mitsuba.style.loss as L

    q = F.normalize(torch.randn(64, 32), dim=1)
    k = F.normalize(torch.randn(1000, 32), dim=1)
    exact = nn_search(q, k)
    monkeypatch.setattr(L, "RERANK_ROWS", 5)  # blocks of 5 rows, the last one short
    assert torch.equal(exact, nn_search(q.bfloat16(), k.bfloat16(), rerank=8, keys_exact=k,
                                        queries_exact=q))


@pytest.fixture(scope="module")
def realistic():
    """VGG hypercolumns of two crops of starry_night: a 'style' and a 'render'."""
    from PIL import Image

    im = np.asarray(Image.open("scenes/styles/starry_night.jpg").convert("RGB"), np.float32)
    im = torch.from_numpy(im / 255).permute(2, 0, 1)
    ex = get_extractor("cpu", downsample=4)
    with torch.no_grad():
        fs = ex(im[None, :, :96, :128])[0].flatten(1).T  # (768, 1152)
        fr = ex(im[None, :, 150:214, 200:264])[0].flatten(1).T  # (256, 1152)
    return fs, fr


def test_low_precision_search_same_neighbours(realistic):
    fs, fr = realistic
    sets = torch.randint(0, 4, (fs.shape[0],), generator=torch.Generator().manual_seed(1))
    d = make_dict(fs, sets, 4)
    rs = torch.randint(0, 4, (fr.shape[0],), generator=torch.Generator().manual_seed(2))
    l32, i32 = nnfm_loss(fr, rs, d, return_indices=True)
    for dt in (torch.bfloat16, torch.float16):
        l, i = nnfm_loss(fr, rs, d, search_dtype=dt, return_indices=True)
        assert torch.equal(i, i32), (dt, (i != i32).float().mean())
        assert torch.allclose(l, l32, atol=1e-6)
    # without re-ranking bf16 may swap near-ties; the loss stays within 1e-3
    l, i = nnfm_loss(fr, rs, d, search_dtype=torch.bfloat16, rerank=0, return_indices=True)
    assert (i == i32).float().mean() > 0.8 and abs(l.item() - l32.item()) < 1e-3


def test_projected_search_same_neighbours(realistic):
    """A search in the keys' first 32 of 1152 principal axes, re-ranked in all channels,
    picks the exact float32 neighbours (in fp32 and bf16); without re-ranking it would not."""
    from sb_mitsuba.style.loss import _search_setup

    fs, fr = realistic
    sets = torch.randint(0, 4, (fs.shape[0],), generator=torch.Generator().manual_seed(1))
    d = make_dict(fs, sets, 4)
    rs = torch.randint(0, 4, (fr.shape[0],), generator=torch.Generator().manual_seed(2))
    l32, i32 = nnfm_loss(fr, rs, d, return_indices=True)
    for dt in (None, torch.bfloat16):
        l, i = nnfm_loss(fr, rs, d, search_dtype=dt, dims=32, return_indices=True)
        assert torch.equal(i, i32), (dt, (i != i32).float().mean())
        assert torch.allclose(l, l32, atol=1e-6)
    q = F.normalize(fr - fr.mean(0), dim=1)
    qs, keys, rerank, exact, _ = _search_setup(q, d, torch.float32, 0, 32)
    assert keys.shape == (fs.shape[0], 32) and rerank >= 16 and exact is not None
    raw = nn_search(qs, keys)  # the projected scores alone
    assert (raw != nn_search(q, d.search_keys("cpu", torch.float32))).any()


def test_re_scored_search_with_sets_smaller_than_the_candidates(realistic):
    """Sets with fewer keys than the re-score's candidates (here 1, 3 and 5 keys against 16)
    and sets with one query: the bf16 projected search, re-scored once for every query, picks
    the float32 exact neighbour in each set."""
    fs, fr = realistic
    sets = torch.full((fs.shape[0],), 3, dtype=torch.int64)
    sets[:1], sets[1:4], sets[4:9] = 0, 1, 2
    d = make_dict(fs, sets, 4)
    rs = torch.randint(0, 4, (fr.shape[0],), generator=torch.Generator().manual_seed(2))
    rs[:1] = 0
    rs[1] = 1
    l32, i32 = nnfm_loss(fr, rs, d, return_indices=True)
    l, i = nnfm_loss(fr, rs, d, search_dtype=torch.bfloat16, dims=32, return_indices=True)
    assert torch.equal(i, i32), (i != i32).float().mean()
    assert torch.equal(d.sets[i], rs)  # same-set neighbours
    assert torch.allclose(l, l32, atol=1e-6)


def test_search_basis_is_the_keys_principal_subspace(realistic):
    fs, _ = realistic
    d = make_dict(fs, torch.zeros(fs.shape[0], dtype=torch.int64), 1)
    p = d.search_basis(16, "cpu")
    assert p.shape == (1152, 16)
    assert torch.allclose(p.T @ p, torch.eye(16), atol=1e-4)  # orthonormal columns
    k = d.search_keys("cpu", torch.float32)  # unit keys
    kept = (k @ p).square().sum(1).mean()  # energy on 16 principal axes
    rand = torch.linalg.qr(torch.randn(1152, 16, generator=torch.Generator().manual_seed(0)))[0]
    assert kept > 0.5 and kept > 5 * (k @ rand).square().sum(1).mean()
    assert d.search_dims(16) == 16 and d.search_dims(0) == 0 and d.search_dims(1152) == 0
    assert torch.equal(d.search_keys("cpu", torch.float32, 2000), k)  # ≥ C: all channels


def test_multi_style():
    d0, d1 = random_dict(seed=0), random_dict(seed=1)
    r = torch.rand(100, 16) * 3
    sets = torch.randint(0, 6, (100,))
    ids = torch.tensor([0] * 40 + [1] * 50 + [-1] * 10)
    loss = multi_style_nnfm_loss(r, sets, ids, [d0, d1])
    a = nnfm_loss(r[:40], sets[:40], d0) * 40
    b = nnfm_loss(r[40:90], sets[40:90], d1) * 50
    assert torch.allclose(loss, (a + b) / 90)


def test_tv_loss_hand_and_mask():
    img = torch.zeros(3, 3, 3)
    img[:, 1, 1] = 1.0
    full = torch.ones(3, 3, dtype=torch.bool)
    assert tv_loss(img, full).item() == pytest.approx(3 * 4)  # 4 pairs, 3 channels
    m = full.clone()
    m[1, 2] = False
    assert tv_loss(img, m).item() == pytest.approx(3 * 3)
    # background values never matter
    img2 = img.clone()
    img2[:, 1, 2] = 7.0
    assert tv_loss(img2, m).item() == pytest.approx(3 * 3)
    batch = torch.stack([img, img])
    assert tv_loss(batch, torch.stack([full, full])).item() == pytest.approx(12)
    x = torch.rand(2, 3, 5, 6, dtype=torch.float64, requires_grad=True)
    mk = torch.rand(2, 5, 6) > 0.3
    assert torch.autograd.gradcheck(lambda t: tv_loss(t, mk), (x,))


def test_gram_and_content():
    f = torch.randn(4, 10)
    g = gram_matrix(f)
    assert torch.allclose(g, f @ f.T / 10) and torch.allclose(g, g.T)
    assert gram_loss([f], [g]).item() == pytest.approx(0, abs=1e-10)
    assert gram_loss([f], [torch.zeros(4, 4)]).item() == pytest.approx(g.square().mean().item())
    assert content_loss(f, f + 2).item() == pytest.approx(4.0)
