"""Texture-space quality figures: texel noise, structure, stroke orientation in UV space.

All pure numpy/torch, no rendering. Definitions (issue 11, item 6):

* **texel noise** of an image ``T`` (H, W, 3) in [0, 1] over a mask: the mean over the masked
  texels and the three channels of ``|T − median3×3(T)|``. Salt-and-pepper speckle scores high,
  smooth strokes score low.
* **structure** = texel noise of the 2×2-averaged image ÷ texel noise of the image. Spatially
  uncorrelated noise averages away (≈ 0.5); an image whose detail spans several texels keeps (or
  concentrates) its detail under averaging (a painting magnified 2× scores ≈ 2–3).
* Both are compared with the **painting at the magnification its strokes have on the texture**:
  one style pixel is matched to one rendered pixel (the loss compares features at the same
  scale), and one rendered pixel covers ``m`` texels per side, ``m`` =
  ``footprint.texels_per_pixel`` (the median over the covered pixels of all views of
  √|det ∂(texel)/∂(pixel)|). The reference is the style image, as the loss sees it (at
  ``style_size``), resized by ``m`` (:func:`magnified_style`).
* **periodicity** (:func:`periodicity`): the strongest angular peak of a tile's power spectrum
  relative to its ring, at periods of 3 to 3·d rendered pixels (d = feature_downsample, the
  loss's feature grid), median over tiles; a lattice of dots the grid prints scores far above
  the painting (docs/notes/2026-12-21-lattice.md).
* **chart texels**: the texels inside the mesh's UV triangles, eroded by 2 texels
  (:func:`chart_mask`), so gutters and chart borders do not count.
* **UV orientation**: the structure-tensor orientation of the texture's luma
  (``metrics.orientation_field``), compared with a guide-direction field that does *not* come from
  the project's ETF (the analytic angle of a synthetic guide, or the structure tensor of the guide
  image: :func:`guide_angles_from_image`).

Angles follow the image frame (x = columns right, y = rows down, from +x towards +y), axial.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.ndimage import binary_erosion, median_filter, uniform_filter

from ..flow.orientation import orientation_field
from ..render.footprint import pixel_texel_density, texels_per_pixel  # noqa: F401  (re-exported)
from ..scene.charts import chart_texels
from ..scene.color import to_gray
from ..scene.imageio import resize_image, scaled_size
from ..style.style import seen_side

#: Chart texels within this many texels of a chart border are left out of the statistics.
CHART_EROSION = 2


# --- noise and structure -------------------------------------------------------------------------


def median3(img: np.ndarray) -> np.ndarray:
    """(H, W, C) → (H, W, C) float32 per-channel 3×3 median (edge pixels replicated)."""
    x = np.asarray(img, np.float32)
    return median_filter(x, size=(3, 3, 1), mode="nearest")


def texel_noise(img: np.ndarray, mask: np.ndarray | None = None) -> float:
    """Mean of ``|img − median3×3(img)|`` over the ``mask`` (H, W) bool texels and the channels.

    img (H, W, C) float in [0, 1]; mask None = every texel. NaN when the mask is empty.
    """
    x = np.asarray(img, np.float32)
    if x.ndim == 2:
        x = x[..., None]
    d = np.abs(x - median3(x)).mean(-1)
    m = np.ones(d.shape, bool) if mask is None else np.asarray(mask, bool)
    return float(d[m].mean()) if m.any() else float("nan")


def box2(img: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """2×2 block average (H//2, W//2, C) and the mask of blocks entirely inside ``mask``."""
    x = np.asarray(img, np.float32)
    if x.ndim == 2:
        x = x[..., None]
    h, w = x.shape[0] // 2 * 2, x.shape[1] // 2 * 2
    x = x[:h, :w]
    avg = x.reshape(h // 2, 2, w // 2, 2, -1).mean((1, 3))
    m = np.ones((h, w), bool) if mask is None else np.asarray(mask, bool)[:h, :w]
    return avg, m.reshape(h // 2, 2, w // 2, 2).all((1, 3))


def structure(img: np.ndarray, mask: np.ndarray | None = None) -> float:
    """texel_noise(2×2-averaged img) / texel_noise(img) over ``mask`` (see the module docstring)."""
    full = texel_noise(img, mask)
    avg, m2 = box2(img, mask)
    # erode the half-resolution mask by one so the median's 3×3 stencil stays inside the chart
    m2 = binary_erosion(m2, np.ones((3, 3), bool), border_value=0) if m2.any() else m2
    return texel_noise(avg, m2) / max(full, 1e-12)


# --- periodicity: a lattice of dots --------------------------------------------------------------


def _ring_peaks(tile: int, min_period: float, max_period: float) -> list[np.ndarray]:
    """The rings of a ``tile``² FFT whose periods lie in the band: one flat index array per
    integer radius (cycles per tile), the half-plane ``fx > 0 or (fx = 0, fy > 0)`` only (a real
    image's spectrum is symmetric)."""
    f = np.fft.fftfreq(tile) * tile
    fy, fx = np.meshgrid(f, f, indexing="ij")
    k = np.rint(np.hypot(fy, fx)).astype(int)
    half = (fx > 0) | ((fx == 0) & (fy > 0))
    lo, hi = math.ceil(tile / max_period), math.floor(tile / min_period)
    return [np.flatnonzero(half & (k == r)) for r in range(lo, hi + 1)]


def periodicity(texture: np.ndarray, mask: np.ndarray | None = None, min_period: float = 3.0,
                max_period: float = 12.0, tile: int = 64, min_cover: float = 0.9) -> float:
    """How strongly a regular lattice shows in ``texture``: the strongest angular peak of the
    local power spectrum, relative to its ring, at periods between ``min_period`` and
    ``max_period`` texels.

    texture: (H, W, 3) RGB or (H, W) grey, float in [0, 1]; mask: (H, W) bool texels that count
    (the chart texels some view sees; None = all). The texture is cut into ``tile``² tiles
    (half a tile apart) with at least ``min_cover`` of their texels in the mask; in each, the
    grey image minus its mean over the masked texels (0 outside them) is Hann-windowed and
    its power spectrum taken, smoothed by a 3×3 box in frequency (about the Hann window's main
    lobe, over which a lattice's peak spreads; it cuts the scatter of single bins, which alone
    would put white noise near 10); per ring of integer radius (cycles per tile) in the band,
    ``max / median`` over its angles; the tile scores its largest ring ratio. Returns the
    median over the tiles, a float ≥ 1: about 4 for white noise, about 15 for *The Starry
    Night* at 384 px (its strokes run one way in a tile: an angular peak too), 60–150 for a
    clear lattice of dots (tests/evaluate/test_texture_metrics.py); NaN when no tile
    qualifies. Compare a result with its painting at the same magnification
    (:func:`texture_quality`).
    """
    x = np.asarray(texture, np.float32)
    g = (to_gray(x) if x.ndim == 3 else x).astype(np.float64)
    m = np.ones(g.shape, bool) if mask is None else np.asarray(mask, bool)
    win = np.outer(np.hanning(tile), np.hanning(tile))
    rings = _ring_peaks(tile, min_period, max_period)
    step, scores = max(1, tile // 2), []
    for y in range(0, g.shape[0] - tile + 1, step):
        for x0 in range(0, g.shape[1] - tile + 1, step):
            mm = m[y:y + tile, x0:x0 + tile]
            if mm.mean() < min_cover:
                continue
            t = g[y:y + tile, x0:x0 + tile]
            p = np.abs(np.fft.fft2(np.where(mm, t - t[mm].mean(), 0.0) * win)) ** 2
            p = uniform_filter(p, 3, mode="wrap").ravel()
            ratios = [p[r].max() / med for r in rings if r.size and (med := np.median(p[r])) > 0]
            scores.append(max([1.0, *ratios]))
    return float(np.median(scores)) if scores else float("nan")


# --- charts, texel density, the painting at the texture's magnification ------------------------


def chart_mask(mesh, shape: tuple[int, int], erode: int = CHART_EROSION) -> np.ndarray:
    """(H, W) bool texels inside the mesh's UV triangles (``scene.charts.chart_texels``), eroded by
    ``erode`` texels. mesh: :class:`sb_mitsuba.scene.mesh.MeshData`."""
    m = chart_texels(mesh, shape)
    if erode > 0:
        m = binary_erosion(m, np.ones((3, 3), bool), iterations=erode, border_value=0)
    return m


def magnified_style(style: np.ndarray, magnification: float) -> np.ndarray:
    """The style image (H, W, 3) resized by ``magnification`` (antialiased down, bilinear up)."""

    h, w = style.shape[:2]
    size = (max(1, round(h * magnification)), max(1, round(w * magnification)))
    return resize_image(np.asarray(style, np.float32), size)


def crop_origin(shape: tuple[int, int], side: int,
                mask: np.ndarray | None = None) -> tuple[int, int]:
    """(y, x) of a ``side``² crop of an image of ``shape`` (h, w): the centre one; with a
    ``mask`` (h, w) bool (a partial style's) and h, w > side, the crop wholly inside the mask
    nearest the centre, or the most-covered crop if none lies wholly inside."""
    h, w = shape
    if mask is None or min(h, w) <= side:
        return max(0, (h - side) // 2), max(0, (w - side) // 2)
    cover = uniform_filter(mask.astype(np.float32), side, mode="constant")
    r = side // 2
    inner = np.zeros_like(cover, bool)
    inner[r:h - side + r + 1, r:w - side + r + 1] = True  # crop centres that fit the image
    score = np.where(inner, cover, -1.0)
    yy, xx = np.indices(cover.shape)
    dist = (yy - h / 2) ** 2 + (xx - w / 2) ** 2
    full = score >= 0.999
    cy, cx = np.unravel_index(np.argmin(np.where(full, dist, np.inf)) if full.any()
                              else np.argmax(score), cover.shape)
    return int(cy) - r, int(cx) - r


def reference_mask(shape: tuple[int, int], style_mask: np.ndarray | None = None) -> np.ndarray:
    """(h, w) bool: the reference painting's texels that count, the image minus a
    ``CHART_EROSION`` border and, for a partial style, only its style-image mask (any shape,
    resampled to ``shape``) eroded as much — the part of the painting the loss imitates."""
    m = np.zeros(shape, bool)
    b = CHART_EROSION
    m[b:-b or None, b:-b or None] = True
    if style_mask is not None:
        sm = resize_image(np.asarray(style_mask, np.float32), shape) > 0.5
        m &= binary_erosion(sm, iterations=b)
    return m


def noise_report(texture: np.ndarray, mask: np.ndarray, reference: np.ndarray,
                 reference_texels: np.ndarray | None = None) -> dict:
    """Texel noise and structure of ``texture`` over ``mask`` and of the ``reference`` painting
    over ``reference_texels`` (default: :func:`reference_mask` of the whole image), and their
    ratios (texture / reference)."""
    ref_mask = (reference_mask(reference.shape[:2]) if reference_texels is None
                else np.asarray(reference_texels, bool))
    n_t, s_t = texel_noise(texture, mask), structure(texture, mask)
    n_r, s_r = texel_noise(reference, ref_mask), structure(reference, ref_mask)
    return {"noise": n_t, "structure": s_t, "ref_noise": n_r, "ref_structure": s_r,
            "noise_ratio": n_t / max(n_r, 1e-12), "structure_ratio": s_t / max(s_r, 1e-12)}


# --- orientation in UV space --------------------------------------------------------------------


def uv_orientation(texture: np.ndarray, mask: np.ndarray, sigma: float) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
    """Per-texel stroke orientation θ (H, W) float32 in [0, π) and its doubled-angle vector
    (H, W, 2) (length = soft coherence), structure tensor of the luma integrated over σ texels.
    texture: (H, W, 3) RGB or (H, W) grey."""
    x = np.asarray(texture, np.float32)
    gray = torch.from_numpy(np.ascontiguousarray(to_gray(x) if x.ndim == 3 else x))
    with torch.no_grad():
        vec, _, _ = orientation_field(gray, torch.from_numpy(np.asarray(mask, bool)),
                                      float(sigma))
    v = vec.numpy()
    theta = np.mod(0.5 * np.arctan2(v[..., 1], v[..., 0]), math.pi).astype(np.float32)
    return theta, v


def guide_angles_from_image(guide: np.ndarray, sigma: float) -> np.ndarray:
    """(H, W) float32 line direction of a guide image (dark lines on light) in [0, π) from the
    structure tensor of the guide itself (integration σ texels; not the project's ETF)."""
    theta, _ = uv_orientation(guide, np.ones(np.asarray(guide).shape[:2], bool), sigma)
    return theta


def axial_difference_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a − b| of axial angles in radians → degrees in [0, 90]."""
    d = np.mod(np.asarray(a, np.float64) - np.asarray(b, np.float64), math.pi)
    return np.degrees(np.minimum(d, math.pi - d))


def alignment_report(texture: np.ndarray, mask: np.ndarray, guide_angle: np.ndarray | float,
                     sigma: float) -> dict:
    """Stroke orientation of ``texture`` against the guide's line direction over ``mask``.

    guide_angle: (H, W) float radians or a constant. Returns:
      ``error_deg``: mean per-texel |θ − guide| in degrees (0 aligned, 45 random, 90 across);
      ``weighted_error_deg``: the same weighted by each texel's coherence;
      ``offset_deg``: the dominant orientation in the guide's frame (each texel's doubled-angle
      vector rotated by −2·guide, averaged, halved) in (−90, 90]: 0 = along the guide;
      ``coherence``: the length of that average (0 = no dominant orientation, 1 = all aligned);
      ``dominant_deg``: for a constant guide, the dominant orientation in the image frame.
    """
    m = np.asarray(mask, bool)
    theta, vec = uv_orientation(texture, m, sigma)
    g = np.broadcast_to(np.asarray(guide_angle, np.float64), m.shape)
    err = axial_difference_deg(theta, g)[m]
    length = np.hypot(vec[..., 0], vec[..., 1])[m]
    c2, s2 = np.cos(-2 * g[m]), np.sin(-2 * g[m])
    rx = vec[..., 0][m] * c2 - vec[..., 1][m] * s2
    ry = vec[..., 0][m] * s2 + vec[..., 1][m] * c2
    mx, my = float(rx.mean()), float(ry.mean())
    offset = math.degrees(0.5 * math.atan2(my, mx))
    out = {"error_deg": float(err.mean()),
           "weighted_error_deg": float((err * length).sum() / max(length.sum(), 1e-12)),
           "offset_deg": offset, "coherence": math.hypot(mx, my)}
    if np.ndim(guide_angle) == 0:
        out["dominant_deg"] = (math.degrees(float(guide_angle)) + offset) % 180.0
    return out


# --- one call for eval and the benchmarks ------------------------------------------------------


def style_as_seen(style: np.ndarray, style_size: int, upscale: bool = False) -> np.ndarray:
    """The style image (H, W, 3) as the finest scale's loss sees it: long side ≤ style_size
    (= style_size with ``upscale``, Config.style_upscale; style.seen_side)."""

    side = seen_side(max(style.shape[:2]), style_size, upscale)
    return resize_image(np.asarray(style, np.float32), scaled_size(style.shape[:2], side))


def texture_quality(mesh, texture: np.ndarray, styles: list[np.ndarray], frags,
                    style_size: int, style_masks: list[np.ndarray | None] | None = None,
                    stride: int = 4, upscale: bool = False) -> dict:
    """Texel-noise figures of a result ``texture`` (H, W, 3) as written, over its chart texels,
    against each style magnified as much as its strokes are on the texture (the magnification
    from ``frags``, the run's training views), over its style-image mask where it has one
    (``style_masks``, None entries = whole painting). Keys: ``texels_per_pixel`` and, averaged
    over the styles, those of :func:`noise_report` (``noise``, ``structure``, ``ref_noise``,
    ``ref_structure``, ``noise_ratio``, ``structure_ratio``), and ``periodicity``,
    ``ref_periodicity``, ``periodicity_ratio``: :func:`periodicity` at periods of 3 to
    3·``stride`` rendered pixels (``stride``: the loss's feature grid, feature_downsample), of
    the texture and the painting both brought to one texel per rendered pixel (a denser texture
    downsampled: its upsampling would print a lattice of its own), in 64² tiles, or 32² where
    the smaller of them is under 128 texels (the ``tiny`` preset's 96 px painting)."""
    shape = texture.shape[:2]
    mask = chart_mask(mesh, shape)
    m = texels_per_pixel(frags, shape)
    f = min(1.0, 1.0 / m)  # the texture's texels per rendered pixel after the downsampling
    small = (max(1, round(shape[0] * f)), max(1, round(shape[1] * f)))
    style_masks = style_masks or [None] * len(styles)
    seen = [style_as_seen(s, style_size, upscale) for s in styles]
    smallest = min(*small, *(round(min(x.shape[:2]) * m * f) for x in seen))
    band = {"min_period": 3.0, "max_period": 3.0 * stride,
            "tile": 64 if smallest >= 2 * 64 else 32}  # one tile size for result and paintings
    per = periodicity(resize_image(texture, small),
                      resize_image(mask.astype(np.float32), small) > 0.999, **band)
    reps = []
    for x, sm in zip(seen, style_masks, strict=True):
        ref = magnified_style(x, m)
        reps.append(noise_report(texture, mask, ref, reference_mask(ref.shape[:2], sm)))
        if f != 1.0:  # else the painting at one texel per pixel is the one above
            ref = magnified_style(x, m * f)
        ref_per = periodicity(ref, reference_mask(ref.shape[:2], sm), **band)
        reps[-1].update(periodicity=per, ref_periodicity=ref_per,
                        periodicity_ratio=per / max(ref_per, 1e-12))
    out = {"texels_per_pixel": m}
    for k in reps[0]:
        out[k] = float(np.mean([r[k] for r in reps]))
    return out
