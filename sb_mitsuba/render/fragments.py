"""Precomputed fragments (paper §3.7): per view, the texture coordinate of every pixel centre.

Fragments are rendered once with the ``sb_fragments`` integrator (1 sample at the pixel
centre, box filter) and reused for every optimization step, for sampling the guidance and
style-mask textures, and for the used-texel mask.

Storage: UVs as 16-bit fixed point over [-0.5, 1.5) (3e-5 UV units, 0.06 texel at 2048²;
float16 would be off by up to a texel near u = 1 at 2048²) plus a bit-packed coverage mask:
4.1 bytes per pixel, 258 MiB in memory for the paper's 250 views at 512²; the cache file
is compressed (most pixels are background). Supersampled renders (``Config.supersample`` k)
add the fragments of a k·R film per scale, k² times that: 1.3 GiB more for the paper's two
scales at k = 2 (250 views, 512² and 1024² films), 83 MiB for ``--preset preview`` (64 views,
256² and 512²).

Owns the fragments, their cache file and batched lookups through them; it must not
compute guidance or losses.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .. import __version__
from ..cache import CorruptCacheError, load_arrays, load_or_build, save_arrays
from ..scene.mesh import MeshData
from ..scene.views import Views
from .render import BACKGROUND, TextureRenderer, render_from_fragments, used_texel_mask

_UV_LO, _UV_SPAN = -0.5, 2.0
FORMAT_VERSION = 2  # 2: checked files (cache.py)


def quantize_uv(uv: np.ndarray) -> np.ndarray:
    """float UVs → uint16 fixed point over [-0.5, 1.5) (clamped)."""
    q = np.round((np.asarray(uv, np.float64) - _UV_LO) / _UV_SPAN * 65535.0)
    return np.clip(q, 0, 65535).astype(np.uint16)


def dequantize_uv(q: np.ndarray | torch.Tensor) -> torch.Tensor:
    """uint16 fixed point → float32 UVs (torch)."""
    q = torch.as_tensor(np.asarray(q).astype(np.int32) if isinstance(q, np.ndarray) else q)
    return q.float() * (_UV_SPAN / 65535.0) + _UV_LO


@dataclass
class Fragments:
    """Fragments of ``V`` views at resolution ``R``.

    Attributes:
        uv_q: ``(V, R, R, 2)`` uint16 fixed-point UVs (0 where not covered).
        mask_bits: ``(V, R*R/8)`` uint8 bit-packed coverage (pixel covered by the mesh).
        resolution: ``R``.
    """

    uv_q: np.ndarray
    mask_bits: np.ndarray
    resolution: int

    def __len__(self) -> int:
        return len(self.uv_q)

    @property
    def nbytes(self) -> int:
        return int(self.uv_q.nbytes + self.mask_bits.nbytes)

    def uv(self, i: int) -> torch.Tensor:
        """``(R, R, 2)`` float32 UVs of view ``i``."""
        return dequantize_uv(self.uv_q[i])

    def mask(self, i: int) -> torch.Tensor:
        """``(R, R)`` bool coverage of view ``i``."""
        r = self.resolution
        bits = np.unpackbits(self.mask_bits[i], count=r * r)
        return torch.from_numpy(bits.reshape(r, r).astype(bool))

    def masks(self) -> torch.Tensor:
        """``(V, R, R)`` bool coverage of all views."""
        r = self.resolution
        bits = np.unpackbits(self.mask_bits, axis=1, count=r * r)
        return torch.from_numpy(bits.reshape(-1, r, r).astype(bool))

    def render(self, texture, background: float = BACKGROUND,
               views: list[int] | np.ndarray | None = None, *, filter_type: str = "bilinear",
               wrap_mode: str = "repeat") -> torch.Tensor:
        """Unlit renders of ``texture`` (H, W, C) float in [0, 1] (numpy or torch) through the
        fragments of ``views`` (default: all) → ``(N, R, R, C)`` float32 on the texture's
        device, ``background`` off the mesh (the batched lookup behind every preview);
        ``filter_type``/``wrap_mode``: the scene's bitmap lookup (``SceneInput.sampling``)."""
        t = (texture if torch.is_tensor(texture)
             else torch.from_numpy(np.ascontiguousarray(texture, np.float32)))
        idx = range(len(self)) if views is None else [int(i) for i in views]
        return torch.stack([render_from_fragments(t, self.uv(i).to(t.device),
                                                  self.mask(i).to(t.device), background,
                                                  filter_type=filter_type, wrap_mode=wrap_mode)
                            for i in idx])

    def view_counts(self, h: int, w: int, *, filter_type: str = "bilinear",
                    wrap_mode: str = "repeat") -> np.ndarray:
        """``(h, w)`` int32: how many views' lookups (with the scene's ``filter_type`` and
        ``wrap_mode``) touch each texel; 0 = unused."""
        counts = np.zeros((h, w), np.int32)
        for i in range(len(self)):
            counts += used_texel_mask(self.uv(i), self.mask(i), h, w, filter_type=filter_type,
                                      wrap_mode=wrap_mode)
        return counts

    def used_texels(self, h: int, w: int, *, filter_type: str = "bilinear",
                    wrap_mode: str = "repeat") -> np.ndarray:
        """``(h, w)`` bool: texels that any view's lookups touch (:meth:`view_counts` > 0)."""
        return self.view_counts(h, w, filter_type=filter_type, wrap_mode=wrap_mode) > 0

    def save(self, path: str | Path) -> None:
        """A checked cache file (:func:`sb_mitsuba.cache.save_arrays`), written atomically."""
        save_arrays(path, compressed=True, uv_q=self.uv_q, mask_bits=self.mask_bits,
                    resolution=np.int64(self.resolution), version=np.int64(FORMAT_VERSION))

    @classmethod
    def load(cls, path: str | Path) -> Fragments:
        """Load a cache file; raises :class:`~sb_mitsuba.cache.CorruptCacheError` (a
        ``ValueError``) if it is truncated, corrupt or stale."""
        z = load_arrays(path)
        try:
            if int(z["version"]) != FORMAT_VERSION:
                raise CorruptCacheError(f"fragment cache {path}: old format")
            frag = cls(z["uv_q"], z["mask_bits"], int(z["resolution"]))
        except KeyError as e:
            raise CorruptCacheError(f"corrupt fragment cache {path}: no {e}") from None
        r = frag.resolution
        if frag.uv_q.shape[1:] != (r, r, 2) or frag.mask_bits.shape[1] != (r * r + 7) // 8:
            raise CorruptCacheError(f"corrupt fragment cache {path}: inconsistent shapes")
        return frag


def cache_key(mesh: MeshData, views: Views) -> str:
    """Content hash of the mesh, the views and the format/package versions."""
    import mitsuba as mi  # local: only for its version and the selected variant (set by now)

    h = hashlib.sha256()
    h.update(mesh.content_hash())
    h.update(views.key())
    h.update(f"{FORMAT_VERSION}/{__version__}/{mi.__version__}/{mi.variant()}".encode())
    return h.hexdigest()[:24]


def render_fragments(mesh: MeshData, views: Views, *, cache_dir: str | Path | None = None,
                     progress: Callable[[int, int], None] | None = None,
                     renderer=None) -> Fragments:
    """Render (or load from ``cache_dir``) the fragments of all ``views`` of ``mesh``.

    A corrupt or truncated cache file is detected and rebuilt; several processes asking for
    the same entry at once render it once (:func:`sb_mitsuba.cache.load_or_build`).
    """
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"fragments-{cache_key(mesh, views)}.npz"

    def load(p: Path) -> Fragments:
        frag = Fragments.load(p)
        if len(frag) != len(views) or frag.resolution != views.resolution:
            raise CorruptCacheError(f"fragment cache {p}: other views")
        if progress is not None:
            progress(len(views), len(views))
        return frag

    def build() -> Fragments:
        rend = renderer if renderer is not None else TextureRenderer(mesh, views)
        r = views.resolution
        uv_q = np.zeros((len(views), r, r, 2), np.uint16)
        bits = np.zeros((len(views), (r * r + 7) // 8), np.uint8)
        for i in range(len(views)):
            uv, mask = rend.fragments(i)
            uv_q[i] = quantize_uv(uv) * mask[..., None]
            bits[i] = np.packbits(mask.ravel())
            if progress is not None:
                progress(i + 1, len(views))
        return Fragments(uv_q, bits, r)

    return load_or_build(path, load, build, lambda p, frag: frag.save(p))


def texel_counts(frags: Fragments, sub: Fragments | None, tex_shape: tuple[int, int],
                 sampling: dict) -> np.ndarray:
    """(H, W) int: the views whose pixels reach each texel (``Fragments.view_counts``), the
    sub-pixel fragments' taps included when ``sub`` is given (they get gradient too: this keeps
    them off the gutter fill)."""
    counts = frags.view_counts(*tex_shape, **sampling)
    if sub is not None:
        counts = np.maximum(counts, sub.view_counts(*tex_shape, **sampling))
    return counts
