"""Synthetic inputs with known answers: a flat UV plane, analytic guides, oriented styles.

Used by the direction and texel-noise tests, ``benchmarks/plane.py`` and ``init = "random"``.
Everything here is pure numpy and deterministic (seeded).

Angle convention (the project's image frame, as ``etf.edge_tangent_flow`` and
``metrics.orientation_field`` use it): x = texture columns to the right, y = rows *down*,
angles from +x towards +y, axial in [0, π). On the plane built by :func:`plane_scene` the
texture is seen unmirrored from +z with +y up, so a guide angle ``a`` appears on that screen as
the angle ``a`` measured clockwise from the right.
"""

from __future__ import annotations

import math

import numpy as np

from .scene import MeshData, SceneInput


def plane_mesh(n: int = 8, half: float = 1.0) -> MeshData:
    """A square ``[−half, half]²`` in the z = 0 plane, ``n × n`` quads split into triangles.

    UVs are the xy position (u = (x + half)/2half, v = (half − y)/2half: v runs down the texture
    image, Mitsuba's convention), normals +z.
    """
    t = np.linspace(0.0, 1.0, n + 1)
    u, v = np.meshgrid(t, t)  # (n+1, n+1): row = v index, col = u index
    x = (u * 2 - 1) * half
    y = (1 - v * 2) * half
    verts = np.stack([x, y, np.zeros_like(x)], -1).reshape(-1, 3).astype(np.float32)
    uvs = np.stack([u, v], -1).reshape(-1, 2).astype(np.float32)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    # Counter-clockwise seen from +z (y up): a (top-left), c (below), d, then a, d, b.
    faces = np.concatenate([np.stack([a, c, d], -1).reshape(-1, 3),
                            np.stack([a, d, b], -1).reshape(-1, 3)]).astype(np.int32)
    normals = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (len(verts), 1))
    return MeshData(verts, faces, uvs, normals)


def _texel_xy(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre coordinates (x = column + 0.5, y = row + 0.5), each (size, size) float64."""
    c = np.arange(size, dtype=np.float64) + 0.5
    return np.meshgrid(c, c)


def sine_stripes(size: int, theta: float, period: float = 6.0) -> np.ndarray:
    """``(size, size, 3)`` float32 grey sinusoidal stripes in [0, 1] running at ``theta``
    radians (image frame), ``period`` pixels apart; pixel (row, col) at (y, x) = (row, col)."""
    y, x = np.mgrid[0:size, 0:size].astype(np.float64)
    phase = (-x * math.sin(theta) + y * math.cos(theta)) * 2 * math.pi / period
    g = (0.5 + 0.5 * np.sin(phase)).astype(np.float32)
    return np.repeat(g[..., None], 3, axis=-1)


def line_guide(size: int, angle_deg: float, period: float = 24.0,
               width: float = 2.0) -> np.ndarray:
    """``(size, size)`` float32 guide: dark (0) parallel lines on white (1).

    The lines run at ``angle_deg`` (image frame, see the module docstring), ``period`` texels
    apart, ``width`` texels wide, with a half-texel antialiased edge.
    """
    x, y = _texel_xy(size)
    a = math.radians(angle_deg)
    # signed distance along the lines' normal (−sin a, cos a)
    s = -x * math.sin(a) + y * math.cos(a) - size / 2
    d = np.abs(((s + period / 2) % period) - period / 2)
    return np.clip(d - width / 2 + 0.5, 0, 1).astype(np.float32)


def circle_guide(size: int, period: float = 24.0, width: float = 2.0) -> np.ndarray:
    """``(size, size)`` float32 guide: dark concentric circles about the centre on white."""
    x, y = _texel_xy(size)
    r = np.hypot(x - size / 2, y - size / 2)
    d = np.abs(((r + period / 2) % period) - period / 2)
    return np.clip(d - width / 2 + 0.5, 0, 1).astype(np.float32)


def circle_angles(size: int) -> np.ndarray:
    """``(size, size)`` float32 analytic tangent angle of :func:`circle_guide`, in [0, π)."""
    x, y = _texel_xy(size)
    return np.mod(np.arctan2(y - size / 2, x - size / 2) + math.pi / 2, math.pi).astype(
        np.float32)


def stroke_style(size: tuple[int, int] = (256, 256), angle_deg: float = 0.0, *,
                 length: float = 28.0, width: float = 3.0, n_strokes: int | None = None,
                 seed: int = 0) -> np.ndarray:
    """``(H, W, 3)`` float32 in [0, 1]: a strongly oriented synthetic "painting".

    Many short brush strokes (elongated Gaussians ``length`` × ``width`` px, random colours from
    a small palette, alpha-composited in random order) all running at ``angle_deg`` (image
    frame) over a mid-tone ground. The structure tensor of the result points along the strokes.
    """
    h, w = size
    g = np.random.default_rng(seed)
    palette = np.array([[0.10, 0.15, 0.45], [0.95, 0.80, 0.20], [0.85, 0.25, 0.15],
                        [0.15, 0.55, 0.35], [0.92, 0.92, 0.85], [0.05, 0.05, 0.08]], np.float32)
    img = np.empty((h, w, 3), np.float32)
    img[:] = [0.45, 0.45, 0.5]
    n = n_strokes if n_strokes is not None else int(3.0 * h * w / (length * width))
    a = math.radians(angle_deg)
    ca, sa = math.cos(a), math.sin(a)
    r = int(math.ceil(length))
    oy, ox = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float32)
    along = ox * ca + oy * sa
    across = -ox * sa + oy * ca
    for _ in range(n):
        cy, cx = g.uniform(-r, h + r), g.uniform(-r, w + r)
        col = palette[g.integers(len(palette))] * g.uniform(0.8, 1.1)
        L = length * g.uniform(0.6, 1.2)
        alpha = np.exp(-0.5 * ((along / (L / 2)) ** 4 + (across / (width / 2)) ** 2))
        y0, x0 = int(round(cy)) - r, int(round(cx)) - r
        ys0, xs0 = max(0, y0), max(0, x0)
        ys1, xs1 = min(h, y0 + 2 * r + 1), min(w, x0 + 2 * r + 1)
        if ys1 <= ys0 or xs1 <= xs0:
            continue
        al = alpha[ys0 - y0: ys1 - y0, xs0 - x0: xs1 - x0, None] * 0.9
        img[ys0:ys1, xs0:xs1] = img[ys0:ys1, xs0:xs1] * (1 - al) + al * np.clip(col, 0, 1)
    return np.clip(img, 0, 1)


def plane_scene(guide: np.ndarray, texture: np.ndarray | None = None, *,
                n: int = 8) -> SceneInput:
    """A :class:`SceneInput` of the UV plane with ``guide`` (S, S) and a content texture.

    ``texture`` defaults to smooth colour blobs (seeded noise blurred by σ = S/16: no texel-scale
    detail, so colour matching cannot turn it into texel noise), at the guide's size.
    """
    from scipy.ndimage import gaussian_filter

    s = guide.shape[0]
    if texture is None:
        g = np.random.default_rng(1)
        noise = gaussian_filter(g.standard_normal((s, s, 3)), (s / 16, s / 16, 0), mode="wrap")
        texture = np.clip(0.5 + 0.25 * noise / max(float(noise.std()), 1e-9), 0, 1)
    return SceneInput(plane_mesh(n), np.asarray(texture, np.float32),
                      np.asarray(guide, np.float32))


def random_texture(shape: tuple[int, int], seed: int) -> np.ndarray:
    """(H, W, 3) float32 uniform noise in [0, 1] (the paper's "random initial texture"
    ablation, ``Config.init = "random"``)."""
    g = np.random.default_rng(seed)
    return g.random((*shape, 3), dtype=np.float32)
