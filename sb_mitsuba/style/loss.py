"""Losses: directional NNFM (paper eq. 3), masked total variation, and Gram/content baselines.

Directional NNFM: render features are zero-centred by their own per-channel mean (μ^R_L over
the N foreground features, for every layer L at once), style features by the dictionary's
``mean`` (μ^S_L); for each render feature of angle set α the nearest neighbour by cosine
distance is searched exactly among the style features of set α only (no gradient), and the
loss is the mean over all N of 1 − cos to that neighbour, differentiable in the render
features (through the centring too).

Departures / choices not fixed by the paper:
* An angle set without style features falls back to the nearest non-empty set, circularly
  (directions are axial, so set 0 neighbours set n−1); ties go to the lower set index side
  (α − δ before α + δ).
* The search runs in ``search_dtype`` (float32 by default; bfloat16/float16 optional). With a
  low-precision search each angle set's matmul keeps the best ``rerank`` candidates per
  feature, and one float32 re-score of all features' candidates (:func:`rescore`) picks among
  them, so the chosen neighbour equals the float32 one unless the true best is not among them
  (tests/test_loss.py and benchmarks/bench_loss.py: identical neighbours on VGG features;
  2.5–4× faster on this AMX CPU with bfloat16). Final distances are always float32
  (float64 for float64 inputs, e.g. gradcheck).
* ``dims`` (config ``search_dims``, default 128 of 1152 channels): the search runs on the
  keys' first principal axes (StyleDictionary.search_basis) and the best PROJECTED_RERANK
  candidates are re-scored in all channels, which picked the exact neighbour for every
  feature measured; the keys take 1/9 of the memory (0.1 instead of 0.8 GiB on the paper
  preset) and the search about 1/2 of the time.
* Multiple styles: each style region is centred by its own mean (it is matched against its own
  style, whose dictionary is centred by its own mean); features with a negative style id are
  ignored.

Owns the loss terms on features (NNFM, TV, Gram, content); it must not render or pick
views (objectives.py puts them together per view).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from .dictionary import StyleDictionary
from .features import feature_grid_mask

DEFAULT_CHUNK = 1 << 24  # similarity-block elements (64 MiB in float32)
#: Low-precision query rows are padded to a multiple of this: the number of queries per angle
#: set differs in every step, and each new shape made oneDNN JIT and cache another bf16 matmul
#: primitive (the process grew by ~10 MiB per step on the paper preset, and steps slowed).
ROW_BUCKET = 64
#: Candidates re-scored exactly after a search in the keys' principal axes (``dims``): on the
#: paper preset's scale-2 dictionary (359k keys × 1152) a 128-axis bf16 search with 16
#: candidates chose the float32 exact neighbour for every one of 22.8k render features
#: (8 candidates: 99.94 %); benchmarks/bench_loss.py measures it.
PROJECTED_RERANK = 16
#: Query rows re-scored at a time (their (rows, k, C) float32 candidates: 19 MiB at k = 16).
RERANK_ROWS = 256


# --- nearest-neighbour search ----------------------------------------------------------------
def nonempty_set_map(counts: torch.Tensor) -> torch.Tensor:
    """(n_sets,) counts → (n_sets,) int64: each set, or its nearest non-empty set circularly."""
    n = counts.numel()
    counts = counts.cpu()
    nonempty = torch.nonzero(counts > 0).flatten()
    if nonempty.numel() == 0:
        raise ValueError("style dictionary has no features")
    out = torch.empty(n, dtype=torch.int64)
    for a in range(n):
        for delta in range(n):
            if counts[(a - delta) % n] > 0:
                out[a] = (a - delta) % n
                break
            if counts[(a + delta) % n] > 0:
                out[a] = (a + delta) % n
                break
    return out


def nn_search(queries: torch.Tensor, keys: torch.Tensor, *, chunk: int = DEFAULT_CHUNK,
              rerank: int = 0, keys_exact: torch.Tensor | None = None,
              queries_exact: torch.Tensor | None = None,
              key_mean: torch.Tensor | None = None,
              key_norms: torch.Tensor | None = None) -> torch.Tensor:
    """Index of the max dot product key for each query, exactly and in bounded memory.

    queries (n, C), keys (m, C), same dtype (the search dtype), both L2-normalised.
    Similarity blocks of at most ``chunk`` elements (rows × key columns) are formed at a time.
    ``rerank`` > 0 (with ``keys_exact`` (m, C) and ``queries_exact`` (n, C) float32): keep the
    top ``rerank`` candidates per query and re-score them exactly — for low-precision search
    dtypes (:func:`rescore`). Returns (n,) int64 in [0, m).
    """
    exact = rerank and keys_exact is not None and queries_exact is not None
    cand = candidates(queries, keys, min(rerank, keys.shape[0]) if exact else 1, chunk=chunk)
    if cand.shape[1] == 1:
        return cand[:, 0]
    return rescore(queries_exact, cand, keys_exact, key_mean, key_norms)


def candidates(queries: torch.Tensor, keys: torch.Tensor, k: int, *,
               chunk: int = DEFAULT_CHUNK) -> torch.Tensor:
    """(n, k) int64 in [0, m): each of the (n, C) ``queries``' ``k`` ≤ m best (m, C) ``keys``
    by dot product in the search dtype, best first, in similarity blocks of at most ``chunk``
    elements."""
    n0 = queries.shape[0]
    pad = -n0 % ROW_BUCKET if queries.dtype in (torch.bfloat16, torch.float16) else 0
    if pad:  # zero rows, dropped at the end: few distinct (oneDNN) matmul shapes
        queries = F.pad(queries, (0, 0, 0, pad))
    n, m = queries.shape[0], keys.shape[0]
    cols = min(m, max(1, chunk))
    rows = max(1, chunk // cols)
    out = torch.empty(n, k, dtype=torch.int64, device=queries.device)
    for r0 in range(0, n, rows):
        q = queries[r0: r0 + rows]
        best_v = best_i = None
        for c0 in range(0, m, cols):
            sim = q @ keys[c0: c0 + cols].T
            if k == 1:
                v, i = sim.max(dim=1, keepdim=True)
            else:
                v, i = sim.topk(min(k, sim.shape[1]), dim=1)
            i = i + c0
            if best_v is None:
                best_v, best_i = v, i
            else:
                v, i = torch.cat([best_v, v], 1), torch.cat([best_i, i], 1)
                best_v, sel = v.topk(min(k, v.shape[1]), dim=1)
                best_i = i.gather(1, sel)
        out[r0: r0 + rows] = best_i
    return out[:n0]


def rescore(queries_exact: torch.Tensor, cand: torch.Tensor, keys_exact: torch.Tensor,
            key_mean: torch.Tensor | None = None,
            key_norms: torch.Tensor | None = None) -> torch.Tensor:
    """(n,) int64: the best of each row's candidate keys ``cand`` (n, k), re-scored exactly
    against the (n, C) float32 ``queries_exact``, in blocks of ``RERANK_ROWS`` rows. If
    ``key_mean`` (C,) is given, ``keys_exact`` are raw (e.g. float16 dictionary) features,
    centred and normalised in float32 after the gather, so no float32 copy of the dictionary
    is needed; with ``key_norms`` (m,) = ‖keys_exact − key_mean‖ as well, the score is
    (q·c − q·μ)/‖c − μ‖, the same number without centring the (rows, k, C) candidates."""
    return torch.cat([  # in row blocks: (rows, k, C) float32 candidates were 0.2 GiB
        _rerank(queries_exact[b: b + RERANK_ROWS], cand[b: b + RERANK_ROWS], keys_exact,
                key_mean, key_norms)[:, 0]
        for b in range(0, cand.shape[0], RERANK_ROWS)])


def _rerank(qe: torch.Tensor, cand_i: torch.Tensor, keys_exact: torch.Tensor,
            key_mean: torch.Tensor | None, key_norms: torch.Tensor | None) -> torch.Tensor:
    """The best of each row's candidates ``cand_i`` (r, k) re-scored exactly against the
    (r, C) queries ``qe`` → (r, 1) indices (see :func:`rescore`)."""
    cand = keys_exact[cand_i].to(qe.dtype)  # (r, k, C)
    exact = torch.einsum("rc,rkc->rk", qe, cand)
    if key_mean is not None:  # raw keys: q·(c − μ)/‖c − μ‖
        mu = key_mean.to(qe)
        norms = key_norms.to(qe)[cand_i] if key_norms is not None else (cand - mu).norm(dim=2)
        exact = (exact - (qe @ mu)[:, None]) / norms.clamp_min(1e-12)
    return cand_i.gather(1, exact.argmax(1, keepdim=True))


def _search_setup(q: torch.Tensor, dictionary: StyleDictionary, search_dtype: torch.dtype,
                  rerank: int, dims: int):
    """What a search of the (n, C) centred unit queries ``q`` needs: (queries in the search
    space and dtype, keys, rerank, exact keys, key norms) — the keys' first ``dims`` principal
    axes when ``dims`` (:meth:`StyleDictionary.search_dims`), re-ranked exactly then."""
    dev = q.device
    exact_dtype = torch.float64 if q.dtype == torch.float64 else torch.float32
    dims = dictionary.search_dims(dims)
    keys = dictionary.search_keys(dev, search_dtype, dims)
    qs = (q @ dictionary.search_basis(dims, dev).to(q.dtype) if dims else q).to(search_dtype)
    if dims:
        rerank = max(rerank, PROJECTED_RERANK)
    elif search_dtype == exact_dtype:
        rerank = 0
    if not rerank:
        return qs, keys, 0, None, None
    # raw (float16) features, centred and normalised after the gather: no float32 copy
    return qs, keys, rerank, dictionary.features.to(dev), dictionary.centred_norms(dev)


def _search_in_sets(q: torch.Tensor, eff_sets: torch.Tensor, dictionary: StyleDictionary,
                    search_dtype: torch.dtype, chunk: int, rerank: int,
                    mode: str, dims: int = 0) -> torch.Tensor:
    """Global dictionary index of the nearest same-set style feature for each query row."""
    offsets = dictionary.offsets.cpu().tolist()
    if mode == "batched":
        keys = dictionary.search_keys(q.device, search_dtype)
        return _batched_search(q.to(search_dtype), eff_sets, keys, offsets, chunk)
    qs, keys, rerank, exact, norms = _search_setup(q, dictionary, search_dtype, rerank, dims)
    order = torch.argsort(eff_sets, stable=True)
    counts = torch.bincount(eff_sets, minlength=dictionary.n_sets).cpu().tolist()
    k = max(1, rerank)
    cand = torch.empty(len(order), k, dtype=torch.int64, device=q.device)  # global, sorted
    start = 0
    for a, cnt in enumerate(counts):  # one matmul block per present set
        if cnt == 0:
            continue
        lo, hi = offsets[a], offsets[a + 1]
        local = candidates(qs[order[start: start + cnt]], keys[lo:hi], min(k, hi - lo),
                           chunk=chunk) + lo
        # a set with fewer keys than k: its best candidate repeated (it wins the re-score)
        fill = local[:, :1].expand(-1, k - local.shape[1])
        cand[start: start + cnt] = torch.cat([local, fill], 1)
        start += cnt
    # One exact re-score of every query's candidates, not one per set: per set, a set's few
    # queries would be re-scored in a call of their own (a touch-up's hundred-odd cells in 23
    # sets then cost as much search time as a full view's 2000).
    best = rescore(q[order], cand, exact, dictionary.mean, norms) if rerank else cand[:, 0]
    idx = torch.empty_like(order)
    idx[order] = best
    return idx


def _batched_search(qs: torch.Tensor, eff_sets: torch.Tensor, keys: torch.Tensor,
                    offsets: list[int], chunk: int) -> torch.Tensor:
    """Padded batched variant of the per-set search (one bmm over all present sets).

    Queries and keys are zero-padded per set; padded keys score −inf. Kept for benchmarking:
    padding to the largest set wastes work when set sizes differ.
    """
    dev = qs.device
    present = torch.unique(eff_sets).cpu().tolist()
    sizes = [offsets[a + 1] - offsets[a] for a in present]
    max_m = max(sizes)
    n_p = len(present)
    kp = torch.zeros(n_p, max_m, keys.shape[1], dtype=keys.dtype, device=dev)
    kvalid = torch.zeros(n_p, max_m, dtype=torch.bool, device=dev)
    for j, a in enumerate(present):
        kp[j, : sizes[j]] = keys[offsets[a]: offsets[a + 1]]
        kvalid[j, : sizes[j]] = True
    slot = torch.full((int(eff_sets.max()) + 1,), -1, dtype=torch.int64, device=dev)
    slot[torch.tensor(present, device=dev)] = torch.arange(n_p, device=dev)
    js = slot[eff_sets]
    order = torch.argsort(js, stable=True)
    counts = torch.bincount(js, minlength=n_p)
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.arange(js.numel(), device=dev) - starts[js[order]]
    max_n = int(counts.max())
    rows = max(1, chunk // max(1, n_p * max_m))
    qp = torch.zeros(n_p, max_n, qs.shape[1], dtype=qs.dtype, device=dev)
    qp[js[order], rank] = qs[order]
    best = torch.empty(n_p, max_n, dtype=torch.int64, device=dev)
    for r0 in range(0, max_n, rows):
        sim = torch.bmm(qp[:, r0: r0 + rows], kp.transpose(1, 2))
        sim.masked_fill_(~kvalid[:, None, :], float("-inf"))
        best[:, r0: r0 + rows] = sim.argmax(2)
    off = torch.tensor([offsets[a] for a in present], device=dev)
    idx = torch.empty_like(order)
    idx[order] = best[js[order], rank] + off[js[order]]
    return idx


# --- NNFM ------------------------------------------------------------------------------------
def _nnfm_sum(render_feats: torch.Tensor, render_sets: torch.Tensor,
              dictionary: StyleDictionary, *, directional: bool, chunk: int,
              search_dtype: torch.dtype | None, rerank: int,
              mode: str, dims: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Σ_i (1 − cos) over the N rows, and the chosen global dictionary indices (N,)."""
    if render_feats.ndim != 2 or render_feats.shape[1] != dictionary.features.shape[1]:
        raise ValueError(f"render_feats must be (N, {dictionary.features.shape[1]}), "
                         f"got {tuple(render_feats.shape)}")
    dev = render_feats.device
    exact_dtype = torch.float64 if render_feats.dtype == torch.float64 else torch.float32
    if search_dtype is None:
        search_dtype = exact_dtype
    if render_feats.shape[0] == 0:
        return render_feats.sum() * 0, torch.empty(0, dtype=torch.int64, device=dev)
    r = render_feats.to(exact_dtype)
    r_hat = F.normalize(r - r.mean(0, keepdim=True), dim=1)
    with torch.no_grad():
        if directional and dictionary.n_sets > 1:
            eff = nonempty_set_map(dictionary.counts).to(dev)[render_sets.to(dev).long()]
            idx = _search_in_sets(r_hat.detach(), eff, dictionary, search_dtype, chunk,
                                  rerank, mode, dims)
        else:
            qs, keys, rr, exact, norms = _search_setup(r_hat.detach(), dictionary, search_dtype,
                                                       rerank, dims)
            idx = nn_search(qs, keys, chunk=chunk, rerank=rr, keys_exact=exact,
                            queries_exact=r_hat.detach(), key_mean=dictionary.mean,
                            key_norms=norms)
    fdev = dictionary.features.device
    s = dictionary.features[idx.to(fdev)].to(dev, exact_dtype)
    s_hat = F.normalize(s - dictionary.mean.to(dev, exact_dtype), dim=1)
    cos = (r_hat * s_hat).sum(1)
    return (1 - cos).sum(), idx


def nnfm_loss(render_feats: torch.Tensor, render_sets: torch.Tensor,
              dictionary: StyleDictionary, *, directional: bool = True,
              chunk: int = DEFAULT_CHUNK, search_dtype: torch.dtype | None = None,
              rerank: int = 8, mode: str = "loop", dims: int = 0,
              return_indices: bool = False):
    """Directional NNFM loss (paper eq. 3).

    render_feats: (N, C) float hypercolumns of the N foreground render pixels (feature grid).
    render_sets: (N,) int64 angle sets R_α in [0, n_sets) (ignored if not ``directional``).
    directional=False, or a one-set dictionary, gives the undirected NNFM (ARF/NNST; τ = 180°).
    search_dtype: None = float32 (float64 for float64 inputs); torch.bfloat16 is ~5× faster
    on AMX CPUs, torch.float16 on GPUs; ``rerank`` float32 re-scoring then applies.
    mode: "loop" (one matmul per present set) or "batched" (padded bmm; no rerank).
    dims: search in the dictionary's first ``dims`` principal axes (``search_dims`` in the
    config; 0 = all channels) and re-score the best max(rerank, PROJECTED_RERANK) exactly.
    Returns a scalar tensor in [0, 2] (and the (N,) int64 chosen dictionary indices).
    """
    total, idx = _nnfm_sum(render_feats, render_sets, dictionary, directional=directional,
                           chunk=chunk, search_dtype=search_dtype, rerank=rerank, mode=mode,
                           dims=dims)
    loss = total / max(1, render_feats.shape[0])
    return (loss, idx) if return_indices else loss


def multi_style_nnfm_loss(render_feats: torch.Tensor, render_sets: torch.Tensor,
                          style_ids: torch.Tensor, dictionaries: list[StyleDictionary],
                          **kw) -> torch.Tensor:
    """NNFM with one dictionary per style region (paper §3.6).

    style_ids: (N,) int64, the dictionary of each render feature; negative ids are ignored.
    Each region is centred by its own mean. Mean over all features with a valid id.
    ``kw`` as for :func:`nnfm_loss` (``return_indices`` excluded).
    """
    style_ids = style_ids.to(render_feats.device).long()
    valid = (style_ids >= 0) & (style_ids < len(dictionaries))
    total = render_feats.sum() * 0
    for s in torch.unique(style_ids[valid]).tolist():
        sel = style_ids == s
        part, _ = _nnfm_sum(render_feats[sel], render_sets[sel], dictionaries[s],
                            directional=kw.get("directional", True),
                            chunk=kw.get("chunk", DEFAULT_CHUNK),
                            search_dtype=kw.get("search_dtype"), rerank=kw.get("rerank", 8),
                            mode=kw.get("mode", "loop"), dims=kw.get("dims", 0))
        total = total + part
    return total / max(1, int(valid.sum()))


# --- total variation -------------------------------------------------------------------------
def tv_loss(img: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Masked total variation: Σ of squared differences of horizontally and vertically
    neighbouring pixel pairs that are *both* foreground, over channels; mean over the batch.

    img: (3, H, W) or (B, 3, H, W) float; mask: (H, W) or (B, H, W) bool.
    A *sum* (not a mean) over pixels: with the paper's λ = 2e-5 a mean would be negligible
    next to the NNFM term (~0.1–1), while a 512² render with typical squared neighbour
    differences ~1e-3 sums to ~1e3, i.e. λ·L_TV ~ 0.02 — the regularising scale intended.
    The batch mean keeps λ independent of the number of views per step.
    """
    x = img if img.ndim == 4 else img[None]
    m = mask if mask.ndim == 3 else mask[None]
    m = m.to(x.device).bool()
    mh = (m[..., :, 1:] & m[..., :, :-1]).unsqueeze(1).to(x.dtype)
    mv = (m[..., 1:, :] & m[..., :-1, :]).unsqueeze(1).to(x.dtype)
    dh = (x[..., :, 1:] - x[..., :, :-1]).square() * mh
    dv = (x[..., 1:, :] - x[..., :-1, :]).square() * mv
    return (dh.sum() + dv.sum()) / x.shape[0]


# --- baselines -------------------------------------------------------------------------------
def gram_matrix(feat: torch.Tensor) -> torch.Tensor:
    """(C, N) features → (C, C) Gram matrix F Fᵀ / N."""
    return feat @ feat.T / max(1, feat.shape[1])


def gram_loss(render_layers: list[torch.Tensor], style_grams: list[torch.Tensor]) -> torch.Tensor:
    """Gatys et al.: Σ over layers of the mean squared difference of Gram matrices.

    render_layers: list of (C_l, N_l) features; style_grams: list of (C_l, C_l).
    """
    if len(render_layers) != len(style_grams):
        raise ValueError("render_layers and style_grams differ in length")
    total = render_layers[0].new_zeros(())
    for f, g in zip(render_layers, style_grams, strict=True):
        total = total + (gram_matrix(f) - g.to(f)).square().mean()
    return total


def content_loss(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Mean squared difference of two same-shape feature tensors."""
    return (a - b).square().mean()


# --- Gram-matrix helpers of the Gatys layers (gram / wu2019 objectives, metrics) ----------

#: Gatys style layers, indices into features.VGG_LAYERS: relu1_1, relu2_1, relu3_1. Gatys et al.
#: also use relu4_1 and relu5_1; our backbone stops at relu3_3 (features.py).
GRAM_LAYERS = (0, 2, 4)
#: Content layer (relu3_2; Gatys et al. use conv4_2, beyond our backbone).
CONTENT_LAYER = 5


def layer_masks(mask: torch.Tensor, layers: list[torch.Tensor]) -> list[torch.Tensor]:
    """Foreground mask (H, W) bool → one (h_l, w_l) bool per (1, C_l, h_l, w_l) layer map:
    True where the whole pooled block of the layer cell is foreground."""
    h = mask.shape[-2]
    return [feature_grid_mask(mask, max(1, h // x.shape[-2])).to(x.device) for x in layers]


def masked_layer_features(layers: list[torch.Tensor], masks: list[torch.Tensor],
                          which: tuple[int, ...]) -> list[torch.Tensor]:
    """(C_l, N_l) float32 features of the selected layers at their masks' True cells."""
    return [layers[i][0][:, masks[i]].float() for i in which]


def style_layer_grams(extractor, image: np.ndarray, mask: np.ndarray | None,
                      which: tuple[int, ...] = GRAM_LAYERS) -> list[torch.Tensor]:
    """Gram matrices (C_l, C_l) float32 of a style image ``(H, W, 3)`` in [0, 1] over its
    partial-style ``mask`` (H, W) bool (None: whole image), on the extractor's device."""
    bb = extractor.backbone
    dev = next(bb.parameters()).device if isinstance(bb, torch.nn.Module) else "cpu"
    x = torch.from_numpy(np.ascontiguousarray(image, np.float32)).permute(2, 0, 1)[None].to(dev)
    m = (torch.from_numpy(np.asarray(mask, bool)) if mask is not None
         else torch.ones(image.shape[:2], dtype=torch.bool)).to(dev)
    with torch.no_grad():
        layers = extractor.forward_layers(x)
        feats = masked_layer_features(layers, layer_masks(m, layers), which)
    return [gram_matrix(f) for f in feats]


def relative_gram_loss(render_feats: list[torch.Tensor],
                       style_grams: list[torch.Tensor]) -> torch.Tensor:
    """Mean over layers of ‖G(F_l) − G_l‖²_F / ‖G_l‖²_F (scalar, ≥ 0; 0 = same statistics).

    render_feats: (C_l, N_l) per layer; style_grams: (C_l, C_l) per layer.
    Departure from Gatys et al. (who weight raw squared Gram differences by 1/(4 N² M²)):
    normalizing by the style's own Gram energy makes every layer O(1) whatever its activation
    scale (our Caffe-scale VGG activations give raw Gram errors of 1e6–1e9), so the default
    weights content_weight = direction_weight = 1 are meaningful.
    """
    total = render_feats[0].new_zeros(())
    for f, g in zip(render_feats, style_grams, strict=True):
        total = total + gram_loss([f], [g]) / g.square().mean().clamp_min(1e-12)
    return total / len(style_grams)
