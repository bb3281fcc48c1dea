"""Viewpoints on a Fibonacci sphere around the object (paper §3.3, "Implementation Details").

Owns camera sets (training, held-out, turntable); it must not render or load scenes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Bounding-box aspect above which the paper renders at 1024² instead of 512².
ELONGATED_RATIO = 2.0
#: Azimuth offset of the held-out Fibonacci set: half the golden angle, so its spiral interleaves
#: with any training spiral instead of repeating it.
HELDOUT_AZIMUTH = 0.5 * math.pi * (3.0 - math.sqrt(5.0))


def fibonacci_sphere(n: int) -> np.ndarray:
    """``(n, 3)`` float64 unit vectors spread uniformly on the sphere (golden-angle spiral).

    Point ``i`` has height ``z = 1 - (2 i + 1) / n`` and azimuth ``i · π (3 − √5)``.
    """
    if n < 1:
        raise ValueError(f"need at least one view, got n={n}")
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, 1.0))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    # y is "up" in our scenes: put the spiral's pole on the y axis.
    return np.stack([r * np.cos(phi), z, r * np.sin(phi)], axis=1)


def is_elongated(vertices: np.ndarray) -> bool:
    """True when the bounding box's longest/shortest side ratio exceeds 2 (paper: 1024² render)."""
    ext = np.ptp(np.asarray(vertices, dtype=np.float64), axis=0)
    return bool(ext.max() > ELONGATED_RATIO * max(ext.min(), 1e-12))


@dataclass(frozen=True)
class Views:
    """Perspective cameras looking at ``center`` from ``origins``.

    Attributes:
        origins: ``(V, 3)`` float64 camera positions.
        ups: ``(V, 3)`` float64 up vectors (never parallel to the view direction).
        center: ``(3,)`` look-at target, the bounding sphere's centre.
        fov: horizontal = vertical field of view in degrees.
        resolution: square render size in pixels.
    """

    origins: np.ndarray
    ups: np.ndarray
    center: np.ndarray
    fov: float
    resolution: int

    def __len__(self) -> int:
        return len(self.origins)

    def subset(self, idx: np.ndarray | list[int]) -> Views:
        idx = np.asarray(idx)
        return Views(self.origins[idx], self.ups[idx], self.center, self.fov, self.resolution)

    def with_resolution(self, resolution: int) -> Views:
        return Views(self.origins, self.ups, self.center, self.fov, int(resolution))

    def key(self) -> bytes:
        """Bytes that identify these views (for cache keys)."""
        meta = np.array([self.fov, self.resolution], dtype=np.float64)
        return b"".join(np.ascontiguousarray(a, np.float64).tobytes()
                        for a in (self.origins, self.ups, self.center, meta))


def bounding_sphere(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre (bounding-box centre) and radius enclosing all ``(N, 3)`` vertices."""
    v = np.asarray(vertices, dtype=np.float64)
    center = 0.5 * (v.min(0) + v.max(0))
    radius = float(np.linalg.norm(v - center, axis=1).max())
    return center, max(radius, 1e-9)


def make_views(vertices: np.ndarray, n: int = 250, resolution: int = 0,
               distance: float = 2.5, margin: float = 1.02) -> Views:
    """``n`` cameras on a Fibonacci sphere around the mesh, all looking at its centre.

    Args:
        vertices: ``(N, 3)`` mesh vertex positions.
        n: number of views (paper: 250).
        resolution: render size; 0 picks the paper's 512², or 1024² for elongated objects.
        distance: camera distance in bounding-sphere radii.
        margin: the field of view is fitted so the bounding sphere (times ``margin``) just
            fills the frame from every direction.
    """
    center, radius = bounding_sphere(vertices)
    if resolution <= 0:
        resolution = 1024 if is_elongated(vertices) else 512
    dirs = fibonacci_sphere(n)
    origins = center + dirs * (distance * radius)
    ups = np.tile(np.array([0.0, 1.0, 0.0]), (n, 1))
    polar = np.abs(dirs[:, 1]) > 0.99
    ups[polar] = np.array([0.0, 0.0, 1.0])
    fov = float(2.0 * np.degrees(np.arcsin(min(margin / distance, 0.999))))
    return Views(origins, ups, center, fov, int(resolution))


def heldout_views(vertices: np.ndarray, n: int, resolution: int) -> Views:
    """``n`` Fibonacci views rotated by :data:`HELDOUT_AZIMUTH` about the vertical (y) axis.

    The rotation makes them differ from the training views of any ``n_views`` (which are an
    unrotated Fibonacci set), including ``n_views == n``.
    """
    v = make_views(vertices, n, resolution)
    c, s = math.cos(HELDOUT_AZIMUTH), math.sin(HELDOUT_AZIMUTH)
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
    origins = v.center + (v.origins - v.center) @ rot.T
    return Views(origins, v.ups @ rot.T, v.center, v.fov, v.resolution)


def turntable_views(vertices: np.ndarray, n: int = 4, size: int = 384,
                    elevation: float = 20.0) -> Views:
    """``n`` views of ``vertices`` (V, 3) around the vertical axis at ``elevation`` degrees,
    for previews."""
    center, radius = bounding_sphere(vertices)
    dist = 2.5 * radius
    az = np.radians(np.arange(n) * 360.0 / n + 30.0)
    el = np.radians(elevation)
    dirs = np.stack([np.cos(el) * np.sin(az), np.full(n, np.sin(el)), np.cos(el) * np.cos(az)], 1)
    fov = float(2 * np.degrees(np.arcsin(1.02 / 2.5)))
    return Views(center + dist * dirs, np.tile([0.0, 1.0, 0.0], (n, 1)), center, fov, size)
