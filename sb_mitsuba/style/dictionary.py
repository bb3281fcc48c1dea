"""Dictionary of rotated style features F^S_α (paper §3.2; partial styles §3.6).

Pipeline of :func:`build_dictionary`: ETF of the grey style image → angle sets I_α → for each
rotation θ_k = k·τ, k = 0 … 180/τ − 1, rotate the image (bilinear), I_α (nearest) and a
validity mask (image extent ∧ partial-style mask, nearest) on an expanded canvas → VGG
hypercolumns at 1/d resolution → each feature whose d×d block is entirely valid goes to the
set of its *rotated* direction.

Order of the work (the result is that of the pipeline as written above, bit for bit; test
``test_build_matches_the_reference``): first every rotation's I_α and validity (cheap, no VGG),
which fixes how many features each set gets, hence the final layout; then one VGG pass per
rotation whose kept cells are copied straight to their rows of the preallocated dictionary
(no concatenation of the rotations and no sort by set, each a copy of the whole dictionary).
Time is then almost all the backbone's (``benchmarks/bench_precompute.py``).

Direction bookkeeping (image coordinates: x = columns to the right, y = rows *down*, angles
from +x toward +y, as ``etf.edge_tangent_flow`` returns them). Rotating the picture by θ
counter-clockwise *on screen* maps a vector (x, y) to (x cosθ + y sinθ, −x sinθ + y cosθ)
(the usual CCW rotation written for a y-up frame, with y negated on both sides). The direction
(cos a, sin a) becomes (cos(a − θ), sin(a − θ)): its angle is a − θ. With θ = kτ and sets
centred on multiples of τ, set s maps exactly to set (s − k) mod 180/τ.

Rotations cover [0°, 180°), not [0°, 360°): the paper says "in increments of τ" without a
range. Since directions are axial, rotations kτ, k < 180/τ already send every source set to
every target set exactly once; a further 180° rotation maps each set onto itself and would
only add the point-reflected copies of the same patterns (twice the memory, and only a
difference for styles that are not symmetric under a half turn, e.g. directional shading).

Departures from the paper, all documented where they happen: the canvas outside the rotated
image is filled with the style's mean colour (so border features see a neutral surround, not
black); features whose d×d block touches the padding or the partial mask's outside are dropped;
the ETF is computed on the whole style image even with a partial mask (directions near the
mask's border continue the strokes outside it); with ``stroke_check`` > 0 (config
``style_stroke_check``, default 15°) features whose own strokes do not run along their ETF
angle are dropped (:func:`stroke_agreement`; on the plane the restricted search chose exactly
those: docs/DESIGN.md). The check keeps 64 % of *The Starry Night*'s pixels at 384 px, 51 % of
*The Great Wave*'s, 79 % of *The Scream*'s, and the dictionary shrinks by as much.

Example sizes (τ = 5°, d = 4, fp16, 1152 channels): for the 512×320 starry_night style the
bound of :func:`estimate_dictionary_bytes` is 813 MiB; the built dictionary holds 361 812
features (9 935–10 137 per set), 798 MiB; built in 39 s with the float32 VGG on 2 CPU cores
(``benchmarks/bench_loss.py``, as recorded in ``docs/PERFORMANCE.md``; an earlier 82 s was
measured while other jobs shared the CPU).

Owns the rotated style dictionary and its cache file; it must not load images from disk
or resize styles per scale (style.py does).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from .. import __version__
from ..cache import CorruptCacheError, load_or_build, load_state, save_state
from ..config import n_angle_sets
from ..errors import InputError
from ..flow.etf import angle_sets, edge_tangent_flow
from ..flow.orientation import axial_difference, orientation_field
from ..scene.color import to_gray
from .features import FeatureExtractor
from .rotation import cell_labels, cell_mask, rotate_image, rotated_canvas_size

# 2: checked files (cache.py); 3: feature-cell labels follow the hypercolumn grid (cell_labels);
# 4: the principal axes of the search keys are stored (StyleDictionary.axes)
FORMAT_VERSION = 4

#: Integration scale (style pixels) of the structure tensor that checks each feature's strokes
#: against its ETF angle (:func:`stroke_agreement`): the scale at which the stroke metrics of
#: ``texture_metrics`` look at a result (σ = 2 rendered pixels = 2 style pixels).
STROKE_SIGMA = 2.0

#: Rows converted at a time when deriving search keys (8192 × 1152 float32 = 36 MiB of
#: temporaries; 65536 rows made a 600 MiB spike on the first step).
_BLOCK = 8192
#: Keys sampled (evenly strided) to estimate the search basis (:func:`principal_axes`): a
#: 1152² second moment and its eigh, ~1.5 s on 2 cores, once per build (the axes are saved);
#: more rows did not change the chosen neighbours.
_BASIS_ROWS = 32768


@dataclass
class StyleDictionary:
    """Style features grouped by rotated angle set.

    features: (N, C) float16 (default) hypercolumns, sorted by set.
    sets: (N,) int64 in [0, n_sets), non-decreasing.
    offsets: (n_sets + 1,) int64; set α is ``features[offsets[α]:offsets[α + 1]]``.
    mean: (C,) float32, per-channel mean over all N features (the per-layer means μ^S_L
        concatenated), computed from the float32 features before the cast.
    layer_slices: channel ranges of the VGG layers in C.
    tau: angle-set width in degrees (n_sets = 180/τ).
    axes: (C, C) float32 :func:`principal_axes` of the features, or None (computed on first
        use); built and saved with the dictionary, so a loaded one does not recompute them.
        Not counted in :attr:`nbytes` (C²·4 bytes, 5 MiB at C = 1152).
    """

    features: torch.Tensor
    sets: torch.Tensor
    offsets: torch.Tensor
    mean: torch.Tensor
    layer_slices: tuple[slice, ...]
    tau: float
    axes: torch.Tensor | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_sets(self) -> int:
        return int(self.offsets.numel() - 1)

    @property
    def counts(self) -> torch.Tensor:
        """(n_sets,) int64 number of features per set."""
        return self.offsets[1:] - self.offsets[:-1]

    @property
    def nbytes(self) -> int:
        ts = (self.features, self.sets, self.offsets, self.mean)
        return int(sum(t.numel() * t.element_size() for t in ts))

    def set_features(self, alpha: int) -> torch.Tensor:
        """(n_α, C) features of set α."""
        return self.features[int(self.offsets[alpha]): int(self.offsets[alpha + 1])]

    def search_dims(self, dims: int) -> int:
        """The search's width: ``dims`` principal axes when 0 < dims < C, else 0 (all C)."""
        return int(dims) if 0 < int(dims) < self.features.shape[1] else 0

    def full_basis(self) -> torch.Tensor:
        """(C, C) float32 :attr:`axes`, computed (:func:`principal_axes`) if not yet known."""
        if self.axes is None:
            self.axes = principal_axes(self.features, self.mean)
        return self.axes

    def search_basis(self, dims: int, device: torch.device | str) -> torch.Tensor:
        """(C, dims) float32 orthonormal columns: the top ``dims`` principal axes (of the
        uncentred second moment) of the search keys, so that q·k ≈ (qP)·(kP) for unit q, k.

        The first ``dims`` columns of :attr:`axes` (no eigendecomposition once the dictionary
        is built or loaded). Cached per (dims, device).
        """
        key = ("basis", int(dims), str(torch.device(device)))
        if key not in self._cache:
            self._cache[key] = self.full_basis()[:, :dims].contiguous().to(device)
        return self._cache[key]

    def search_keys(self, device: torch.device | str, dtype: torch.dtype,
                    dims: int = 0) -> torch.Tensor:
        """(N, C) centred (minus ``mean``), L2-normalised features in ``dtype`` on ``device``;
        with ``dims`` (:meth:`search_dims`), their (N, dims) coordinates on
        :meth:`search_basis` instead (an approximate search, re-ranked exactly: loss.py).

        Cached per (device, dtype, dims), for the search of every iteration, with
        :meth:`centred_norms` from the same pass."""
        dims = self.search_dims(dims)
        key = (str(torch.device(device)), dtype, dims)
        if key not in self._cache:
            basis = self.search_basis(dims, device) if dims else None
            out = torch.empty(self.features.shape[0], dims or self.features.shape[1],
                              dtype=dtype, device=device)
            norms = []
            for i, c in self._centred_blocks(device):
                norms.append(c.norm(dim=1))
                x = c / norms[-1].clamp_min(1e-12)[:, None]  # = F.normalize
                out[i: i + len(x)] = (x if basis is None else x @ basis).to(dtype)
            self._cache[key] = out
            self._cache.setdefault(("norms", str(torch.device(device))), torch.cat(norms))
        return self._cache[key]

    def centred_norms(self, device: torch.device | str) -> torch.Tensor:
        """(N,) float32 ‖feature − mean‖ on ``device``, cached (the search's re-scoring)."""
        key = ("norms", str(torch.device(device)))
        if key not in self._cache:
            self._cache[key] = torch.cat([c.norm(dim=1) for _, c in self._centred_blocks(device)])
        return self._cache[key]

    def _centred_blocks(self, device: torch.device | str):
        """(row, (n, C) float32 features − mean) in ``_BLOCK``-row blocks: no float32 copy."""
        mean = self.mean.to(device)
        for i in range(0, self.features.shape[0], _BLOCK):
            yield i, self.features[i: i + _BLOCK].to(device).float() - mean

    def drop_search_cache(self) -> None:
        """Free the cached search keys and norms (a finished scale's: ~the dictionary's size)."""
        self._cache.clear()

    def to(self, device: torch.device | str) -> StyleDictionary:
        """A copy on ``device`` (key cache not carried over)."""
        return StyleDictionary(self.features.to(device), self.sets.to(device),
                               self.offsets.to(device), self.mean.to(device),
                               self.layer_slices, self.tau,
                               None if self.axes is None else self.axes.to(device))

    # --- persistence -----------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """A checked cache file (:func:`sb_mitsuba.cache.save_state`), written atomically."""
        save_state(path, {
            "format": FORMAT_VERSION,
            "features": self.features.cpu(),
            "sets": self.sets.cpu(),
            "offsets": self.offsets.cpu(),
            "mean": self.mean.cpu(),
            "axes": self.full_basis().cpu(),
            "layer_slices": [[s.start, s.stop] for s in self.layer_slices],
            "tau": float(self.tau),
        })

    @classmethod
    def load(cls, path: str | Path, device: torch.device | str = "cpu") -> StyleDictionary:
        """Load a saved dictionary; raises :class:`~sb_mitsuba.cache.CorruptCacheError` on any
        damage (the file's checksum, its format and the consistency of its shapes)."""
        state = load_state(path)
        try:
            if not isinstance(state, dict) or state.get("format") != FORMAT_VERSION:
                raise ValueError(f"format {getattr(state, 'get', dict().get)('format')!r} != "
                                 f"{FORMAT_VERSION}")
            feats, sets, offsets, mean, axes = (state[k] for k in ("features", "sets", "offsets",
                                                                   "mean", "axes"))
            n, c = feats.shape
            if sets.shape != (n,) or mean.shape != (c,) or int(offsets[-1]) != n:
                raise ValueError("inconsistent shapes")
            if axes.shape != (c, c) or axes.dtype != torch.float32:
                raise ValueError(f"axes {tuple(axes.shape)} {axes.dtype} != ({c}, {c}) float32")
            if bool((offsets[1:] < offsets[:-1]).any()) or int(offsets[0]) != 0:
                raise ValueError("offsets are not monotone")
            slices = tuple(slice(int(a), int(b)) for a, b in state["layer_slices"])
        except Exception as e:
            raise CorruptCacheError(f"{path}: corrupt dictionary ({e})") from e
        return cls(feats, sets, offsets, mean, slices, float(state["tau"]), axes).to(device)


# --- pure helpers ----------------------------------------------------------------------------
def estimate_dictionary_bytes(h: int, w: int, tau: float, downsample: int = 4,
                              dtype: torch.dtype = torch.float16, channels: int = 1152) -> int:
    """Upper bound of a dictionary's size for an h×w style.

    Each rotation keeps only d×d blocks entirely inside the rotated image, at most h·w/d² of
    them (disjoint blocks in an area h·w); each costs C·itemsize + 8 (its int64 set).
    """
    n_rot = n_angle_sets(tau)
    per = channels * torch.empty((), dtype=dtype).element_size() + 8
    return int(n_rot * math.ceil(h * w / downsample**2) * per + channels * 4)


def principal_axes(features: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
    """(C, C) float32 eigenvectors, by descending eigenvalue, of the uncentred second moment of
    the search keys (features − mean, L2-normalised) of (N, C) ``features``.

    Estimated from an evenly strided sample of at most ``_BASIS_ROWS`` rows (deterministic),
    eigenvectors in float64, on the features' device. Call it on the features as stored (after
    their cast to the dictionary's dtype), so a built and a loaded dictionary agree bit for bit.
    """
    n = features.shape[0]
    rows = torch.arange(0, n, max(1, -(-n // _BASIS_ROWS)), device=features.device)
    x = F.normalize(features[rows].float() - mean.to(features.device), dim=1)
    _, vecs = torch.linalg.eigh((x.T @ x).double())  # ascending eigenvalues
    return vecs.flip(1).float()


def _as_tensor(x, dtype=None) -> torch.Tensor:
    t = torch.from_numpy(np.ascontiguousarray(x)) if isinstance(x, np.ndarray) else x
    return t if dtype is None else t.to(dtype)


# --- building --------------------------------------------------------------------------------
@dataclass
class _Rotation:
    """Which cells one rotation θ = kτ contributes, before any feature is computed.

    k: the rotation; size: (H', W') its canvas; keep: (H'/d, W'/d) bool cells whose bin is
    entirely valid; sets: (n_k,) int64 rotated sets of the kept cells, row-major cell order
    (both empty when the canvas is under d px).
    """

    k: int
    size: tuple[int, int]
    keep: torch.Tensor
    sets: torch.Tensor


def _rotation(sets: torch.Tensor, valid: torch.Tensor, k: int, tau: float,
              downsample: int, agree: torch.Tensor | None = None) -> _Rotation:
    """Rotate the angle sets and the validity by θ = kτ (one nearest-neighbour resampling).

    agree: (H, W) bool or None: pixels whose strokes agree with their set
    (:func:`stroke_agreement`); a cell is kept only if the pixel under its centre does.
    """
    n = n_angle_sets(tau)
    d = downsample
    h, w = sets.shape[-2:]
    theta = k * tau
    size = rotated_canvas_size(h, w, theta)
    if size[0] < d or size[1] < d:
        return _Rotation(k, size, torch.zeros(0, 0, dtype=torch.bool, device=sets.device),
                         sets.new_zeros(0))
    maps = [sets.float(), valid.float()] + ([] if agree is None else [agree.float()])
    labels = rotate_image(torch.stack(maps), theta, "nearest", size)
    set_r, val_r = labels[0].round().long(), labels[1] > 0.5
    cells = (size[0] // d, size[1] // d)  # the hypercolumn grid (features.FeatureExtractor)
    keep = cell_mask(val_r, cells)
    if agree is not None:
        keep = keep & (cell_labels(labels[2], cells) > 0.5)
    s = (cell_labels(set_r, cells)[keep] - k) % n  # a CCW turn by θ maps angle a to a − θ
    return _Rotation(k, size, keep, s)


def _kept_features(img: torch.Tensor, fill: torch.Tensor, rot: _Rotation, tau: float,
                   extractor: FeatureExtractor) -> torch.Tensor:
    """(n_k, C) float32 hypercolumns of the kept cells of one rotation, row-major cell order.

    img (3, H, W) RGB in [0, 1]; fill (3, 1, 1) the canvas colour. The image and its coverage
    share one bilinear resampling. The same numbers as ``extractor(canvas)[0][:, keep].T``:
    :func:`sb_mitsuba.style.features.hypercolumns` forms only the kept cells' columns (no
    (C, H'/d, W'/d) concatenation of the whole canvas).
    """
    n_k = int(rot.sets.numel())
    if n_k == 0:
        return torch.empty(n_k, extractor.channels, dtype=torch.float32, device=img.device)
    h, w = img.shape[-2:]
    ones = torch.ones(1, h, w, dtype=img.dtype, device=img.device)
    both = rotate_image(torch.cat([img, ones]), rot.k * tau, "bilinear", rot.size)
    canvas = both[:3] + (1 - both[3:]) * fill  # Departure: mean-colour canvas, not black
    with torch.inference_mode():
        return extractor(canvas[None].clamp(0, 1), rot.keep)


def rotated_features(img: torch.Tensor, sets: torch.Tensor, valid: torch.Tensor, k: int,
                     tau: float, extractor: FeatureExtractor) -> tuple[torch.Tensor, torch.Tensor]:
    """Features of the style rotated by θ = kτ (CCW on screen) and their rotated angle sets.

    img (3, H, W) RGB in [0, 1]; sets (H, W) int64 angle sets of the unrotated image; valid
    (H, W) bool. Returns (n_k, C) float32 features of the feature-grid cells whose d×d block
    is entirely valid, and their (n_k,) int64 sets (s − k) mod 180/τ.
    """
    fill = img[:, valid].mean(1).view(3, 1, 1)
    rot = _rotation(sets, valid, k, tau, extractor.downsample)
    return _kept_features(img, fill, rot, tau, extractor), rot.sets


def stroke_agreement(gray: torch.Tensor, angle: torch.Tensor, max_deg: float,
                     sigma: float = STROKE_SIGMA) -> torch.Tensor:
    """(H, W) bool: pixels whose local stroke direction is within ``max_deg`` of their ETF angle.

    gray (H, W) float style luma; angle (H, W) radians, the ETF the angle sets come from. The
    local direction is the structure tensor's (``orientation.orientation_field``, integrated
    over σ = ``sigma`` px), a second estimate independent of the ETF's smoothing (radius 10 on
    the style: it carries a stroke's direction across the flat ground beside it and across
    stroke ends, where the pixels have no strokes of that direction). Pixels without a defined
    direction (coherence 0) disagree.
    """
    with torch.no_grad():
        vec, coh, _ = orientation_field(gray.float(), None, float(sigma))
    theta = 0.5 * torch.atan2(vec[..., 1], vec[..., 0])
    return (axial_difference(theta, angle) <= math.radians(max_deg)) & (coh > 0)


def build_dictionary(
    style,
    mask=None,
    *,
    tau: float = 5.0,
    etf_radius: int = 10,
    etf_iterations: int = 10,
    extractor: FeatureExtractor,
    dtype: torch.dtype = torch.float16,
    progress: Callable[[int, int], None] | None = None,
    max_bytes: int | None = None,
    stroke_check: float = 0.0,
    rotation_step: int = 1,
) -> StyleDictionary:
    """Build F^S_α from a style image.

    style: (H, W, 3) float32 RGB in [0, 1], numpy or torch. mask: (H, W) bool partial-style
    mask or None (whole image). ``extractor`` gives the device and the downsampling d.
    progress(done, total) is called after each rotation. ``max_bytes``: refuse
    (InputError) before building when :func:`estimate_dictionary_bytes` exceeds it.
    stroke_check: > 0 keeps only the features whose strokes run within that many degrees of
    their set (:func:`stroke_agreement` at the cell centre); 0 keeps all (the paper).
    Departure from the paper (config ``style_stroke_check``, docs/DESIGN.md): the restricted
    search otherwise prefers the features whose strokes are *not* along their set's angle.
    rotation_step: the style is rotated by θ = kτ for every ``rotation_step``-th k (1: all
    180/τ rotations, the paper's); 2 builds in half the time a dictionary half the size, each
    set holding the features of the style's pixels whose own set has its parity (config
    ``style_rotation_step``, docs/DESIGN.md).
    """
    style = _as_tensor(style, torch.float32)
    if style.ndim != 3 or style.shape[-1] != 3:
        raise InputError(f"style image must be (H, W, 3), got {tuple(style.shape)}")
    h, w = style.shape[:2]
    d = extractor.downsample
    n = n_angle_sets(tau)
    if max_bytes is not None:
        est = estimate_dictionary_bytes(h, w, tau, d, dtype, extractor.channels)
        if est > max_bytes:
            raise InputError(f"style dictionary for a {w}×{h} style at τ = {tau}° would take up "
                             f"to {est / 2**20:.0f} MiB > limit {max_bytes / 2**20:.0f} MiB; "
                             "lower style_size or raise tau")
    try:
        device = next(extractor.parameters()).device
    except StopIteration:
        device = torch.device("cpu")
    style = style.to(device)
    valid = torch.ones(h, w, dtype=torch.bool, device=device)
    if mask is not None:
        mask = _as_tensor(mask).to(device).bool()
        if mask.shape != (h, w):
            raise InputError(f"style mask {tuple(mask.shape)} does not match style {(h, w)}")
        if not bool(mask.any()):
            raise InputError("style mask is empty: no style pixels selected")
        valid = valid & mask

    gray = to_gray(style)
    angle, _ = edge_tangent_flow(gray, radius=etf_radius, iterations=etf_iterations)
    angle = torch.as_tensor(angle).to(device)
    sets = angle_sets(angle, tau_deg=tau).long()
    agree = stroke_agreement(gray, angle, stroke_check) if stroke_check > 0 else None

    img = style.permute(2, 0, 1).contiguous()  # (3, H, W)
    fill = img[:, valid].mean(1).view(3, 1, 1)
    # Pass 1 (cheap, no VGG): every rotation's kept cells and sets give the final layout, so
    # pass 2 writes each feature straight into its place: the same order as a stable sort by
    # set of the rotations' features concatenated in k order, without the concatenation or
    # the sort (each a copy of the whole dictionary).
    rots = [_rotation(sets, valid, k, tau, d, agree) for k in range(0, n, rotation_step)]
    counts = torch.zeros(n, dtype=torch.int64, device=device)
    for r in rots:
        counts += torch.bincount(r.sets, minlength=n)
    count = int(counts.sum())
    if count == 0:
        raise InputError("style dictionary is empty: the (masked) style is smaller than the "
                         f"feature grid ({d}×{d} pixels)"
                         + (" or has no strokes that pass style_stroke_check"
                            if agree is not None else ""))
    offsets = torch.zeros(n + 1, dtype=torch.int64, device=device)
    offsets[1:] = torch.cumsum(counts, 0)
    feats = torch.empty(count, extractor.channels, dtype=dtype, device=device)
    filled = offsets[:-1].clone()  # next free row of each set
    total = torch.zeros(extractor.channels, dtype=torch.float64, device=device)
    for rot in rots:
        if rot.sets.numel():
            fs = _kept_features(img, fill, rot, tau, extractor)
            total += fs.sum(0, dtype=torch.float64)
            order = torch.argsort(rot.sets, stable=True)
            s_sorted = rot.sets[order]
            c_k = torch.bincount(rot.sets, minlength=n)
            first = torch.cumsum(c_k, 0) - c_k  # first position of each set in s_sorted
            rank = torch.arange(order.numel(), device=device) - first[s_sorted]
            dest = torch.empty_like(order)
            dest[order] = filled[s_sorted] + rank  # row of each feature in the dictionary
            feats[dest] = fs.to(dtype)
            filled += c_k
            del fs
        if progress is not None:
            progress(rot.k // rotation_step + 1, len(rots))
    all_sets = torch.repeat_interleave(torch.arange(n, device=device), counts)
    mean = (total / count).float()
    return StyleDictionary(feats, all_sets, offsets, mean, extractor.layer_slices, float(tau),
                           principal_axes(feats, mean))  # saved: a load does not redo it


def cache_key(style, mask=None, *, tau: float = 5.0, etf_radius: int = 10,
              etf_iterations: int = 10, downsample: int = 4,
              dtype: torch.dtype = torch.float16, extra: str = "",
              stroke_check: float = 0.0, rotation_step: int = 1) -> str:
    """sha256 hex of the style bytes, mask, every build parameter and the package version.

    ``extra`` names anything else that changes the features (e.g. the backbone's dtype).
    """
    h = hashlib.sha256()
    s = np.ascontiguousarray(_as_tensor(style, torch.float32).cpu().numpy())
    h.update(str(s.shape).encode())
    h.update(s.tobytes())
    if mask is not None:
        m = np.ascontiguousarray(_as_tensor(mask).cpu().numpy().astype(bool))
        h.update(b"mask" + str(m.shape).encode() + np.packbits(m).tobytes())
    params = (f"tau={float(tau)};r={etf_radius};it={etf_iterations};d={downsample};"
              f"dtype={dtype};fmt={FORMAT_VERSION};v={__version__};{extra}")
    if stroke_check > 0:  # (0 keeps the keys of the dictionaries built before the check)
        params += f";stroke_check={float(stroke_check)}/{STROKE_SIGMA}"
    if rotation_step > 1:  # (1 keeps the keys of the dictionaries built before the option)
        params += f";rotation_step={int(rotation_step)}"
    h.update(params.encode())
    return h.hexdigest()


def build_or_load(style, mask=None, *, cache_dir: str | Path, tau: float = 5.0,
                  etf_radius: int = 10, etf_iterations: int = 10,
                  extractor: FeatureExtractor, dtype: torch.dtype = torch.float16,
                  progress: Callable[[int, int], None] | None = None,
                  max_bytes: int | None = None, stroke_check: float = 0.0,
                  rotation_step: int = 1) -> StyleDictionary:
    """Load the cached dictionary for these inputs, or build and save it.

    A corrupt or truncated cache file is rebuilt (and overwritten); several processes asking
    for the same dictionary at once build it once (:func:`sb_mitsuba.cache.load_or_build`).
    """
    bb_dtype = getattr(extractor.backbone, "compute_dtype", "")
    key = cache_key(style, mask, tau=tau, etf_radius=etf_radius, etf_iterations=etf_iterations,
                    downsample=extractor.downsample, dtype=dtype,
                    extra=f"{type(extractor.backbone).__name__}:{bb_dtype}",
                    stroke_check=stroke_check, rotation_step=rotation_step)
    path = Path(cache_dir) / f"style_dict_{key[:32]}.pt"
    try:
        device = next(extractor.parameters()).device
    except StopIteration:
        device = torch.device("cpu")
    return load_or_build(
        path, lambda p: StyleDictionary.load(p, device),
        lambda: build_dictionary(style, mask, tau=tau, etf_radius=etf_radius,
                                 etf_iterations=etf_iterations, extractor=extractor,
                                 dtype=dtype, progress=progress, max_bytes=max_bytes,
                                 stroke_check=stroke_check, rotation_step=rotation_step),
        lambda p, d: d.save(p))
