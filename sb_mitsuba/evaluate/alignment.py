"""Alignment of a render's pattern with a guidance direction field, and the guide field made
without the project's ETF (the ``align_*`` metrics of :mod:`.metrics`).

* :func:`direction_alignment`: the structure-tensor orientation of the render
  (:func:`sb_mitsuba.flow.orientation.orientation_field`, which also drives the ``wu2019``
  directional loss) against a guide angle, axial error in degrees.
* :func:`etf_alignment`: the same with Kang's edge tangent flow of the render.
* :func:`guide_field_structure`: the guide direction from the structure tensor of the distance
  to the painted lines (no ETF).

Pure functions of images; owns no run or view logic (metrics.py does).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from scipy.ndimage import distance_transform_edt

from ..flow.etf import edge_tangent_flow
from ..flow.orientation import axial_difference, orientation_field
from ..guidance.guidance import LINE_THRESHOLD
from ..scene.color import to_gray

__all__ = ["direction_alignment", "etf_alignment", "guide_field_structure"]


def _alignment_inputs(image, guide_angle, mask) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """numpy or torch inputs of the alignment metrics → float32 image, float32 angles, bool mask."""
    img = torch.as_tensor(np.asarray(image, np.float32) if not torch.is_tensor(image)
                          else image).float()
    ang = torch.as_tensor(np.asarray(guide_angle, np.float32) if not torch.is_tensor(
        guide_angle) else guide_angle).float()
    m = torch.as_tensor(np.asarray(mask, bool) if not torch.is_tensor(mask) else mask).bool()
    return img, ang, m


def direction_alignment(image, guide_angle, mask, sigma: float = 8.0,
                        min_support: float = 0.5) -> dict[str, float]:
    """Axial angle error between the pattern orientation of ``image`` and a guidance field.

    image: (H, W, 3) float RGB in [0, 1] (numpy or torch). guide_angle: (H, W) float radians
    in [0, π) (ETF convention, like :func:`sb_mitsuba.guidance.guidance.contour_fields`).
    mask: (H, W) bool pixels to evaluate (and to take gradients from).
    sigma: tensor integration scale in pixels. Pixels whose normalized-convolution support
    is below ``min_support`` (near the mask border) are not scored.

    Returns a dict of floats: ``mean_deg`` (coherence-weighted mean error, degrees in
    [0, 90]; random ≈ 45), ``median_deg`` (unweighted median), ``unweighted_mean_deg``,
    ``coherence`` (mean coherence), ``pixels`` (number scored). NaNs when nothing is scored.
    """
    with torch.no_grad():
        img, ang, m = _alignment_inputs(image, guide_angle, mask)
        vec, coh, support = orientation_field(to_gray(img[..., :3]), m, sigma)
        theta = torch.remainder(0.5 * torch.atan2(vec[..., 1], vec[..., 0]), math.pi)
        err = torch.rad2deg(axial_difference(theta, ang))
        keep = m & (support >= min_support)
        n = int(keep.sum())
        if n == 0:
            nan = float("nan")
            return {"mean_deg": nan, "median_deg": nan, "unweighted_mean_deg": nan,
                    "coherence": nan, "pixels": 0}
        e, c = err[keep].double(), coh[keep].double()
        wmean = float((e * c).sum() / c.sum()) if float(c.sum()) > 0 else float(e.mean())
        return {"mean_deg": wmean, "median_deg": float(e.median()),
                "unweighted_mean_deg": float(e.mean()), "coherence": float(c.mean()),
                "pixels": n}


def etf_alignment(image, guide_angle, mask, radius: int = 10,
                  iterations: int = 10) -> dict[str, float]:
    """Axial error between the *edge tangent flow* of ``image`` and a guidance field.

    A second estimator of pattern orientation, independent of the structure tensor (which the
    ``wu2019`` baseline optimizes directly): Kang et al.'s ETF with the parameters the paper
    uses to find the flow of patterns in *style* images (radius 10, 10 iterations), errors
    weighted by the normalized gradient magnitude (strong strokes count, faint texture little).

    image: (H, W, 3) float in [0, 1]; guide_angle: (H, W) radians in [0, π); mask: (H, W)
    bool. Returns ``mean_deg`` (magnitude-weighted mean, degrees in [0, 90]; random ≈ 45),
    ``median_deg`` and ``pixels``.
    """
    with torch.no_grad():
        img, ang, m = _alignment_inputs(image, guide_angle, mask)
        # Score only pixels whose 3×3 neighbourhood is foreground: no silhouette gradients.
        inner = F.max_pool2d((~m)[None, None].float(), 3, 1, 1)[0, 0] == 0
        theta, mag = edge_tangent_flow(to_gray(img[..., :3]), radius, iterations, mask=m)
        err = torch.rad2deg(axial_difference(theta, ang))
        keep = inner & (mag > 0)
        n = int(keep.sum())
        if n == 0:
            return {"mean_deg": float("nan"), "median_deg": float("nan"), "pixels": 0}
        e, w = err[keep].double(), mag[keep].double()
        return {"mean_deg": float((e * w).sum() / w.sum()), "median_deg": float(e.median()),
                "pixels": n}


def guide_field_structure(guide, mask, sigma: float = 4.0,
                          threshold: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Guidance direction from the *structure tensor of the distance transform* of the lines.

    A second guide field, computed without the project's ETF: the painted-line pixels
    (``guide < threshold`` inside ``mask``; default
    :data:`~sb_mitsuba.guidance.guidance.LINE_THRESHOLD`)
    → Euclidean distance to the nearest line pixel → the direction of least variation of
    that distance (:func:`orientation_field`, Gaussian ``sigma`` px), i.e. along its iso-lines,
    parallel to the nearest painted line; the doubled-angle tensor is indifferent to the
    gradient flipping sign on the ridges midway between lines.

    guide: (H, W) float in [0, 1]; mask: (H, W) bool. Returns ``(angle (H, W) float32
    radians in [0, π), ETF convention; valid (H, W) bool)`` — valid where the mask is and the
    view has a line.
    """
    g = np.asarray(guide.cpu() if torch.is_tensor(guide) else guide, np.float32)
    m = np.asarray(mask.cpu() if torch.is_tensor(mask) else mask, bool)
    lines = m & (g < (LINE_THRESHOLD if threshold is None else threshold))
    if not lines.any():
        return torch.zeros(g.shape), torch.zeros(g.shape, dtype=torch.bool)
    dist = torch.from_numpy(distance_transform_edt(~lines).astype(np.float32))
    vec, _, _ = orientation_field(dist, torch.from_numpy(m), sigma)
    angle = torch.remainder(0.5 * torch.atan2(vec[..., 1], vec[..., 0]), math.pi)
    return angle.float(), torch.from_numpy(m)
