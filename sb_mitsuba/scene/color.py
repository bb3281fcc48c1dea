"""Colour matching of the texture to the style (paper §3.4, as in ARF, Zhang et al. 2022).

An affine map x ↦ A x + b with A = Σ_dst^{1/2} Σ_src^{-1/2} (symmetric square roots by
eigendecomposition) gives A·src + b the mean and covariance of dst exactly. Computed in
float64. Covariance eigenvalues are clamped to ≥ ``eps`` (1e-6 by default, i.e. a standard
deviation of 1e-3 on the [0, 1] scale) so singular covariances (flat or grey textures) do not
blow up: directions without variance in src stay flat instead of being amplified from noise.
The result is clipped to [0, 1] (as ARF does), which alters the statistics of texels pushed
out of gamut; without clipping they match exactly.

Owns colour conversions (the one ``to_gray``) and colour matching; it must not read files.
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import InputError

#: Rec. 601 luma weights of R, G, B.
LUMA = (0.299, 0.587, 0.114)


def to_gray(rgb):
    """(…, 3) RGB → (…) Rec. 601 luma, the one grey conversion of the package.

    torch in → torch out (same dtype and device, differentiable); numpy in → float32 numpy.
    """
    if torch.is_tensor(rgb):
        return rgb @ torch.tensor(LUMA, dtype=rgb.dtype, device=rgb.device)
    return np.asarray(rgb).astype(np.float32) @ np.array(LUMA, dtype=np.float32)


def _sqrtm(cov: torch.Tensor, eps: float, inverse: bool = False) -> torch.Tensor:
    """Symmetric (inverse) square root of a (3, 3) covariance, eigenvalues clamped to ≥ eps."""
    w, v = torch.linalg.eigh(cov)
    w = w.clamp_min(eps)
    s = w.rsqrt() if inverse else w.sqrt()
    return (v * s) @ v.T


def color_transfer_matrix(src, dst, eps: float = 1e-6) -> tuple[torch.Tensor, torch.Tensor]:
    """A (3, 3), b (3,) float64 such that A·src + b has dst's mean and covariance.

    src (N, 3), dst (M, 3) float colours (numpy or torch); population covariances (÷N).
    """
    src = torch.as_tensor(src).to(torch.float64).reshape(-1, 3)
    dst = torch.as_tensor(dst).to(torch.float64).reshape(-1, 3).to(src.device)
    if src.shape[0] == 0 or dst.shape[0] == 0:
        raise InputError("colour matching needs at least one source and one style pixel")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    cs = (src - mu_s).T @ (src - mu_s) / src.shape[0]
    cd = (dst - mu_d).T @ (dst - mu_d) / dst.shape[0]
    a = _sqrtm(cd, eps) @ _sqrtm(cs, eps, inverse=True)
    return a, mu_d - a @ mu_s


def _to_torch(x) -> tuple[torch.Tensor, bool]:
    if isinstance(x, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(x)), True
    return torch.as_tensor(x), False


def _apply(tex: torch.Tensor, fit: torch.Tensor, dest: torch.Tensor, style_pixels,
           clip: bool) -> None:
    """Fit the map on the ``fit`` texels, apply it to the ``dest`` texels (in place)."""
    if not bool(fit.any()):
        return
    a, b = color_transfer_matrix(tex[fit], style_pixels)
    a, b = a.to(tex.device), b.to(tex.device)
    y = tex[dest].to(torch.float64) @ a.T + b
    tex[dest] = (y.clamp(0, 1) if clip else y).to(tex.dtype)


def match_colors(texture, used, style_pixels, *, clip: bool = True):
    """Match the colour statistics of the used texels to the style's; map every texel.

    texture (H, W, 3) float RGB in [0, 1]; used (H, W) bool (texels the renderer may sample);
    style_pixels (M, 3) float RGB (e.g. the style image's, or its partial-mask pixels).
    The map is fitted on the used texels only (so their statistics equal the style's) and
    applied to every texel: texels no view's pixel centre reaches (a chart's underside, a
    crease, the gutter) are still touched by sub-pixel samples, bilinear taps and the seam
    term, and a viewer's mipmaps; left in the original colours they showed as patches of
    them (bob's yellow at the neck and under the body). Returns (H, W, 3), same type
    (numpy/torch) and dtype as ``texture``, clipped to [0, 1] unless ``clip=False``.
    """
    tex, was_np = _to_torch(texture)
    used_t = _to_torch(used)[0].to(tex.device).bool()
    out = tex.clone()
    _apply(out, used_t, torch.ones_like(used_t), style_pixels, clip)
    return out.numpy() if was_np else out


def match_colors_regions(texture, used, region, style_pixels: list, *, clip: bool = True):
    """Per-region colour matching for multiple styles (paper §3.6).

    region (H, W) int64: style index per texel, −1 for none. The map of style s is fitted
    on the used texels of region s and applied to every texel of region s (as
    ``match_colors`` does); texels of region −1 are untouched.
    """
    tex, was_np = _to_torch(texture)
    used_t = _to_torch(used)[0].to(tex.device).bool()
    reg = _to_torch(region)[0].to(tex.device).long()
    out = tex.clone()
    for s, pix in enumerate(style_pixels):
        _apply(out, used_t & (reg == s), reg == s, pix, clip)
    return out.numpy() if was_np else out
