"""UV charts in texture space: which texels lie inside the mesh's UV triangles, and the
surface point under each.

Pure numpy on a trimesh with per-vertex UVs; used by the guidance generator, the seams, the
step blurs and the texture metrics. Owns UV rasterisation; it must not render.
"""

from __future__ import annotations

import hashlib

import numpy as np

from .imageio import resize_image

__all__ = ["chart_texels", "texel_surface_points"]

_RASTER_CHUNK = 1 << 22  # candidate (triangle, texel) pairs per chunk


def texel_surface_points(mesh, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Surface point under every texel centre of a size × size texture.

    mesh: trimesh.Trimesh with per-vertex UVs ``mesh.visual.uv`` (OBJ convention, v up).
    Texel (i, j) has its centre at uv = ((j + 0.5)/S, 1 − (i + 0.5)/S): row 0 is v = 1, as OBJ
    texture images are stored. Triangles are rasterised in UV space (texel centres inside or on the
    edge of a triangle) and 3D positions interpolated barycentrically; where UV islands overlap the
    later triangle wins.
    Returns (points (S, S, 3) float32, 0 outside islands; mask (S, S) bool texels inside an island).
    """
    uv = getattr(mesh.visual, "uv", None)
    if uv is None or len(uv) != len(mesh.vertices):
        raise ValueError("mesh needs one UV per vertex (load OBJ with process=False)")
    s = int(size)
    verts = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    uv = np.asarray(uv, np.float64)
    points = np.zeros((s, s, 3), np.float32)
    mask = np.zeros((s, s), bool)
    for f, ii, jj, bary in _rasterize(uv[:, 0], 1.0 - uv[:, 1], faces, s):
        points[ii, jj] = np.einsum("nk,nkc->nc", bary, verts[faces[f]])
        mask[ii, jj] = True
    return points, mask


def _rasterize(u: np.ndarray, v_down: np.ndarray, faces: np.ndarray, s: int, *,
               bary: bool = True):
    """The texel centres of an s × s texture inside (or on the edge of) each UV triangle, in
    chunks: ``(face, row, col, barycentrics (n, 3) or None)``. ``u``, ``v_down``: per-vertex
    texture coordinates with ``v`` running down the image (row = v·s)."""
    # Continuous texel coordinates: texel (i, j) centre sits at (x, y) = (j, i).
    xy = np.stack([u * s - 0.5, v_down * s - 0.5], axis=1)
    tri = xy[faces]  # (F, 3, 2)
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    lo = np.clip(np.ceil(tri.min(axis=1)), 0, s - 1).astype(np.int64)
    hi = np.clip(np.floor(tri.max(axis=1)), 0, s - 1).astype(np.int64)
    inside_img = (tri.max(axis=1) >= 0).all(1) & (tri.min(axis=1) <= s - 1).all(1)
    wh = np.maximum(hi - lo + 1, 0)
    counts = np.where((np.abs(det) > 1e-12) & inside_img, wh[:, 0] * wh[:, 1], 0)
    order = np.flatnonzero(counts)
    csum = np.cumsum(counts[order])
    start = 0
    while start < len(order):
        base = csum[start - 1] if start else 0
        stop = max(start + 1, int(np.searchsorted(csum, base + _RASTER_CHUNK, side="right")))
        fids = order[start:stop]
        cnt = counts[fids]
        fid = np.repeat(fids, cnt)
        k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        w = wh[fid, 0]
        jj = lo[fid, 0] + k % w
        ii = lo[fid, 1] + k // w
        px, py = jj - a[fid, 0], ii - a[fid, 1]
        d = det[fid]
        l1 = (px * e2[fid, 1] - py * e2[fid, 0]) / d
        l2 = (e1[fid, 0] * py - e1[fid, 1] * px) / d
        l0 = 1.0 - l1 - l2
        eps = -1e-9
        ok = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
        yield (fid[ok], ii[ok], jj[ok],
               np.stack([l0[ok], l1[ok], l2[ok]], axis=1) if bary else None)
        start = stop


#: :func:`chart_texels` of the meshes seen in this process, by (content hash, shape): a run
#: asks for the same mask several times (region, step mask, gutter, metrics), 0.5 s each at
#: 1024². Small: a few recent entries.
_CHARTS: dict[tuple[bytes, tuple[int, int]], np.ndarray] = {}
_CHARTS_KEPT = 8


def chart_texels(mesh, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the texels of a texture of ``shape`` whose centres lie in one of the
    mesh's UV triangles (:func:`texel_surface_points`). ``mesh``: a
    :class:`sb_mitsuba.scene.mesh.MeshData` (or anything with ``to_trimesh()``). Square textures
    are rasterised directly; others at their long side and resampled (nearest). A new array
    each call (the masks of a :class:`~sb_mitsuba.scene.mesh.MeshData` are remembered)."""
    h, w = int(shape[0]), int(shape[1])
    key = None
    if hasattr(mesh, "content_hash"):
        key = (hashlib.sha256(mesh.content_hash()).digest(), (h, w))
        if key in _CHARTS:
            return _CHARTS[key].copy()
    s = max(h, w)
    m = np.zeros((s, s), bool)
    if hasattr(mesh, "uvs"):  # MeshData: v already runs down the image, no trimesh needed
        uv = np.asarray(mesh.uvs, np.float64)
        v_down = 1.0 - (1.0 - uv[:, 1])  # as through to_trimesh's v: the same texels, bit for bit
        for _, ii, jj, _ in _rasterize(uv[:, 0], v_down, np.asarray(mesh.faces, np.int64), s,
                                       bary=False):
            m[ii, jj] = True
    else:
        _, m = texel_surface_points(mesh.to_trimesh(), s)
    m = resize_image(m, (h, w), nearest=True) if (h, w) != (s, s) else m
    if key is not None:
        while len(_CHARTS) >= _CHARTS_KEPT:
            _CHARTS.pop(next(iter(_CHARTS)))
        _CHARTS[key] = m.copy()
    return m
