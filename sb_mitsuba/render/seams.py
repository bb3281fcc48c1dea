"""UV seams: surface edges that have two places in the texture, and a term that ties them.

A mesh unwrapped into several UV islands stores each island border twice: a surface edge shared
by two triangles whose UVs differ at either end (the vertex is split there). Nothing in the
paper's loss makes the two copies agree: the renders do see both sides next to each other, but
a break in colour or strokes along a line is a feature the nearest-neighbour search can still
match, so the result shows the border as a line where the colour changes (issue 11: spot's
back, in a Blender close-up of the GLB, docs/DESIGN.md §7 optim).

:func:`seam_samples` lists points along every seam edge as pairs of UVs (the same surface
point in each island); :func:`seam_loss` is the mean squared RGB difference of the texture
looked up at both, as Mitsuba's bitmap does (``render.sample_texture``). Added to the
optimized loss with weight ``seam_weight`` (config; a departure from the paper), it makes the
two sides of each seam one colour, and so lets the render loss continue strokes across it.

Owns the seam geometry and the seam term; it must not render or step the optimizer.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt

from .. import __version__
from ..cache import CorruptCacheError, load_arrays, load_or_build, save_arrays
from ..scene.charts import chart_texels
from ..scene.mesh import MeshData, surface_points
from .render import sample_texture

#: Gutter texels within this many texels of a seam are written by :func:`continue_across`:
#: the texels a bilinear lookup on the border and the first mip level there read.
GUTTER_BAND = 2
#: Bumped when :func:`gutter_map`'s result changes for the same mesh and shape (cache key).
GUTTER_FORMAT = 1


def seam_edges(mesh: MeshData, decimals: int = 6) -> tuple[np.ndarray, ...]:
    """The seam edges of ``mesh``: ``(uv_a, uv_b, in_a, in_b)``. ``uv_a``, ``uv_b`` are
    ``(E, 2, 2)`` float64, the two UV copies of each surface edge whose triangles disagree on
    its UVs, endpoints in the same surface order (``uv_a[e, k]`` and ``uv_b[e, k]`` are the
    same surface vertex); ``in_a``, ``in_b`` ``(E, 2)`` the UV of the third corner of the
    edge's triangle on each side (where that island lies).

    Surface vertices are matched by position rounded to ``decimals``; an edge with more than
    two triangles (non-manifold) is skipped, as is a boundary edge (one triangle).
    """
    point = surface_points(mesh.vertices, decimals)
    uv = np.asarray(mesh.uvs, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    a = f.reshape(-1)  # corner k of face i, the next corner and the third: the face's edges
    b = np.roll(f, -1, axis=1).reshape(-1)
    c = np.roll(f, -2, axis=1).reshape(-1)
    pa, pb = point[a], point[b]
    flip = pa > pb  # orient every edge from its lower surface point to its higher
    lo, hi = np.where(flip, b, a), np.where(flip, a, b)
    key = np.minimum(pa, pb) * (int(point.max()) + 1) + np.maximum(pa, pb)
    order = np.argsort(key, kind="stable")
    key, lo, hi, c = key[order], lo[order], hi[order], c[order]
    first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    count = np.diff(np.r_[first, len(key)])
    i = first[count == 2]
    j = i + 1
    ua = np.stack([uv[lo[i]], uv[hi[i]]], axis=1)
    ub = np.stack([uv[lo[j]], uv[hi[j]]], axis=1)
    differ = np.abs(ua - ub).max(axis=(1, 2)) > 1e-7
    return ua[differ], ub[differ], uv[c[i]][differ], uv[c[j]][differ]


def _inset(p: np.ndarray, e0: np.ndarray, e1: np.ndarray, inner: np.ndarray, scale: np.ndarray,
           texels: float) -> np.ndarray:
    """Points ``p`` on the UV edges e0–e1 moved ``texels`` texels (on a texture of ``scale``
    = (W, H)) perpendicular to the edge, towards the triangle's third corner ``inner``."""
    if texels <= 0:
        return p
    d = (e1 - e0) * scale
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    side = np.sign(np.sum(n * (inner - e0) * scale, axis=1, keepdims=True))
    return p + side * n * texels / scale


def seam_samples(mesh: MeshData, shape: tuple[int, int], per_texel: float = 2.0,
                 inset: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Points along every seam edge, ``(uv_a, uv_b)`` each ``(K, 2)`` float32 in Mitsuba's UV
    convention (v down the image): ``per_texel`` points per texel of the longer of the edge's
    two copies on a texture of ``shape`` (H, W), at the centres of equal segments (so no
    point is a corner, where a third island may meet), each moved ``inset`` texels into its
    own island: a lookup exactly on the border reads the gutter's texels half the time, which
    the export overwrites (``export.pad_texture``), so the term ties the islands' own texels.
    """
    ua, ub, ia, ib = seam_edges(mesh)
    if len(ua) == 0:
        return np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32)
    scale = np.array([shape[1], shape[0]], np.float64)
    length = np.maximum(np.linalg.norm((ua[:, 1] - ua[:, 0]) * scale, axis=1),
                        np.linalg.norm((ub[:, 1] - ub[:, 0]) * scale, axis=1))
    n = np.maximum(1, np.ceil(length * per_texel)).astype(np.int64)
    edge = np.repeat(np.arange(len(ua)), n)
    start = np.repeat(np.cumsum(n) - n, n)
    t = ((np.arange(int(n.sum())) - start + 0.5) / n[edge])[:, None]
    out = []
    for u, inner in ((ua, ia), (ub, ib)):
        e0, e1 = u[edge, 0], u[edge, 1]
        out.append(_inset(e0 + t * (e1 - e0), e0, e1, inner[edge], scale, inset)
                   .astype(np.float32))
    return out[0], out[1]


def seam_loss(texture: torch.Tensor, uv_a: torch.Tensor, uv_b: torch.Tensor, *,
              filter_type: str = "bilinear", wrap_mode: str = "repeat") -> torch.Tensor:
    """Mean over the K seam points of ‖T(uv_a) − T(uv_b)‖² (RGB summed): 0 when both sides
    agree; for a (H, W, 3) texture in [0, 1] at most 3. Differentiable w.r.t. ``texture``."""
    if len(uv_a) == 0:
        return texture.sum() * 0
    kw = {"filter_type": filter_type, "wrap_mode": wrap_mode}
    d = (sample_texture(texture, uv_a.to(texture.device), **kw)
         - sample_texture(texture, uv_b.to(texture.device), **kw))
    return d.square().sum(-1).mean()


def seam_difference(texture: np.ndarray, mesh: MeshData, inset: float = 1.0, **kw) -> float:
    """RMS RGB difference across the seams of ``texture`` (H, W, 3) in [0, 1]: √ of
    :func:`seam_loss` at 2 points per texel, ``inset`` texels into each island (0 = the two
    sides agree everywhere; on the border itself with ``inset = 0``)."""
    ua, ub = seam_samples(mesh, texture.shape[:2], inset=inset)
    t = torch.from_numpy(np.asarray(texture, np.float32)[..., :3])
    return math.sqrt(float(seam_loss(t, torch.from_numpy(ua), torch.from_numpy(ub), **kw)))


@dataclass(frozen=True)
class GutterMap:
    """Where :func:`continue_across` writes and what it reads: gutter texels ``rows``,
    ``cols`` (int64, (N,)) and, for each, the UV it takes its colour from (``uv``, (N, 2)
    float32, Mitsuba's convention), for a texture of ``shape`` (H, W). Depends only on the
    mesh's UVs and the shape, so one map serves every texture of a run."""

    shape: tuple[int, int]
    rows: np.ndarray
    cols: np.ndarray
    uv: np.ndarray


def gutter_map(mesh: MeshData, shape: tuple[int, int], band: float = GUTTER_BAND, *,
               cache_dir: str | Path | None = None) -> GutterMap:
    """The gutter texels beyond every seam copy and the UVs across the seam they continue
    (:func:`build_gutter_map`), loaded from ``cache_dir`` when it holds the map of this mesh
    and shape: it depends on nothing else, and a 1024² texture's takes seconds to build."""
    path = None
    if cache_dir is not None:
        h = hashlib.sha256(mesh.content_hash())
        h.update(f"{int(shape[0])}x{int(shape[1])}/{float(band)!r}/{GUTTER_FORMAT}/"
                 f"{__version__}".encode())
        path = Path(cache_dir) / f"gutter-{h.hexdigest()[:24]}.npz"

    def load(p: Path) -> GutterMap:
        z = load_arrays(p)
        try:
            return GutterMap((int(shape[0]), int(shape[1])), z["rows"], z["cols"], z["uv"])
        except KeyError as e:
            raise CorruptCacheError(f"corrupt gutter cache {p}: no {e}") from None

    def save(p: Path, g: GutterMap) -> None:
        save_arrays(p, compressed=True, rows=g.rows, cols=g.cols, uv=g.uv)

    return load_or_build(path, load, lambda: build_gutter_map(mesh, shape, band), save)


def build_gutter_map(mesh: MeshData, shape: tuple[int, int],
                     band: float = GUTTER_BAND) -> GutterMap:
    """The gutter texels beyond every seam copy and the UVs across the seam they continue.

    A gutter texel (centre outside every UV triangle) within ``band`` texels of a seam edge's
    copy, on the side away from its island, maps to the same surface continued across the
    seam: the point on the edge's other copy at the same fraction along it, moved as far into
    the other island (in that copy's texels) as the texel is beyond this one. Texels near a
    seam end, where a third island may meet, take the nearest copy's continuation
    (approximate).
    """
    h, w = int(shape[0]), int(shape[1])
    empty = GutterMap((h, w), np.zeros(0, np.int64), np.zeros(0, np.int64),
                      np.zeros((0, 2), np.float32))
    ua, ub, ia, ib = seam_edges(mesh)
    if len(ua) == 0:
        return empty
    scale = np.array([w, h], np.float64)
    inside = chart_texels(mesh, (h, w))
    # chart_texels rasterises in the OBJ convention (v up, row 0 at v = 1): the same texels.
    cand = ~inside & (distance_transform_edt(~inside) <= band + 0.5)
    rows, cols = np.nonzero(cand)
    if len(rows) == 0:
        return empty
    p = np.stack([cols + 0.5, rows + 0.5], axis=1).astype(np.float64)  # texel units, x right
    # Every seam edge twice: its copy whose gutter is filled, and the copy it is filled from.
    e0 = np.concatenate([ua[:, 0], ub[:, 0]]) * scale
    e1 = np.concatenate([ua[:, 1], ub[:, 1]]) * scale
    inner = np.concatenate([ia, ib]) * scale
    f0 = np.concatenate([ub[:, 0], ua[:, 0]]) * scale
    f1 = np.concatenate([ub[:, 1], ua[:, 1]]) * scale
    f_inner = np.concatenate([ib, ia]) * scale
    d = e1 - e0
    g = f1 - f0
    len_d = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
    len_g = np.maximum(np.linalg.norm(g, axis=1), 1e-12)
    side_in = np.sign(d[:, 0] * (inner - e0)[:, 1] - d[:, 1] * (inner - e0)[:, 0])
    n_g = np.stack([-g[:, 1], g[:, 0]], axis=1) / len_g[:, None]
    n_g *= np.sign(np.sum(n_g * (f_inner - f0), axis=1))[:, None]  # towards the other island
    best = np.full(len(p), np.inf)
    target = np.full((len(p), 2), np.nan)
    for start in range(0, len(p), 2048):
        q = p[start:start + 2048, None, :] - e0[None]  # (n, 2E, 2)
        t = np.clip(np.sum(q * d[None], axis=2) / len_d[None] ** 2, 0.0, 1.0)
        off = q - t[..., None] * d[None]
        dist = np.linalg.norm(off, axis=2)
        cross = d[None, :, 0] * q[..., 1] - d[None, :, 1] * q[..., 0]
        outer = np.sign(cross) != side_in[None]
        dist = np.where(outer & (dist <= band + 0.5), dist, np.inf)
        k = np.argmin(dist, axis=1)
        i = np.arange(len(k))
        dk, tk = dist[i, k], t[i, k]
        ok = np.isfinite(dk)
        # as far into the other copy, in its texels (0 where no seam is in reach: those rows
        # are dropped below, and inf × 0 would only warn)
        depth = np.where(ok, dk, 0.0) * len_g[k] / len_d[k]
        tgt = f0[k] + tk[:, None] * g[k] + depth[:, None] * n_g[k]
        best[start:start + 2048] = dk
        target[start:start + 2048] = np.where(ok[:, None], tgt, np.nan)
    ok = np.isfinite(best)
    return GutterMap((h, w), rows[ok].astype(np.int64), cols[ok].astype(np.int64),
                     (target[ok] / scale).astype(np.float32))


def continue_across(texture: np.ndarray, mesh: MeshData | None = None,
                    band: float = GUTTER_BAND, *, gutter: GutterMap | None = None,
                    filter_type: str = "bilinear", wrap_mode: str = "repeat") -> np.ndarray:
    """The texture with the gutter beyond every seam copy holding the other island's colours.

    Each texel of the ``gutter`` map (:func:`gutter_map` of ``mesh`` at the texture's shape
    when not given) gets the texture looked up at its UV across the seam, as the scene's
    bitmap does (``filter_type``, ``wrap_mode``). So a lookup exactly on a border, which reads
    that gutter half the time, sees the surface on the other side instead of a copy of its own
    island's last texels (issue 11: the faint one-texel line left at spot's back seam). The
    export pads the gutter first (``export.pad_texture``); this only overwrites texels next to
    seams.

    texture: (H, W, C) float32, UVs of ``mesh`` in Mitsuba's convention (v down). Returns a
    float32 copy; texels inside the islands are unchanged.
    """
    tex = np.asarray(texture, np.float32)
    h, w = tex.shape[:2]
    if gutter is None:
        if mesh is None:
            raise ValueError("continue_across needs the mesh or its gutter map")
        gutter = gutter_map(mesh, (h, w), band)
    elif gutter.shape != (h, w):
        raise ValueError(f"gutter map for a {gutter.shape[1]}x{gutter.shape[0]} texture, "
                         f"expected {w}x{h}")
    out = tex.copy()
    if len(gutter.rows):
        src = torch.from_numpy(np.ascontiguousarray(tex.reshape(h, w, -1)))
        vals = sample_texture(src, torch.from_numpy(gutter.uv), filter_type=filter_type,
                              wrap_mode=wrap_mode).numpy()
        out.reshape(h, w, -1)[gutter.rows, gutter.cols] = vals
    return out


#: How far into each island the seam term ties the two sides, in texels of the scale: a band
#: two texels wide, the texels a bilinear lookup near the border reads (docs/DESIGN.md §7 optim).
SEAM_INSETS = (0.5, 1.5)


def seam_points(mesh, tex_shape: tuple[int, int], weight: float) -> tuple | None:
    """The seam term's points at this scale (``ScaleData.seams``), or None when it is off."""
    if weight <= 0:
        return None
    pairs = [seam_samples(mesh, tex_shape, inset=i) for i in SEAM_INSETS]
    ua, ub = np.concatenate([a for a, _ in pairs]), np.concatenate([b for _, b in pairs])
    return (torch.from_numpy(ua), torch.from_numpy(ub)) if len(ua) else None
