"""Style images: the :class:`Style` input and :func:`prepare_style`, the one place where a
style image and its partial-style mask are checked and resized for each scale.

Owns style loading, checking and per-scale resizing (used by the CLI, precompute and metrics),
and the automatic partial style of a painting's textured part (config ``style_min_contrast``);
it must not build dictionaries or features (dictionary.py, features.py do).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy import ndimage

from ..config import Config, scale_factors
from ..errors import InputError
from ..scene.color import to_gray
from ..scene.imageio import load_image, load_mask, resize_image, scaled_size


@dataclass
class Style:
    """A style image ``(H, W, 3)`` float32 in [0, 1] with an optional partial-style mask
    ``(H, W)`` bool; ``source``/``mask_source`` name the files in messages (default: name)."""

    image: np.ndarray
    mask: np.ndarray | None = None
    name: str = "style"
    source: str | None = None
    mask_source: str | None = None


def load_style(path: str | Path, mask_path: str | Path | None = None, *,
               notices: list[str] | None = None) -> Style:
    """Read a style image (and its partial-style mask) from files; raises InputError on
    unreadable files. The checks are :func:`prepare_style`'s."""
    img = load_image(path, what="style image", notices=notices)
    mask = load_mask(mask_path, what="style-image mask") if mask_path is not None else None
    return Style(img, mask, Path(path).stem, str(path),
                 str(mask_path) if mask_path is not None else None)


#: Window (style pixels at ``style_size``) of the local luma contrast that :func:`textured`
#: measures: about a feature cell and a half at d = 4, the extent of one stroke at that scale.
CONTRAST_WINDOW = 9
#: ``style_min_contrast = -1`` (auto): a painting whose flat ground (luma std below
#: AUTO_MIN_CONTRAST) covers at least AUTO_FLAT_SHARE of it becomes a partial style of its
#: textured part, if that part also covers AUTO_FLAT_SHARE or more. Measured at the preview
#: preset's 384 px: flat below 0.03 are 32 % of The Great Wave, 1.2 % of The Starry Night,
#: 0.8 % of The Scream, 0.2 % of Irises and 5.7 % of Composition VII, whose flat colour
#: fields belong to its style.
AUTO_MIN_CONTRAST = 0.03
AUTO_FLAT_SHARE = 0.15
#: Radius (style pixels at ``style_size``) of the disc that closes and opens the textured
#: pixels into whole shapes (:func:`textured_part`): no speckle of single flat or busy pixels.
SHAPE_RADIUS = 6


def textured(gray: np.ndarray, min_std: float, window: int = CONTRAST_WINDOW) -> np.ndarray:
    """(H, W) bool: pixels whose local luma contrast (standard deviation of ``gray`` in a
    ``window``² box, edges replicated) is at least ``min_std``: not flat ground.

    gray (H, W) float luma in [0, 1]. *The Great Wave*'s sky and paper are flat over 30 % of
    its pixels at 512 px (std < 0.02 in 9×9), *The Starry Night*'s 1 %, *The Scream*'s 4 %.
    """
    g = np.asarray(gray, np.float64)  # float64: E[g²] − E[g]² cancels badly in float32
    g = g - g.mean()
    m = ndimage.uniform_filter(g, window, mode="nearest")
    m2 = ndimage.uniform_filter(g * g, window, mode="nearest")
    return np.sqrt(np.clip(m2 - m * m, 0, None)) >= min_std


def textured_part(image: np.ndarray, min_std: float, radius: int = SHAPE_RADIUS) -> np.ndarray:
    """(H, W) bool: the textured part of a style ``image`` (H, W, 3) in [0, 1] as whole
    shapes: :func:`textured` luma, closed then opened by a disc of ``radius`` px, holes filled.
    """
    r = radius
    m = np.pad(textured(to_gray(image), min_std), 2 * r, mode="edge")  # no erosion at the frame
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disc = xx * xx + yy * yy <= r * r
    m = ndimage.binary_opening(ndimage.binary_closing(m, disc), disc)[2 * r:-2 * r, 2 * r:-2 * r]
    return ndimage.binary_fill_holes(m)


def style_shape(shape: tuple[int, int], cfg: Config, factor: float) -> tuple[int, int]:
    """(h, w) of a style image of ``shape`` at scale ``factor``: long side
    ``max(16, min(long side, style_size) · factor)``, aspect ratio kept (``style_size · factor``
    with ``style_upscale``).

    The ``style_size`` cap applies to the finest scale only, so a style smaller than
    ``style_size`` keeps the shared downsampling ratio across scales (paper §3.5) instead of
    being capped at its own size at the finer scales only. Unless ``style_upscale``, styles are
    never upscaled: ``style_size`` is a cap (512 px at the paper's settings; the dictionary's
    memory grows with the style's area).
    """
    return scaled_size(shape, max(16, int(round(seen_side(max(shape), cfg.style_size,
                                                          cfg.style_upscale) * factor))))


def seen_side(long_side: int, style_size: int, upscale: bool = False) -> int:
    """The long side (px) of a style image of ``long_side`` px at the finest scale: at most
    ``style_size``, or exactly it with ``upscale`` (Config.style_upscale)."""
    return style_size if upscale else min(long_side, style_size)


def _textured_part_of(img: np.ndarray, cfg: Config, user_mask: bool = False
                      ) -> tuple[np.ndarray | None, float, str]:
    """The partial-style mask (H, W) bool that ``cfg.style_min_contrast`` asks of ``img``
    (None: the whole painting), the threshold used, and for auto the reason, for the notice.
    Auto leaves a style with a ``user_mask`` as the user masked it (a user may mask the sky).

    Departure from the paper (docs/DESIGN.md §5 style): the textured part is measured as
    the finest scale sees the painting, so flat paper and sky give neither colours nor nearest
    neighbours.
    """
    auto = cfg.style_min_contrast < 0
    if cfg.style_min_contrast == 0 or (auto and user_mask):
        return None, 0.0, ""
    t = AUTO_MIN_CONTRAST if auto else cfg.style_min_contrast
    h, w = img.shape[:2]
    seen = resize_image(img, style_shape((h, w), cfg, scale_factors(cfg.scales)[-1]))
    part = textured_part(seen, t)
    why = ""
    if auto:
        kept = float(part.mean())
        if not AUTO_FLAT_SHARE <= 1 - kept <= 1 - AUTO_FLAT_SHARE:  # little flat or all flat
            return None, 0.0, ""
        why = (f"; auto: flat ground covers {1 - kept:.0%}; --style-min-contrast 0 takes the "
               "whole painting")
    part = resize_image(part.astype(np.float32), (h, w)) > 0.5
    return part, t, why


def prepare_style(style: Style, cfg: Config, *, notices: list[str] | None = None
                  ) -> tuple[Style, list[tuple[np.ndarray, np.ndarray | None]]]:
    """Check a style and resize it for every scale of ``cfg``.

    Checks (InputError, expected vs. actual): the image is at least 4·d px on each side
    (d = feature_downsample), its mask keeps at least (8·d)² pixels, and the image is still
    4·d px at the coarsest scale. A mask of another shape than the image is resampled to it
    (with a notice).

    Returns the style with its mask at the image's shape, and one ``(image (h, w, 3) float32
    [0, 1], mask (h, w) bool or None)`` per scale, coarse to fine
    (:func:`sb_mitsuba.config.scale_factors`).
    """
    img = style.image
    label = style.source or style.name
    d = cfg.feature_downsample
    h, w = img.shape[:2]
    if min(h, w) < 4 * d:
        raise InputError(f"style image {label} is {w}x{h}: too small for the feature grid; "
                         f"expected at least {4 * d} px on each side")
    mask = style.mask
    mlabel = style.mask_source or f"of {label}"
    if mask is not None and mask.shape != img.shape[:2]:
        if notices is not None:
            notices.append(f"style-image mask {mlabel} resampled to its style's size {w}x{h}")
        mask = resize_image(mask.astype(np.float32), img.shape[:2]) > 0.5
    part, t, why = _textured_part_of(img, cfg, user_mask=mask is not None)
    if part is not None:
        mask = part if mask is None else mask & part
        mlabel = f"{mlabel} and the textured part (style_min_contrast = {t})"
        if notices is not None:
            notices.append(f"style {label}: partial style of its textured part, "
                           f"{part.mean():.0%} of the painting (9x9 luma std >= {t}{why})")
    if mask is not None:
        kept = float(mask.mean())
        if kept * h * w < (8 * d) ** 2:
            raise InputError(f"style-image mask {mlabel} keeps only {kept:.1%} of {label}; "
                             "too few pixels for style features")
    factors = scale_factors(cfg.scales)
    ch, cw = style_shape((h, w), cfg, factors[0])
    if min(ch, cw) < 4 * d:
        raise InputError(f"style image {style.name!r} ({w}x{h}) is resized to {cw}x{ch} at the "
                         f"coarsest of {cfg.scales} scales: too small for the feature "
                         f"pyramid; expected at least {4 * d} px on each side. Use a larger "
                         "style image, raise --style-size or lower --scales")
    out = []
    for f in factors:
        shape = style_shape((h, w), cfg, f)
        img_s = np.asarray(resize_image(img, shape), np.float32)
        mask_s = (resize_image(mask.astype(np.float32), shape) > 0.5
                  if mask is not None else None)
        out.append((img_s, mask_s))
    return replace(style, mask=mask), out
