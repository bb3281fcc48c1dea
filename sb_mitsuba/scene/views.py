"""Viewpoints on a Fibonacci sphere around the object (paper §3.3, "Implementation Details").

Owns camera sets (training, held-out, turntable); it must not render or load scenes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Bounding-box aspect above which the paper renders at 1024² instead of 512².
ELONGATED_RATIO = 2.0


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


# ------------------------------------------------------------------------------------------
# Held-out views for evaluation: share nothing with the training cameras
# ------------------------------------------------------------------------------------------

#: Training cameras' distance in bounding-sphere radii (:func:`make_views`' default).
TRAIN_DISTANCE = 2.5
#: Held-out groups: (name, distance in radii, magnification of the centre plane or None = the
#: field of view fitted to the bounding sphere as in training). See :func:`heldout_view_groups`.
HELDOUT_GROUPS = (("far", 4.0, None), ("wide", 1.6, None), ("close-up 2x", 1.8, 2.0),
                  ("close-up 3x", 1.8, 3.0), ("close-up 4x", 1.8, 4.0))
#: The extra group that shows the texture at its own resolution (one texel per rendered pixel),
#: and the group whose cameras' directions, rolls and distance it repeats.
TEXEL_GROUP, TEXEL_GROUP_REPEATS = "texel 1:1", "close-up 4x"
#: Roll of the held-out up vectors about the view axis, cycled (degrees; training: 0).
HELDOUT_ROLLS = (17.0, -23.0, 31.0, -13.0)


@dataclass(frozen=True)
class ViewGroup:
    """Cameras sharing a distance and a field of view, with what they share with training.

    Attributes:
        name: e.g. ``"far"``, ``"close-up 3x"``.
        views: the cameras (:class:`Views`; one ``fov`` per group).
        distance: camera distance in bounding-sphere radii.
        magnification: scale of the plane through the look-at point (perpendicular to the view
            axis) in pixels, relative to a training camera: ``(D_t tan(φ_t/2)) / (D tan(φ/2))``
            (``D`` distances, ``φ`` fields of view) at the same resolution.
        roll_deg: ``(V,)`` roll of each up vector away from the training convention (y up).
        nearest_train_deg: ``(V,)`` angle between each camera's direction from the centre and
            the nearest training camera's.
        repeats: the name of the group whose directions this one repeats (:data:`TEXEL_GROUP`:
            :data:`TEXEL_GROUP_REPEATS`), so its cameras are no new held-out directions; None
            for the groups of :data:`HELDOUT_GROUPS`.
    """

    name: str
    views: Views
    distance: float
    magnification: float
    roll_deg: np.ndarray
    nearest_train_deg: np.ndarray
    repeats: str | None = None

    def __len__(self) -> int:
        return len(self.views)


def view_directions(views: Views) -> np.ndarray:
    """``(V, 3)`` float64 unit vectors from ``views.center`` to each camera."""
    d = np.asarray(views.origins, np.float64) - views.center
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def nearest_angle_deg(dirs: np.ndarray, others: np.ndarray) -> np.ndarray:
    """``(A,)`` degrees from each unit vector of ``dirs (A, 3)`` to the nearest of ``others``."""
    cos = np.clip(np.asarray(dirs) @ np.asarray(others).T, -1.0, 1.0)
    return np.degrees(np.arccos(cos.max(axis=1)))


def gap_directions(train_dirs: np.ndarray, n: int, candidates: int = 4096) -> np.ndarray:
    """``n`` unit vectors ``(n, 3)`` in the gaps between the training directions.

    Farthest-point selection from a dense (rotated) Fibonacci set: each pick maximizes its
    angle to the nearest training direction *and* to the nearest earlier pick, so the picks
    sit in the largest holes of the training set first and spread over the sphere.
    """
    c = fibonacci_sphere(candidates)
    a = 0.5 * np.pi * (3.0 - np.sqrt(5.0))  # rotate: no candidate repeats a training point
    rot = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    c = c @ rot.T
    score = nearest_angle_deg(c, train_dirs)
    picks = []
    for _ in range(n):
        i = int(np.argmax(score))
        picks.append(c[i])
        score = np.minimum(score, np.degrees(np.arccos(np.clip(c @ c[i], -1.0, 1.0))))
    return np.stack(picks)


def _rolled_ups(dirs: np.ndarray, roll_deg: np.ndarray) -> np.ndarray:
    """Up vectors: world y (z near the poles) made perpendicular to the view axis, then
    rotated by ``roll_deg`` about it."""
    fwd = -dirs
    up0 = np.tile(np.array([0.0, 1.0, 0.0]), (len(dirs), 1))
    up0[np.abs(dirs[:, 1]) > 0.99] = np.array([0.0, 0.0, 1.0])
    up0 = up0 - (up0 * fwd).sum(1, keepdims=True) * fwd
    up0 /= np.linalg.norm(up0, axis=1, keepdims=True)
    side = np.cross(fwd, up0)
    r = np.radians(roll_deg)[:, None]
    return np.cos(r) * up0 + np.sin(r) * side


def heldout_view_groups(vertices: np.ndarray, train: Views, n: int = 16,
                        resolution: int | None = None,
                        texel_magnification: float | None = None) -> list[ViewGroup]:
    """Evaluation cameras that share no camera with ``train`` (see :data:`HELDOUT_GROUPS`).

    ``n`` directions in the gaps of the training directions (:func:`gap_directions`), dealt
    round-robin to the groups: *far* (4 radii, field of view fitted to the bounding sphere,
    so the object fills the frame with flatter perspective), *wide* (1.6 radii, fitted: a
    wide angle of ~79°), and close-ups at 1.8 radii with 2×, 3× and 4× the training
    magnification of the centre plane (narrow fields of view). Every up vector is rolled
    (:data:`HELDOUT_ROLLS`). Resolution: ``train``'s unless given. Empty groups are dropped.

    ``texel_magnification`` (the training views' texels per rendered pixel, ``m``): also the
    group :data:`TEXEL_GROUP`, last, which magnifies the centre plane ``m`` times, so one texel
    of the texture covers about one rendered pixel: the texture seen at its own resolution. It
    repeats the cameras of :data:`TEXEL_GROUP_REPEATS` (directions, rolls, 1.8 radii) with the
    field of view that gives ``m``, and leaves the other groups as they are. Added for any
    finite ``m > 0``, also ``m < 1`` (a texture no denser than the renders: the group then
    magnifies less than the close-ups, or shrinks); empty where that group is.
    """
    center, radius = bounding_sphere(vertices)
    res = int(resolution or train.resolution)
    dirs = gap_directions(view_directions(train), n)
    d_t = float(np.linalg.norm(train.origins[0] - train.center)) / radius
    half_t = np.radians(train.fov / 2)
    specs = [(name, dist, mag, np.arange(g, n, len(HELDOUT_GROUPS)), None)
             for g, (name, dist, mag) in enumerate(HELDOUT_GROUPS)]
    m = texel_magnification
    if m is not None and np.isfinite(m) and m > 0:
        _, dist, _, idx, _ = next(s for s in specs if s[0] == TEXEL_GROUP_REPEATS)
        specs.append((TEXEL_GROUP, dist, float(m), idx, TEXEL_GROUP_REPEATS))
    groups = []
    for name, dist, mag, idx, repeats in specs:
        if not len(idx):
            continue
        if mag is None:
            half = np.arcsin(min(1.02 / dist, 0.999))
            mag = (d_t * np.tan(half_t)) / (dist * np.tan(half))
        else:
            half = np.arctan(d_t * np.tan(half_t) / (mag * dist))
        roll = np.array([HELDOUT_ROLLS[i % len(HELDOUT_ROLLS)] for i in idx])
        ups = _rolled_ups(dirs[idx], roll)
        v = Views(center + dirs[idx] * dist * radius, ups, center, float(np.degrees(2 * half)),
                  res)
        groups.append(ViewGroup(name, v, dist, float(mag), roll,
                                nearest_angle_deg(dirs[idx], view_directions(train)), repeats))
    return groups
