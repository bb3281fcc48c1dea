"""Rotating a style image and its per-pixel labels onto an expanded canvas, and reading
labels and masks on the canvas's feature-cell grid (paper §3.2: the rotated style images).

Pure geometry on tensors, for the style dictionary (dictionary.py); it must not compute
features or angle sets.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = ["cell_labels", "cell_mask", "rotate_image", "rotated_canvas_size"]


def rotated_canvas_size(h: int, w: int, theta_deg: float) -> tuple[int, int]:
    """(H', W') of the smallest canvas holding an h×w image rotated by θ."""
    c, s = abs(math.cos(math.radians(theta_deg))), abs(math.sin(math.radians(theta_deg)))
    return (max(1, math.ceil(h * c + w * s - 1e-6)), max(1, math.ceil(w * c + h * s - 1e-6)))


def rotate_image(x: torch.Tensor, theta_deg: float, mode: str = "bilinear",
                 size: tuple[int, int] | None = None) -> torch.Tensor:
    """Rotate (C, H, W) by θ counter-clockwise on screen onto an expanded canvas (C, H', W').

    Pixel centres are rotated about the image centre; samples outside the source are 0.
    ``mode`` is grid_sample's ("bilinear" or "nearest"). θ = 0 returns ``x`` unchanged.
    Channels are resampled independently: maps stacked into one call get the values that
    one call each would give.
    """
    c, h, w = x.shape
    hh, ww = size or rotated_canvas_size(h, w, theta_deg)
    if theta_deg % 360 == 0 and (hh, ww) == (h, w):
        return x
    t = math.radians(theta_deg)
    ct, st = math.cos(t), math.sin(t)
    dev = x.device
    v_, u_ = torch.meshgrid(torch.arange(hh, device=dev, dtype=torch.float64) - (hh - 1) / 2,
                            torch.arange(ww, device=dev, dtype=torch.float64) - (ww - 1) / 2,
                            indexing="ij")
    # inverse of the forward map u' = u cosθ + v sinθ, v' = −u sinθ + v cosθ (y down)
    u = u_ * ct - v_ * st
    v = u_ * st + v_ * ct
    gx = u / max((w - 1) / 2, 0.5) if w > 1 else u * 0
    gy = v / max((h - 1) / 2, 0.5) if h > 1 else v * 0
    grid = torch.stack([gx, gy], -1).to(x.dtype)[None]
    return F.grid_sample(x[None], grid, mode=mode, padding_mode="zeros", align_corners=True)[0]


def cell_labels(labels: torch.Tensor, cells: tuple[int, int]) -> torch.Tensor:
    """Integer labels (H, W) → (h, w): the label of the pixel under each feature cell's centre.

    The hypercolumns resize every layer to (h, w) = (H//d, W//d) with half-pixel centres, so
    cell i samples the image at (i + ½)·H/h − ½; when H is not a multiple of d that drifts
    from the block centre d·i + d/2 by up to (H mod d)/2 pixels at the far edge, and a label
    taken at the block centre would belong to another feature. Equal to
    ``features.feature_grid_labels`` when H = d·h.
    """
    hh, ww = labels.shape[-2:]
    h, w = cells
    dev = labels.device
    rows = ((torch.arange(h, device=dev) + 0.5) * (hh / h)).floor().long().clamp_max(hh - 1)
    cols = ((torch.arange(w, device=dev) + 0.5) * (ww / w)).floor().long().clamp_max(ww - 1)
    return labels[rows][:, cols]


def cell_mask(mask: torch.Tensor, cells: tuple[int, int]) -> torch.Tensor:
    """Bool mask (H, W) → (h, w): True where every pixel of the cell's bin
    [⌊i·H/h⌋, ⌈(i+1)·H/h⌉) is True (adaptive pooling bins; the d×d blocks of
    ``features.feature_grid_mask`` when H = d·h)."""
    bad = F.adaptive_max_pool2d((~mask.bool()).float()[None, None], cells)[0, 0]
    return bad < 0.5
