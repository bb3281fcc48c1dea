"""Directional guidance (paper §3.2, "Stylization"): contour fields, a guidance-texture
generator, and preview pictures of direction fields.

Contour field of a view (paper: "we detect the edges of the rendered contours and compute the
distance to the nearest edge pixel, and we use this distance image to compute the ETF"):

1. edge pixels = painted-line pixels: ``guide < threshold`` inside the mask eroded by one pixel, so
   the silhouette (foreground/background boundary) never counts as an edge, whatever colour the
   renderer gives the background;
2. Euclidean distance of *every* pixel (background included) to the nearest edge pixel; computing it
   on the whole image keeps the distance smooth across the silhouette, so the Sobel gradient sees no
   silhouette step either;
3. ETF of the distance image (normalised to [0, 1]) restricted to the mask. The ETF is tangent to
   the iso-lines of the distance, i.e. parallel to the painted lines;
4. angle sets, −1 on the background.

Departure from the paper (which does not say): pixels where the distance image has an exactly zero
Sobel gradient — the edge pixels themselves and medial-axis ridges midway between two lines — have
no tangent in Kang's formulation (it stays 0 forever). They take the angle of the nearest foreground
pixel that has one.

With ``Config.guide_space = "texture"`` (a departure, off by default) the same field is computed
once on the guidance texture and each view looks it up at its UVs, mapped through the UV
Jacobian (:func:`texture_contour_field`, :func:`view_angles_from_texture`).

Owns the guidance (contour fields), its generator and its pictures; it must not build style
dictionaries or optimize.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import torch
from scipy.ndimage import binary_erosion, distance_transform_edt

from ..flow.etf import angle_sets, edge_tangent_flow, flow_norms, flow_reach, set_angles
from ..render.footprint import uv_jacobian
from ..render.render import sample_texture
from ..scene.charts import texel_surface_points

__all__ = [
    "angle_hue_image",
    "rendered_guides",
    "contour_field",
    "contour_fields",
    "direction_overlay",
    "generate_guidance",
    "texture_contour_field",
    "view_angles_from_texture",
]

#: Guide values below this are painted line. The generator's lines are 0 and its off-island grey
#: is 128/255 ≈ 0.5, so a bilinear blend of grey and white at a UV seam is never taken for a line.
LINE_THRESHOLD = 0.4

_POOL_WORKERS = 2


# --------------------------------------------------------------------------------------------
# Contour field
# --------------------------------------------------------------------------------------------


def _edges(guide: np.ndarray, mask: np.ndarray, threshold: float) -> np.ndarray:
    """(H, W) bool painted-line pixels strictly inside the mask (silhouette excluded)."""
    inner = binary_erosion(mask, structure=np.ones((3, 3), bool), border_value=0)
    return inner & (guide < threshold)


def _distance_image(guide: np.ndarray, mask: np.ndarray, threshold: float) -> np.ndarray | None:
    """(H, W) float32 distance to the nearest edge pixel, normalised to [0, 1]; None: no edges."""
    edges = _edges(guide, mask, threshold)
    if not edges.any():
        return None
    dist = distance_transform_edt(~edges)
    return (dist / max(float(dist.max()), 1e-12)).astype(np.float32)


def _fill_undefined(angle: np.ndarray, defined: np.ndarray, mask: np.ndarray) -> np.ndarray | None:
    """Copy the angle of the nearest defined pixel into undefined foreground pixels.

    angle (H, W) float32, defined/mask (H, W) bool. Returns the filled angle or None when no
    foreground pixel is defined.
    """
    defined = defined & mask
    if not defined.any():
        return None
    hole = mask & ~defined
    if hole.any():
        _, (ri, ci) = distance_transform_edt(~defined, return_indices=True)
        angle = angle.copy()
        angle[hole] = angle[ri[hole], ci[hole]]
    return angle


def rendered_guides(guide, frags, *, filter_type: str = "bilinear",
                    wrap_mode: str = "repeat",
                    views: Sequence[int] | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The guidance texture rendered from every view through its fragments.

    guide: (H, W) float grey in [0, 1] (UV space).
    frags: :class:`~sb_mitsuba.render.fragments.Fragments`.
    filter_type, wrap_mode: the scene's bitmap lookup (``SceneInput.sampling``), the same as
    the texture's renders. views: only these views, in this order (default: all).
    Returns (guides (V, R, R) float32, white (1.0) off the mesh; masks (V, R, R) bool), the
    inputs of :func:`contour_fields`.
    """
    g = torch.from_numpy(np.asarray(guide, np.float32))[..., None]
    pick = np.arange(len(frags)) if views is None else np.asarray(views, np.int64)
    masks = frags.masks()[torch.from_numpy(pick)]
    guides = [sample_texture(g, frags.uv(int(i)), filter_type=filter_type,
                             wrap_mode=wrap_mode)[..., 0] for i in pick]
    guides = torch.stack(guides) if guides else torch.ones(masks.shape)
    return torch.where(masks, guides, torch.ones(())), masks


def contour_fields(
    guides,
    masks,
    radius: int = 5,
    iterations: int = 5,
    tau_deg: float = 5.0,
    batch: int = 16,
    progress: Callable[[int, int], None] | None = None,
    *,
    threshold: float = LINE_THRESHOLD,
    windows: Sequence[tuple[slice, slice] | None] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Contour fields of many views, batched through the ETF.

    guides: (V, H, W) float grey in [0, 1], numpy or torch: the guidance texture rendered from each
        view (dark painted lines on light; background values are ignored).
    masks: (V, H, W) bool foreground pixels.
    radius, iterations: ETF parameters (paper: 5 and 5). tau_deg: angle-set width τ.
    batch: views per batch of distance transforms. progress: optional ``progress(done, total)``
        after each batch. threshold: guide values below it are painted line.
    windows: per view, None or the ``(rows, cols)`` slices where its field is needed (a
        touch-up's windows): the flow is computed only on that box grown by the flow's reach,
        and the view's other pixels get angle 0 and set −1.
    Returns (angle, sets): angle (V, H, W) float32 in [0, π) (0 on the background); sets
    (V, H, W) int64 in [0, 180/τ) on the foreground and −1 on the background. A view without
    any contour pixel gets sets = −1 everywhere (the caller decides what to do with it). Results
    are on the device of ``guides`` (CPU for numpy); the distance transforms run on the CPU.

    Each view's flow is computed on its foreground's bounding box (grown by the Sobel's pixel),
    normalised by the whole view's maxima: the background neither contributes to nor is updated
    by the smoothing, so the field is the whole view's, at a fraction of the pixels (the object
    covers about a quarter of a Fibonacci view).
    """
    device = guides.device if isinstance(guides, torch.Tensor) else torch.device("cpu")
    g_np = np.asarray(torch.as_tensor(guides).detach().cpu(), dtype=np.float32)
    m_np = np.asarray(torch.as_tensor(masks).detach().cpu(), dtype=bool)
    if g_np.ndim != 3 or m_np.shape != g_np.shape:
        raise ValueError(f"guides/masks must both be (V, H, W), got {g_np.shape} and {m_np.shape}")
    v, h, w = g_np.shape
    if windows is not None and len(windows) != v:
        raise ValueError(f"windows: one per view expected, {v} views and {len(windows)} windows")
    reach = flow_reach(radius, iterations)
    angle_out = torch.zeros((v, h, w), dtype=torch.float32, device=device)
    sets_out = torch.full((v, h, w), -1, dtype=torch.int64, device=device)
    batch = max(1, int(batch))
    with ThreadPoolExecutor(max_workers=_POOL_WORKERS) as pool:
        for start in range(0, v, batch):
            idx = list(range(start, min(v, start + batch)))
            dists = list(pool.map(_distance_image, g_np[idx], m_np[idx], [threshold] * len(idx)))
            todo = [(i, d) for i, d in zip(idx, dists, strict=True) if d is not None]
            boxes = [_flow_box(m_np[i], None if windows is None else windows[i], reach)
                     for i, _ in todo]
            todo = [(i, d, b) for (i, d), b in zip(todo, boxes, strict=True) if b is not None]
            if todo:
                full = torch.from_numpy(np.stack([d for _, d, _ in todo])).to(device)
                fg = torch.from_numpy(m_np[[i for i, _, _ in todo]]).to(device)
                scale, gmax = flow_norms(full, fg)
                crops = []
                for k, (i, _, (ys, xs)) in enumerate(todo):
                    ang, mag = edge_tangent_flow(full[k, ys, xs], radius, iterations,
                                                 fg[k, ys, xs], norms=(scale[k:k + 1],
                                                                       gmax[k:k + 1]))
                    crops.append((ang.cpu().numpy(), (mag > 0).cpu().numpy(), m_np[i, ys, xs]))
                filled = list(pool.map(lambda c: _fill_undefined(*c), crops))
                for k, (i, _, (ys, xs)) in enumerate(todo):
                    if filled[k] is None:
                        continue
                    a = torch.from_numpy(filled[k]).to(device)
                    keep = m_np[i, ys, xs].copy()
                    if windows is not None and windows[i] is not None:  # not the reach's ring
                        inside = np.zeros((h, w), bool)
                        inside[windows[i]] = True
                        keep &= inside[ys, xs]
                    fg_i = torch.from_numpy(keep).to(device)
                    angle_out[i, ys, xs] = torch.where(fg_i, a, torch.zeros_like(a))
                    sets_out[i, ys, xs] = torch.where(fg_i, angle_sets(a, tau_deg), -1)
            if progress is not None:
                progress(idx[-1] + 1, v)
    return angle_out, sets_out


def _flow_box(mask: np.ndarray, window: tuple[slice, slice] | None,
              reach: int) -> tuple[slice, slice] | None:
    """The crop of a view whose flow gives its field wherever it is needed: the foreground's
    bounding box grown by one pixel (the Sobel of its border pixels reads it), cut to
    ``window`` grown by the flow's ``reach``; None when no foreground pixel is needed."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if len(rows) == 0:
        return None
    h, w = mask.shape
    y0, y1, x0, x1 = rows[0] - 1, rows[-1] + 2, cols[0] - 1, cols[-1] + 2
    if window is not None:
        (wy0, wy1, _), (wx0, wx1, _) = window[0].indices(h), window[1].indices(w)
        y0, y1 = max(y0, wy0 - reach), min(y1, wy1 + reach)
        x0, x1 = max(x0, wx0 - reach), min(x1, wx1 + reach)
    y0, y1, x0, x1 = max(0, y0), min(h, y1), max(0, x0), min(w, x1)
    if y1 <= y0 or x1 <= x0 or not mask[y0:y1, x0:x1].any():
        return None
    return slice(int(y0), int(y1)), slice(int(x0), int(x1))


def contour_field(guide, mask, **options) -> tuple[torch.Tensor, torch.Tensor]:
    """Contour field of one view (H, W) or a stack (B, H, W); see :func:`contour_fields`.

    guide: float grey in [0, 1], dark painted lines on light. mask: same shape bool foreground.
    options: the keyword parameters of :func:`contour_fields` (radius, iterations, tau_deg,
    threshold). Returns (angle float32 in [0, π), sets int64 with −1 on the background), shaped
    like guide. A view with no contour pixel has sets = −1 everywhere.
    """
    g = torch.as_tensor(guide)
    single = g.ndim == 2
    m = torch.as_tensor(mask)
    if single:
        g, m = g[None], m[None]
    angle, sets = contour_fields(g, m, **options)
    return (angle[0], sets[0]) if single else (angle, sets)


# --------------------------------------------------------------------------------------------
# Contour field in texture space (Config.guide_space = "texture")
# --------------------------------------------------------------------------------------------

#: Texture-space contour fields are computed at most this many texels on a side.
TEXTURE_FIELD_MAX = 1024


def texture_contour_field(guide, radius: int = 5, iterations: int = 5, *,
                          threshold: float = LINE_THRESHOLD,
                          max_size: int = TEXTURE_FIELD_MAX) -> torch.Tensor | None:
    """The contour field of the guidance texture itself, in UV space.

    guide: (H, W) float grey in [0, 1], dark painted lines on light. A guide larger than
    ``max_size`` on a side is first reduced by an integer factor with a minimum filter (a block
    with any line texel stays line). radius, iterations: the ETF's (the view path's values;
    here in texels of the reduced guide). Returns (H', W') float32 angle in [0, π) in the
    texture's image frame (x = columns, y = rows down), or None when the guide has no line.

    Departure from the paper, which computes the field per view from the rendered guide: a
    line spacing finer than a few rendered pixels aliases there (docs/DESIGN.md, "The guide
    aliased"); here the lines are seen at the texture's own resolution and only their
    direction is carried into each view (:func:`view_angles_from_texture`). Lines of
    neighbouring UV islands may pull on each other across a gutter.
    """
    g = np.asarray(guide, np.float32)
    if g.ndim != 2:
        raise ValueError(f"guide must be (H, W), got {g.shape}")
    f = max(1, math.ceil(max(g.shape) / max_size))
    if f > 1:
        h, w = (g.shape[0] // f) * f, (g.shape[1] // f) * f
        g = g[:h, :w].reshape(h // f, f, w // f, f).min(axis=(1, 3))
    angle, sets = contour_field(g, np.ones(g.shape, bool), radius=radius,
                                iterations=iterations, threshold=threshold)
    if not bool((sets >= 0).any()):
        return None
    # contour_field erodes the mask by one texel (its silhouette rule): the border row and
    # column take their neighbours' angles.
    a = angle.numpy()
    a[0], a[-1], a[:, 0], a[:, -1] = a[1], a[-2], a[:, 1], a[:, -2]
    return torch.from_numpy(a)


def view_angles_from_texture(field: torch.Tensor, uv, mask, *,
                             wrap_mode: str = "repeat") -> torch.Tensor:
    """A texture-space contour field seen from one view.

    field: (H', W') float32 angle in [0, π) (:func:`texture_contour_field`). uv (R, R, 2) float
    UVs of the pixel centres, mask (R, R) bool. Each pixel looks up the field's doubled-angle
    vector (cos 2θ, sin 2θ) bilinearly at its UV (axial angles average without wrapping) and
    maps the direction t = (cos θ, sin θ) (texels) into the screen through the inverse of the
    fragments' UV Jacobian J (:func:`sb_mitsuba.render.footprint.uv_jacobian`): s ∝ adj(J)·t.
    Returns (R, R) float32 screen angle in [0, π) (x right, y down; 0 off the mesh).
    """
    uv_t = torch.as_tensor(uv, dtype=torch.float32)
    m = np.asarray(torch.as_tensor(mask).cpu(), bool)
    th = torch.as_tensor(field, dtype=torch.float32)
    vec = torch.stack([torch.cos(2 * th), torch.sin(2 * th)], dim=-1)
    look = sample_texture(vec, uv_t, wrap_mode=wrap_mode).numpy().astype(np.float64)
    half = 0.5 * np.arctan2(look[..., 1], look[..., 0])
    t = np.stack([np.cos(half), np.sin(half)], -1)
    jac, _ = uv_jacobian(uv_t.numpy(), m, tuple(th.shape))
    # adj(J) = [[d, −b], [−c, a]] for J = [[a, b], [c, d]]; the sign of det J does not matter
    # to an axial angle.
    a, b = jac[..., 0, 0], jac[..., 0, 1]
    c, d = jac[..., 1, 0], jac[..., 1, 1]
    sx = d * t[..., 0] - b * t[..., 1]
    sy = -c * t[..., 0] + a * t[..., 1]
    ang = np.mod(np.arctan2(sy, sx), math.pi)
    return torch.from_numpy(np.where(m, ang, 0.0).astype(np.float32))


# --------------------------------------------------------------------------------------------
# Guidance generator
# --------------------------------------------------------------------------------------------

def _axis_frame(axis) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    return a, e1, np.cross(a, e1)


def _periodic_texel_gradient(f: np.ndarray, mask: np.ndarray, period: float) -> np.ndarray:
    """|∇f| per texel (S, S) by finite differences inside islands.

    Differences are wrapped to (−period/2, period/2] (only f modulo the period matters, which also
    hides the spiral's branch cut); of the forward and backward difference the smaller one is
    used, so a neighbour across an island border or a packed neighbouring island does not inflate
    the gradient. Texels without an in-island neighbour along an axis get 0 along that axis.
    """
    grads = []
    for ax in (0, 1):
        d = np.diff(f, axis=ax)
        d -= period * np.round(d / period)
        valid = np.logical_and(
            np.take(mask, range(1, mask.shape[ax]), axis=ax),
            np.take(mask, range(0, mask.shape[ax] - 1), axis=ax),
        )
        d = np.where(valid, np.abs(d), np.inf)
        pad_shape = list(f.shape)
        pad_shape[ax] = 1
        inf = np.full(pad_shape, np.inf)
        fwd = np.concatenate([d, inf], axis=ax)
        bwd = np.concatenate([inf, d], axis=ax)
        g = np.minimum(fwd, bwd)
        grads.append(np.where(np.isfinite(g), g, 0.0))
    return np.hypot(grads[0], grads[1])


def generate_guidance(
    mesh,
    kind: str,
    size: int = 1024,
    axis=(0.0, 1.0, 0.0),
    center=None,
    spacing: float | None = None,
    line_width: float = 3.0,
    turns: int = 1,
) -> np.ndarray:
    """Guidance texture without painting: iso-lines of a scalar field f on the surface.

    mesh: trimesh.Trimesh with per-vertex UVs. kind: "stripes" (f = height along ``axis``),
    "rings" (f = distance from the line through ``center`` along ``axis``) or "spirals"
    (f = height + turns · spacing · θ / 2π, θ the angle about the axis: ``turns`` interleaved
    helices, each of pitch turns · spacing, adjacent passes ``spacing`` apart along the axis;
    an integer so the lines close up around the axis).
    center: (3,) default the bounding-box centre. spacing: distance between iso-lines in mesh
    units, default 1/25 of the bounding-box diagonal. line_width: in texels, kept constant despite
    UV stretch by drawing where |f − nearest iso value| / |∇_texel f| < line_width / 2.
    Returns (size, size, 3) uint8: lines 0, islands 255, texels outside every UV island 128.
    """
    if kind not in ("stripes", "rings", "spirals"):
        raise ValueError(f"kind must be 'stripes', 'rings' or 'spirals', got {kind!r}")
    if int(turns) != turns or turns < 1:
        raise ValueError(f"turns must be a positive integer, got {turns}")
    bounds = np.asarray(mesh.bounds, np.float64)
    c = bounds.mean(axis=0) if center is None else np.asarray(center, np.float64)
    if spacing is None:
        spacing = float(np.linalg.norm(bounds[1] - bounds[0])) / 25.0
    if spacing <= 0:
        raise ValueError(f"spacing must be > 0, got {spacing}")
    pts, mask = texel_surface_points(mesh, size)
    a, e1, e2 = _axis_frame(axis)
    rel = pts.astype(np.float64) - c
    height = rel @ a
    if kind == "stripes":
        f = height
    elif kind == "rings":
        f = np.linalg.norm(rel - height[..., None] * a, axis=-1)
    else:
        theta = np.arctan2(rel @ e2, rel @ e1)
        f = height + int(turns) * spacing * theta / (2 * math.pi)
    f = np.where(mask, f, 0.0)
    grad = _periodic_texel_gradient(f, mask, spacing)
    off = np.abs(f - spacing * np.round(f / spacing))
    line = mask & (off < 0.5 * line_width * grad)
    out = np.full((size, size), 128, np.uint8)
    out[mask] = 255
    out[line] = 0
    return np.repeat(out[..., None], 3, axis=2)


# --------------------------------------------------------------------------------------------
# Previews
# --------------------------------------------------------------------------------------------


def _as_angle(angle_or_sets, tau_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """→ ((H, W) float angle in radians, (H, W) bool defined). Integer input = angle sets."""
    x = np.asarray(torch.as_tensor(angle_or_sets).detach().cpu())
    if np.issubdtype(x.dtype, np.integer):
        centres = set_angles(tau_deg).numpy()
        defined = (x >= 0) & (x < len(centres))
        return centres[np.clip(x, 0, len(centres) - 1)], defined
    x = x.astype(np.float64)
    return x, np.isfinite(x)


def direction_overlay(
    rgb,
    angle,
    mask,
    spacing: int = 12,
    color=(0.85, 0.05, 0.05),
    tau_deg: float = 5.0,
) -> np.ndarray:
    """Short oriented strokes drawn over an image, one per grid cell of ``spacing`` pixels.

    rgb: (H, W, 3) float in [0, 1]. angle: (H, W) float radians (from +x towards +y, rows down),
    or int64 angle sets (−1 = none; then centres of width-``tau_deg`` sets are drawn).
    mask: (H, W) bool, strokes are drawn from grid points inside it. Strokes are 1 pixel wide and
    0.8 · spacing long. Returns (H, W, 3) float32 in [0, 1].
    """
    out = np.array(np.asarray(rgb, np.float32)[..., :3], copy=True)
    h, w = out.shape[:2]
    ang, defined = _as_angle(angle, tau_deg)
    m = np.asarray(torch.as_tensor(mask).cpu(), bool) & defined
    half = spacing // 2
    ci, cj = np.meshgrid(np.arange(half, h, spacing), np.arange(half, w, spacing), indexing="ij")
    keep = m[ci, cj]
    ci, cj = ci[keep], cj[keep]
    a = ang[ci, cj]
    length = 0.4 * spacing
    t = np.linspace(-length, length, max(2, int(4 * length) + 1))
    rows = np.rint(ci[:, None] + np.sin(a)[:, None] * t).astype(np.int64).ravel()
    cols = np.rint(cj[:, None] + np.cos(a)[:, None] * t).astype(np.int64).ravel()
    ok = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    out[rows[ok], cols[ok]] = np.asarray(color, np.float32)
    return out


def angle_hue_image(angle_or_sets, mask, tau_deg: float = 5.0) -> np.ndarray:
    """Directions on a hue wheel: hue = 2·angle (so 0 and π share a colour), full saturation.

    angle_or_sets: (H, W) float radians or int64 angle sets (−1 = none). mask: (H, W) bool.
    Returns (H, W, 3) float32 in [0, 1]; white on the background and where no direction is set.
    """
    from skimage.color import hsv2rgb  # local: scikit-image takes ~1 s to import, previews only

    ang, defined = _as_angle(angle_or_sets, tau_deg)
    m = np.asarray(torch.as_tensor(mask).cpu(), bool) & defined
    hue = np.remainder(np.where(m, ang, 0.0), math.pi) / math.pi
    hsv = np.stack([hue, np.ones_like(hue), np.ones_like(hue)], axis=-1)
    rgb = hsv2rgb(hsv).astype(np.float32)
    rgb[~m] = 1.0
    return rgb


def guidance_preview(scene, frags, tau_deg: float = 5.0) -> np.ndarray:
    """``stylebrush guidance preview``: one row per view of ``frags`` with the rendered guide,
    the direction field over the (lightened) texture, and the angle sets on a hue wheel.

    scene: a :class:`~sb_mitsuba.scene.scene.SceneInput` with a guide. Returns ``(V·R, 3·R, 3)``
    float32 in [0, 1].
    """
    guides, masks = rendered_guides(scene.guide, frags, **scene.sampling)
    angle, sets = contour_fields(guides, masks, tau_deg=tau_deg)
    renders = frags.render(scene.texture, 1.0, **scene.sampling).numpy()
    rows = []
    for i in range(len(frags)):
        g = np.repeat(guides[i].numpy()[..., None], 3, -1)
        m = masks[i].numpy()
        over = direction_overlay(0.5 + 0.5 * renders[i], angle[i].numpy(), m, tau_deg=tau_deg)
        hue = angle_hue_image(sets[i].numpy(), m, tau_deg=tau_deg)
        rows.append(np.concatenate([g, over, hue], axis=1))
    return np.concatenate(rows, axis=0)
