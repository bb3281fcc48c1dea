"""Angle sets of the guidance in every view (paper §3.2), cached: the guide rendered per view
through the fragments → contour edges → distance transform → ETF → angle sets
(``guide_space = "view"``), or the texture-space field carried into each view (``"texture"``).

Owns the per-view angle sets and their cache files (``contours-*.npz``); it must not build
style dictionaries or optimize.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
import torch

from ..cache import CorruptCacheError, load_arrays, load_or_build, save_arrays
from ..config import Config
from ..flow.etf import angle_sets
from ..render.footprint import texels_per_pixel, widen_lines
from ..render.fragments import Fragments
from ..scene.scene import SceneInput
from .guidance import (
    contour_fields,
    rendered_guides,
    texture_contour_field,
    view_angles_from_texture,
)

__all__ = ["contour_sets", "texture_space_sets"]


def contour_sets(scene: SceneInput, frags: Fragments, cfg: Config, cache_dir: Path | None,
                  progress: Callable[[int, int], None] | None,
                  views: Mapping[int, tuple[slice, slice]] | None = None) -> torch.Tensor:
    """(V, R, R) int8 angle sets of the guidance rendered from every view, or only from
    ``views`` (a touch-up's: ``{view: window}``, each view's sets needed only inside its
    ``(rows, cols)`` window); −1 = none, and everywhere else in those views and the others."""
    v, r = len(frags), frags.resolution
    if scene.guide is None or cfg.method == "nnfm":
        return torch.where(frags.masks(), 0, -1).to(torch.int8)
    if cfg.widen_guide and cfg.guide_space == "view":  # thin lines alias (footprint.py)
        scene = dataclasses.replace(scene, guide=widen_lines(
            scene.guide, texels_per_pixel(frags, scene.guide.shape[:2])))
    path = None
    if cache_dir is not None:
        h = hashlib.sha256()
        h.update(frags.uv_q.tobytes()[:: 97])  # strided: the fragments' own key covers them
        h.update(frags.mask_bits.tobytes())
        guide_np = np.ascontiguousarray(scene.guide, np.float32)
        h.update(f"{guide_np.shape}".encode())
        h.update(guide_np.tobytes())
        h.update(f"{cfg.contour_etf_radius}/{cfg.contour_etf_iterations}/{cfg.tau}/"
                 f"{sorted(scene.sampling.items())}/{cfg.guide_space}/"
                 f"v{_CONTOURS_FORMAT}".encode())
        if views is not None:
            h.update(np.asarray([(k, *w[0].indices(r), *w[1].indices(r))
                                 for k, w in sorted(views.items())], np.int64).tobytes())
        path = cache_dir / f"contours-{h.hexdigest()[:24]}.npz"

    def load(p: Path) -> torch.Tensor:
        sets_np = _load_contour_cache(p, (v, r, r), cfg.n_sets)
        if sets_np is None:
            raise CorruptCacheError(f"contour cache {p}: truncated, corrupt or stale")
        if progress:
            progress(v, v)
        return torch.from_numpy(sets_np)

    def build() -> torch.Tensor:
        if cfg.guide_space == "texture":
            return texture_space_sets(scene, frags, cfg, progress)
        pick = np.arange(v) if views is None else np.asarray(sorted(views), np.int64)
        guides, masks = rendered_guides(scene.guide, frags, **scene.sampling, views=pick)
        _, sets = contour_fields(guides, masks, radius=cfg.contour_etf_radius,
                                 iterations=cfg.contour_etf_iterations, tau_deg=cfg.tau,
                                 progress=progress,
                                 windows=None if views is None else [views[int(i)] for i in pick])
        out = torch.full((v, r, r), -1, dtype=torch.int8)
        out[torch.from_numpy(pick)] = torch.as_tensor(sets).to(torch.int8)
        return out

    return load_or_build(path, load, build,
                         lambda p, sets: save_arrays(p, sets=np.ascontiguousarray(sets.numpy())))


def texture_space_sets(scene: SceneInput, frags: Fragments, cfg: Config,
                        progress: Callable[[int, int], None] | None) -> torch.Tensor:
    """(V, R, R) int8 angle sets of the texture-space contour field seen from every view
    (Config.guide_space = "texture"; −1 off the mesh, and everywhere when the guide has no
    line)."""
    v, r = len(frags), frags.resolution
    field = texture_contour_field(scene.guide, cfg.contour_etf_radius,
                                  cfg.contour_etf_iterations)
    sets = torch.full((v, r, r), -1, dtype=torch.int8)
    for i in range(v):
        if field is not None:
            mask = frags.mask(i)
            ang = view_angles_from_texture(field, frags.uv(i), mask,
                                           wrap_mode=scene.sampling["wrap_mode"])
            sets[i] = torch.where(mask, angle_sets(ang, cfg.tau), -1).to(torch.int8)
        if progress:
            progress(i + 1, v)
    return sets


#: Version of the contour-set cache files (``contours-*.npz``).
_CONTOURS_FORMAT = 3  # 3: checked files (cache.py)


def _load_contour_cache(path: Path, shape: tuple[int, int, int],
                        n_sets: int) -> np.ndarray | None:
    """The cached (V, R, R) int8 sets, or None when the file is truncated, corrupt or stale
    (checked: the file's checksum (cache.py), the shape and the value range)."""
    try:
        sets = load_arrays(path)["sets"]
    except (CorruptCacheError, KeyError):
        return None
    if (sets.dtype != np.int8 or sets.shape != shape
            or sets.size and (int(sets.min()) < -1 or int(sets.max()) >= n_sets)):
        return None
    return sets
