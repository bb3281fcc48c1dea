"""Pattern orientation of an image from its smoothed structure tensor (differentiable).

Owns :func:`orientation_field`, read by the wu2019 objective, the style dictionary's stroke
check and the metrics, and :func:`axial_difference`; it must not know about runs, views or
losses.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from .etf import sobel

__all__ = ["axial_difference", "orientation_field"]


def axial_difference(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """|a − b| of axial angles (radians, period π; any shapes that broadcast) → radians in
    [0, π/2]."""
    d = torch.remainder(a - b.to(a), math.pi)
    return torch.minimum(d, math.pi - d)


def _gaussian_kernel(sigma: float, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    r = max(1, int(math.ceil(3.0 * sigma)))
    x = torch.arange(-r, r + 1, dtype=dtype, device=device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def _blur(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian blur of (B, C, H, W) with zero padding."""
    r = (k.numel() - 1) // 2
    c = x.shape[1]
    kx = k.view(1, 1, 1, -1).expand(c, 1, 1, -1)
    ky = k.view(1, 1, -1, 1).expand(c, 1, -1, 1)
    x = F.conv2d(F.pad(x, (r, r, 0, 0)), kx, groups=c)
    return F.conv2d(F.pad(x, (0, 0, r, r)), ky, groups=c)


def orientation_field(gray: torch.Tensor, mask: torch.Tensor | None = None,
                      sigma: float = 2.0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pattern orientation from the smoothed structure tensor, differentiable in ``gray``.

    gray: (H, W) or (B, H, W) float. mask: same shape bool or None (all pixels).
    sigma: std (pixels) of the Gaussian that integrates the tensor.

    Gradients are Sobel (replicate padding); a gradient counts only where its whole 3×3
    stencil lies inside the mask (so the silhouette against the background is never seen), and
    the Gaussian smoothing is a normalized convolution over those pixels.

    Returns (vec, coherence, support), shaped like gray with vec having a trailing axis of 2:
      vec (…, 2): the doubled-angle vector (cos 2θ, sin 2θ) of the direction of *least*
        variation θ (along stripes), scaled by a soft coherence
        √(a² + b²)/√(a² + b² + ε²) ∈ [0, 1) (a = J11 − J22, b = 2 J12, ε = 1e-3 × the mean
        tensor trace), so flat regions get ~0 instead of a noisy unit vector; angles follow
        the ETF convention (from +x = columns towards +y = rows, downwards);
      coherence: (λ₁ − λ₂)/(λ₁ + λ₂) in [0, 1] (0 where undefined);
      support: the normalized-convolution weight in [0, 1] (≈ 1 deep inside the mask).
    """
    g = gray[None] if gray.ndim == 2 else gray
    if mask is None:
        m = torch.ones_like(g, dtype=torch.bool)
    else:
        m = (mask[None] if mask.ndim == 2 else mask).to(g.device).bool()
    gx, gy = sobel(g)
    gx, gy = gx[:, None], gy[:, None]
    inner = -F.max_pool2d(-(m[:, None].to(g.dtype)), 3, 1, 1)  # erosion by the 3×3 stencil
    w = inner
    k = _gaussian_kernel(sigma, g.dtype, g.device)
    prods = torch.cat([gx * gx * w, gx * gy * w, gy * gy * w, w], dim=1)
    s = _blur(prods, k)
    support = s[:, 3]
    den = support.clamp_min(1e-6)
    j11, j12, j22 = s[:, 0] / den, s[:, 1] / den, s[:, 2] / den
    a, b = j11 - j22, 2.0 * j12
    trace = j11 + j22
    eps = 1e-3 * (trace * m).sum().detach() / m.sum().clamp_min(1)
    mag2 = a * a + b * b
    scale = torch.rsqrt(mag2 + eps * eps + 1e-30)
    # Least variation is perpendicular to the dominant gradient: doubled angle flips sign.
    vec = torch.stack([-a * scale, -b * scale], dim=-1)
    coherence = torch.sqrt(mag2 + 1e-30) / (trace + 1e-12)
    coherence = torch.where(trace > 1e-12, coherence.clamp(0, 1), torch.zeros_like(trace))
    if gray.ndim == 2:
        return vec[0], coherence[0], support[0]
    return vec, coherence, support

