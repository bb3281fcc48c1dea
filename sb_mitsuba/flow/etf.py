"""Edge tangent flow (Kang, Lee & Chui 2007, "Coherent line drawing") and angle sets (paper §3.1).

The flow starts from the Sobel gradient rotated by 90° and is smoothed ``iterations`` times with

    t'(x) = (1/k) Σ_{y ∈ Ω_r(x)} φ(x, y) t(y) w_s(x, y) w_m(x, y) w_d(x, y)

    w_s = 1 if ‖x − y‖ < r else 0            (circular kernel; Kang uses a strict "<")
    w_m = (1 + tanh(ĝ(y) − ĝ(x))) / 2        (η = 1)
    w_d = |t(x)·t(y)|,  φ = sign(t(x)·t(y))

followed by normalisation of t' to unit length. The result is returned as an axial angle in [0, π).

Implementation (``method="fft"``, the default) computes the same filter, not a cheaper variant of
it (e.g. no separable FDoG-style passes): since ``φ w_d = t(x)·t(y)``,

    t'(x) ∝ Σ_y w_m(x, y) (t(y) t(y)ᵀ) t(x) = A(x) t(x),   A(x) = Σ_y w_m(x, y) M(y),  M = t tᵀ.

``w_m`` depends on both ĝ(x) and ĝ(y), so ``A`` is not a plain convolution; we split the smooth
kernel ``(1 + tanh(u − v)) / 2`` on [0, 1]² into a rank-K sum ``Σ_k p_k(u) q_k(v)`` (SVD of its
Chebyshev interpolant, K = 5; max error 9e-7, the level of float32 FFT round-off). Then
``A(x) = Σ_k q_k(ĝ(x)) · (disk ∗ (p_k(ĝ) M))(x)`` — 3·K disk convolutions per iteration, done with
FFTs. The only approximation is that 9e-7 on the weights; the cost is independent of the radius.
For a small disk (r ≤ 6, e.g. the contour fields' r = 5) the same 3·K convolutions are done
directly instead, one depthwise conv2d per image on channels-last planes: fewer operations than
the FFT pair, and an image's result is the same bits alone or in any batch.
``method="direct"`` loops over the disk offsets with the literal formula; it is the reference the
tests compare against (angles agree to < 1e-3 rad).

Departures / choices not fixed by Kang 2007:
* Sobel uses replicate padding at the image border (zero padding would invent border edges); the
  smoothing ignores out-of-image neighbours (they contribute nothing).
* Pixels with a zero gradient (|∇| ≤ 1e-6 · max|gray|, i.e. zero up to float32 rounding) have
  t = 0 and, as in Kang's formula (w_d = 0), stay 0; their returned angle is 0 and their magnitude
  is 0, so callers can detect them (``magnitude == 0``).
* ĝ is normalised by its maximum over the mask (per image); ĝ = 0 outside the mask.

Owns the edge tangent flow, angle sets and the one Sobel; it must not know about views,
scenes or styles.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import torch

from ..config import n_angle_sets

__all__ = ["angle_sets", "edge_tangent_flow", "flow_norms", "flow_reach", "set_angles"]

# Rank of the separable split of w_m and number of Chebyshev nodes it is built from.
_WM_RANK = 5
_WM_NODES = 16
# Gradient magnitudes up to this times the image's max |value| count as zero (rounding noise).
_ZERO_GRADIENT = 1e-6
# Largest radius whose disk convolutions are direct (spatial) rather than FFTs: a (2r − 1)² disk
# of r ≤ 6 costs fewer operations than the FFT pair (measured at 512²: r = 5 is 2.2× faster).
_SPATIAL_MAX_RADIUS = 6
# Bound on B·H·W pixels processed at once by the FFT method (peak memory ≈ 150 bytes per pixel).
_CHUNK_PIXELS = 1 << 20


# --------------------------------------------------------------------------------------------
# Angle sets
# --------------------------------------------------------------------------------------------


def angle_sets(angle: torch.Tensor, tau_deg: float = 5.0) -> torch.Tensor:
    """Discretise axial angles into sets of width τ (paper §3.1).

    angle: any shape, float angles in radians (taken modulo π).
    Returns int64 tensor of the same shape (same device) with set index in [0, 180/τ): set 0 is
    [180° − τ/2, 180°) ∪ [0°, τ/2), set k is [kτ − τ/2, kτ + τ/2).
    """
    n = n_angle_sets(tau_deg)
    angle = torch.as_tensor(angle)
    # float64 so that e.g. 2.5° (float32 radians) does not slide across a set border by rounding.
    deg = torch.rad2deg(angle.to(torch.float64))
    idx = torch.floor((deg + 0.5 * tau_deg) / tau_deg).to(torch.int64)
    return torch.remainder(idx, n)


def set_angles(tau_deg: float) -> torch.Tensor:
    """(180/τ,) float32 centre angle kτ of each set k, in radians in [0, π)."""
    n = n_angle_sets(tau_deg)
    return torch.deg2rad(torch.arange(n, dtype=torch.float64) * tau_deg).to(torch.float32)


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _disk_offsets(radius: int) -> list[tuple[int, int]]:
    """Integer offsets (dy, dx) with dy² + dx² < r² (Kang's w_s)."""
    return [
        (dy, dx)
        for dy in range(-radius, radius + 1)
        for dx in range(-radius, radius + 1)
        if dy * dy + dx * dx < radius * radius
    ]


def sobel(img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, H, W) float → (gx, gy), Sobel derivatives / 8 along columns (+x) and rows (+y),
    replicate padding: the one Sobel of the package (ETF here, orientation.py).

    Each image is convolved on its own with two single-channel kernels: oneDNN picks its
    algorithm by batch size and channel count, so this makes the result of an image the same
    bits whatever batch it comes in (tests/test_etf.py, tests/test_reproducible.py).
    """
    k = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]],
                     dtype=img.dtype, device=img.device) / 8.0
    kx, ky = k.view(1, 1, 3, 3), k.T.contiguous().view(1, 1, 3, 3)
    gxs, gys = [], []
    for one in img:
        padded = torch.nn.functional.pad(one[None, None], (1, 1, 1, 1), mode="replicate")
        gxs.append(torch.nn.functional.conv2d(padded, kx)[0, 0])
        gys.append(torch.nn.functional.conv2d(padded, ky)[0, 0])
    return torch.stack(gxs), torch.stack(gys)


@lru_cache(maxsize=4)
def _wm_split(rank: int = _WM_RANK, nodes: int = _WM_NODES) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev coefficients (nodes, rank) of p_k(u) and q_k(v), float64.

    (1 + tanh(u − v)) / 2 ≈ Σ_k p_k(u) q_k(v) on [0, 1]², with p_k(u) = Σ_i P[i, k] T_i(2u − 1).
    """
    s = np.cos(np.pi * (np.arange(nodes) + 0.5) / nodes)  # Chebyshev nodes in [-1, 1]
    x = (s + 1) / 2
    f = (1 + np.tanh(x[:, None] - x[None, :])) / 2  # f[i, j] = w(u = x_i, v = x_j)
    u, sv, vt = np.linalg.svd(f)
    vander = np.polynomial.chebyshev.chebvander(s, nodes - 1)  # (nodes, nodes)
    pu = np.linalg.solve(vander, u[:, :rank] * np.sqrt(sv[:rank]))
    qv = np.linalg.solve(vander, vt[:rank].T * np.sqrt(sv[:rank]))
    return pu, qv


def _chebyshev_basis(g: torch.Tensor, n: int) -> torch.Tensor:
    """(B, H, W) values in [0, 1] → (B, n, H, W) T_i(2g − 1), by the stable recurrence."""
    s = 2 * g - 1
    basis = [torch.ones_like(s), s]
    for _ in range(2, n):
        basis.append(2 * s * basis[-1] - basis[-2])
    return torch.stack(basis[:n], dim=1)


def _fft_len(n: int) -> int:
    """Smallest even 11-smooth length ≥ n (pocketfft has fast radix-2/3/5/7/11 passes)."""
    m = n + (n % 2)
    while True:
        r = m
        for f in (2, 3, 5, 7, 11):
            while r % f == 0:
                r //= f
        if r == 1:
            return m
        m += 2


def _disk_spectrum(radius: int, hp: int, wp: int, device: torch.device) -> torch.Tensor:
    """rfft2 of the disk kernel, wrapped so its centre is at (0, 0); (hp, wp // 2 + 1) complex."""
    ker = torch.zeros(hp, wp, dtype=torch.float32)
    for dy, dx in _disk_offsets(radius):
        ker[dy % hp, dx % wp] = 1.0
    return torch.fft.rfft2(ker.to(device))


def _normalize(tx: torch.Tensor, ty: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    n = torch.sqrt(tx * tx + ty * ty)
    inv = torch.where(n > 0, 1.0 / n.clamp_min(1e-30), torch.zeros_like(n))
    return tx * inv, ty * inv


# --------------------------------------------------------------------------------------------
# Smoothing rounds
# --------------------------------------------------------------------------------------------


def _wm_planes(ghat: torch.Tensor, fg: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """ĝ (B, H, W), fg bool → (p, q) (B, K, H, W) float32: p_k(ĝ) (0 off-mask) and q_k(ĝ)."""
    pu, qv = _wm_split()
    basis = _chebyshev_basis(ghat, pu.shape[0])  # (B, n, H, W)
    pu_t = torch.as_tensor(pu, dtype=torch.float32, device=ghat.device)
    qv_t = torch.as_tensor(qv, dtype=torch.float32, device=ghat.device)
    p = torch.einsum("bnhw,nk->bkhw", basis, pu_t) * fg[:, None]
    q = torch.einsum("bnhw,nk->bkhw", basis, qv_t)
    return p, q


def _smooth_fft(tx, ty, ghat, fg, radius: int, iterations: int):
    """All inputs (B, H, W); fg bool. Returns smoothed unit (tx, ty); background keeps its input.

    The rank-K rewrite with its disk convolutions done by FFT (radius > _SPATIAL_MAX_RADIUS).
    """
    b, h, w = tx.shape
    hp, wp = _fft_len(h + radius), _fft_len(w + radius)  # ≥ size + r: no wrap-around
    spec = _disk_spectrum(radius, hp, wp, tx.device)
    p, q = _wm_planes(ghat, fg)
    tx0, ty0 = tx, ty
    for _ in range(iterations):
        cx, cy = tx * fg, ty * fg  # background neither contributes ...
        m = torch.stack([cx * cx, cx * cy, cy * cy], dim=1)  # (B, 3, H, W)
        a = torch.zeros_like(m)
        # One rank-1 term at a time: keeps temporaries small (B·3 planes) so the allocator reuses
        # them instead of mapping fresh pages every round (that cost more than the FFTs).
        for k in range(p.shape[1]):
            spec_k = torch.fft.rfft2(m * p[:, k, None], s=(hp, wp)).mul_(spec)
            conv = torch.fft.irfft2(spec_k, s=(hp, wp))[..., :h, :w]
            a.addcmul_(conv, q[:, k, None])
        nx = a[:, 0] * tx + a[:, 1] * ty
        ny = a[:, 1] * tx + a[:, 2] * ty
        nx, ny = _normalize(nx, ny)
        tx = torch.where(fg, nx, tx0)  # ... nor is updated
        ty = torch.where(fg, ny, ty0)
    return tx, ty


def _disk_kernel(radius: int, channels: int, device: torch.device) -> torch.Tensor:
    """(channels, 1, 2r − 1, 2r − 1) float32 depthwise conv2d weight of the disk (Kang's w_s)."""
    ker = torch.zeros(2 * radius - 1, 2 * radius - 1, dtype=torch.float32)
    for dy, dx in _disk_offsets(radius):
        ker[dy + radius - 1, dx + radius - 1] = 1.0
    return ker.expand(channels, 1, -1, -1).contiguous().to(device)


def _smooth_spatial(tx, ty, ghat, fg, radius: int, iterations: int):
    """As :func:`_smooth_fft`, the disk convolutions done directly (radius ≤ _SPATIAL_MAX_RADIUS).

    Per image, channels last: the 3·K planes p_k·M_c of a pixel are contiguous, one depthwise
    conv2d convolves them all (oneDNN's NHWC depthwise kernel, ~3× its NCHW one), and one image
    per call keeps an image's result the same bits whatever batch it comes in (as :func:`sobel`).
    """
    outs = []
    for i in range(tx.shape[0]):
        outs.append(_smooth_spatial_one(tx[i], ty[i], ghat[i:i + 1], fg[i], radius, iterations))
    return torch.stack([o[0] for o in outs]), torch.stack([o[1] for o in outs])


def _smooth_spatial_one(tx, ty, ghat, fg, radius: int, iterations: int):
    """tx, ty, fg (H, W); ghat (1, H, W). Returns the smoothed (tx, ty), (H, W) each."""
    h, w = tx.shape
    p, q = _wm_planes(ghat, fg[None])
    rank = p.shape[1]
    # (H, W, 3, K): p_k repeated for each of the 3 planes of M, so that the products below
    # broadcast M along the innermost axis (vectorised; ~2× the other order)
    p = p[0].permute(1, 2, 0)[:, :, None, :].expand(h, w, 3, rank).contiguous()
    q = q[0].permute(1, 2, 0).contiguous()  # (H, W, K)
    weight = _disk_kernel(radius, 3 * rank, tx.device)
    tx0, ty0 = tx, ty
    for _ in range(iterations):
        cx, cy = tx * fg, ty * fg  # background neither contributes ...
        m = torch.stack([cx * cx, cx * cy, cy * cy], dim=-1)  # (H, W, 3)
        pm = (p * m[..., None]).view(1, h, w, 3 * rank)  # (1, H, W, 3K): p_k M_c at 3c + k
        conv = torch.nn.functional.conv2d(pm.permute(0, 3, 1, 2), weight, padding=radius - 1,
                                          groups=3 * rank)  # (1, 3K, H, W) channels-last
        conv = conv.permute(0, 2, 3, 1).view(h, w, 3, rank)
        a = conv[..., 0] * q[:, :, 0, None]  # (H, W, 3); term by term (3× a .sum over k)
        for k in range(1, rank):
            a.addcmul_(conv[..., k], q[:, :, k, None])
        nx = a[..., 0] * tx + a[..., 1] * ty
        ny = a[..., 1] * tx + a[..., 2] * ty
        nx, ny = _normalize(nx, ny)
        tx = torch.where(fg, nx, tx0)  # ... nor is updated
        ty = torch.where(fg, ny, ty0)
    return tx, ty


def _smooth_direct(tx, ty, ghat, fg, radius: int, iterations: int):
    """Literal Kang 2007 sum over the disk offsets (reference implementation; slow)."""
    b, h, w = tx.shape
    r = radius
    tx0, ty0 = tx, ty
    gpad = torch.nn.functional.pad(ghat, (r, r, r, r))
    for _ in range(iterations):
        txp = torch.nn.functional.pad(tx * fg, (r, r, r, r))  # out-of-image / off-mask: t = 0
        typ = torch.nn.functional.pad(ty * fg, (r, r, r, r))
        ax = torch.zeros_like(tx)
        ay = torch.zeros_like(ty)
        for dy, dx in _disk_offsets(r):
            sl = (slice(None), slice(r + dy, r + dy + h), slice(r + dx, r + dx + w))
            yx, yy, gy = txp[sl], typ[sl], gpad[sl]
            dot = tx * yx + ty * yy
            phi = torch.sign(dot)
            wd = dot.abs()
            wm = 0.5 * (1 + torch.tanh(gy - ghat))
            wgt = phi * wm * wd
            ax += wgt * yx
            ay += wgt * yy
        ax, ay = _normalize(ax, ay)
        tx = torch.where(fg, ax, tx0)
        ty = torch.where(fg, ay, ty0)
    return tx, ty


# --------------------------------------------------------------------------------------------
# Public entry point
# --------------------------------------------------------------------------------------------


def edge_tangent_flow(
    gray,
    radius: int = 10,
    iterations: int = 10,
    mask=None,
    *,
    method: str = "fft",
    norms: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Edge tangent flow of Kang et al. 2007.

    gray: (H, W) or (B, H, W) float in [0, 1], numpy or torch (a torch input keeps its device;
        numpy runs on the CPU). mask: same shape bool or None (all pixels). Pixels outside the mask
        neither contribute to nor are updated by the smoothing (they keep the initial tangent);
        the Sobel gradient itself is taken on ``gray`` as given, so give the background sensible
        values (e.g. a continuation of the foreground).
    radius: kernel radius r ≥ 1 (neighbours with ‖x − y‖ < r). iterations: smoothing rounds ≥ 0.
    method: "fft" (default, exact rewrite, see module doc) or "direct" (literal per-offset sum).
    norms: (B,) maxima from :func:`flow_norms` of the images ``gray`` was cropped from (default:
        ``gray``'s own): the flow of a crop is then its image's away from the crop's border.
    Returns (angle, magnitude): angle float32 in [0, π), measured from the +x (column) axis towards
    +y (row, downwards), same shape as gray; magnitude float32 in [0, 1] (Sobel gradient magnitude
    normalised by its maximum over the mask; 0 outside the mask). Pixels with zero gradient have
    angle 0 and magnitude 0.
    """
    if radius < 1:
        raise ValueError(f"radius must be >= 1, got {radius}")
    if iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {iterations}")
    if method not in ("fft", "direct"):
        raise ValueError(f"method must be 'fft' or 'direct', got {method!r}")
    img = torch.as_tensor(gray).to(torch.float32)
    single = img.ndim == 2
    if img.ndim not in (2, 3):
        raise ValueError(f"gray must be (H, W) or (B, H, W), got shape {tuple(img.shape)}")
    if single:
        img = img[None]
    if mask is None:
        fg = torch.ones(img.shape, dtype=torch.bool, device=img.device)
    else:
        fg = torch.as_tensor(mask).to(device=img.device, dtype=torch.bool)
        fg = fg[None] if fg.ndim == 2 else fg
        if fg.shape != img.shape:
            raise ValueError(f"mask shape {tuple(fg.shape)} != gray shape {tuple(img.shape)}")

    b, h, w = img.shape
    step = max(1, _CHUNK_PIXELS // (h * w)) if method == "fft" else b
    angles, mags = [], []
    for s in range(0, b, step):
        part = None if norms is None else (torch.as_tensor(norms[0])[s : s + step],
                                            torch.as_tensor(norms[1])[s : s + step])
        a, m = _etf_chunk(img[s : s + step], fg[s : s + step], radius, iterations, method, part)
        angles.append(a)
        mags.append(m)
    angle = torch.cat(angles)
    mag = torch.cat(mags)
    if single:
        angle, mag = angle[0], mag[0]
    return angle, mag


def _gradients(img, fg, scale):
    """Sobel (gx, gy, |∇|·fg) of (B, H, W) ``img``, zero where |∇| ≤ _ZERO_GRADIENT · ``scale``
    ((B, 1, 1)): gradients at float32 rounding level (e.g. 1e-7 on a symmetric ridge instead
    of 0) have a meaningless direction, so they count as exactly zero (t = 0, ĝ = 0)."""
    gx, gy = sobel(img)
    gmag = torch.sqrt(gx * gx + gy * gy) * fg
    flat = gmag <= _ZERO_GRADIENT * scale
    zero = torch.zeros_like(gmag)
    return torch.where(flat, zero, gx), torch.where(flat, zero, gy), torch.where(flat, zero, gmag)


def flow_norms(gray, mask=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The two per-image maxima :func:`edge_tangent_flow` normalises by, (B,) float32 each:
    max |gray| (the zero-gradient threshold's scale) and the largest Sobel gradient magnitude
    over the mask (ĝ's). ``gray`` (B, H, W), ``mask`` (B, H, W) bool or None. Pass them as
    ``norms`` to compute the flow on a crop of these images: inside it, farther than
    :func:`flow_reach` from the crop's border, the flow is the whole image's."""
    img = torch.as_tensor(gray).to(torch.float32)
    fg = torch.ones_like(img, dtype=torch.bool) if mask is None else torch.as_tensor(mask)
    scale = img.abs().flatten(1).amax(dim=1)
    _, _, gmag = _gradients(img, fg.to(img.device), scale[:, None, None])
    return scale, gmag.flatten(1).amax(dim=1)


def flow_reach(radius: int, iterations: int) -> int:
    """Pixels from a crop's border within which its flow can differ from the whole image's:
    the Sobel's one pixel, then each smoothing round reaches radius − 1 pixels further."""
    return 1 + iterations * (radius - 1)


def _etf_chunk(img, fg, radius, iterations, method, norms=None):
    if norms is None:
        scale = img.abs().flatten(1).amax(dim=1)[:, None, None]
    else:
        scale = torch.as_tensor(norms[0], dtype=torch.float32).to(img.device)[:, None, None]
    gx, gy, gmag = _gradients(img, fg, scale)
    gmax = (gmag.flatten(1).amax(dim=1) if norms is None
            else torch.as_tensor(norms[1], dtype=torch.float32).to(img.device))
    gmax = gmax.clamp_min(1e-30)[:, None, None]
    ghat = (gmag / gmax).clamp(0, 1)
    tx, ty = _normalize(-gy, gx)  # gradient rotated by 90°
    if method == "direct":
        smooth = _smooth_direct
    else:
        smooth = _smooth_spatial if radius <= _SPATIAL_MAX_RADIUS else _smooth_fft
    tx, ty = smooth(tx, ty, ghat, fg, radius, iterations)
    angle = torch.remainder(torch.atan2(ty, tx), math.pi)
    angle = torch.where(angle >= math.pi, torch.zeros_like(angle), angle).to(torch.float32)
    return angle, ghat.to(torch.float32)
