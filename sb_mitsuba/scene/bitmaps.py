"""Images beyond Pillow's 8 bits: 16-bit colour PNG, OpenEXR and Radiance HDR via ``mi.Bitmap``.

Pillow reads a 16-bit *colour* PNG as 8-bit (the low byte is lost) and reads no EXR, so those
files are read and written here through Mitsuba's own :class:`mitsuba.Bitmap` (a dependency
already). 8-bit files stay with Pillow (:mod:`.imageio`), bit for bit as before.

In memory every image is sRGB-encoded float32 in [0, 1], as the loss has always seen it: a
linear file (EXR, HDR) is converted to sRGB on reading (values outside [0, 1] clipped, with a
notice) and back to linear on writing, so an EXR texture comes out as a linear EXR.

Owns the high-depth image formats; it must not write files except through cache.atomic_path.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cache import PathLike, atomic_path
from ..errors import InputError

#: Suffixes of the linear float formats.
LINEAR_SUFFIXES = (".exr", ".hdr")
_EXR_MAGIC = b"\x76\x2f\x31\x01"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class ImageFormat:
    """How an image file stores its pixels: ``suffix`` (``.png``, ``.jpg``, ``.exr``, ...), bits
    per channel (8 or 16 for PNG; 16 (half) or 32 for EXR) and whether its values are linear
    (EXR, HDR) rather than sRGB-encoded."""

    suffix: str
    bits: int = 8
    linear: bool = False

    @property
    def high(self) -> bool:
        """Read and written through ``mi.Bitmap`` rather than Pillow."""
        return self.linear or self.bits > 8


def _exr_bits(head: bytes) -> int:
    """16 when every channel of an EXR header is half float, else 32."""
    i = 8
    while i < len(head) and head[i] != 0:
        name_end = head.index(b"\0", i)
        type_end = head.index(b"\0", name_end + 1)
        name, kind = head[i:name_end], head[name_end + 1:type_end]
        (size,) = struct.unpack_from("<i", head, type_end + 1)
        value = head[type_end + 5:type_end + 5 + size]
        if name == b"channels" and kind == b"chlist":
            kinds, j = [], 0
            while j < len(value) and value[j] != 0:
                j = value.index(b"\0", j) + 1
                kinds.append(struct.unpack_from("<i", value, j)[0])
                j += 16
            return 16 if kinds and all(k == 1 for k in kinds) else 32
        i = type_end + 5 + size
    return 32


def image_format(path: PathLike) -> ImageFormat:
    """The :class:`ImageFormat` of an image file, from its header (suffix as a fallback)."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            head = fh.read(1 << 16)
    except OSError:
        head = b""
    suffix = p.suffix.lower()
    if head.startswith(_EXR_MAGIC):
        try:
            return ImageFormat(".exr", _exr_bits(head), True)
        except (ValueError, struct.error):
            return ImageFormat(".exr", 32, True)
    if head.startswith((b"#?RADIANCE", b"#?RGBE")):
        return ImageFormat(".hdr", 32, True)
    if head.startswith(_PNG_MAGIC) and len(head) >= 26:
        return ImageFormat(".png", 16 if head[24] == 16 else 8)
    if head.startswith(b"\xff\xd8"):
        return ImageFormat(suffix if suffix in (".jpg", ".jpeg") else ".jpg")
    return ImageFormat(suffix, 32 if suffix in LINEAR_SUFFIXES else 8, suffix in LINEAR_SUFFIXES)


def needs_bitmap(path: PathLike) -> bool:
    """Whether :func:`read_bitmap` reads this file: EXR, HDR, or a 16-bit PNG in colour or
    with alpha (Pillow reads 16-bit grey PNGs exactly, so those stay with it)."""
    fmt = image_format(path)
    if fmt.linear:
        return True
    if fmt.suffix == ".png" and fmt.bits == 16:
        with open(path, "rb") as fh:
            return fh.read(26)[25] != 0  # colour type 0: grey
    return False


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) of linear values in [0, 1]."""
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0), 1 / 2.4) - 0.055)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """Inverse of :func:`linear_to_srgb`."""
    x = np.asarray(x, np.float64)
    return np.where(x <= 0.04045, x / 12.92, np.power((np.maximum(x, 0) + 0.055) / 1.055, 2.4))


def read_bitmap(path: PathLike, label: str, notes: list[str], max_pixels: int
                ) -> tuple[np.ndarray, np.ndarray | None]:
    """Read an image with ``mi.Bitmap``: ``(colour, alpha)``, colour ``(H, W)`` or ``(H, W, 3)``
    float32 sRGB-encoded in [0, 1], alpha ``(H, W)`` or None. Appends one line per conversion
    to ``notes``; raises InputError naming ``label`` for unreadable or non-finite files."""
    import mitsuba as mi  # local: ~1 s to import; only for these formats

    fmt = image_format(path)
    try:
        bmp = mi.Bitmap(str(path))
    except RuntimeError as e:
        reason = (str(e).strip().splitlines() or [type(e).__name__])[-1]
        raise InputError(f"{label} is not a readable image ({reason}); re-export it "
                         "(PNG, JPEG or OpenEXR)") from None
    n = bmp.width() * bmp.height()
    if n > max_pixels:
        raise InputError(f"{label} is {bmp.width()}x{bmp.height()} ({n / 1e6:.0f} Mpx); the "
                         f"limit is {max_pixels / 1e6:.0f} Mpx; downscale it first")
    if 0 in (bmp.width(), bmp.height()):
        raise InputError(f"{label} has zero size; re-export the image")
    PF = mi.Bitmap.PixelFormat
    pf = bmp.pixel_format()
    alpha = bmp.has_alpha()
    if pf in (PF.Y, PF.YA):
        target = PF.YA if alpha else PF.Y
    else:
        target = PF.RGBA if alpha else PF.RGB
        if pf not in (PF.RGB, PF.RGBA):
            notes.append(f"converted {pf.name} to {target.name}")
    linear = not bmp.srgb_gamma()
    a = np.array(bmp.convert(target, mi.Struct.Type.Float32, srgb_gamma=not linear),
                 dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    color, alp = a[..., :-1] if alpha else a, a[..., -1] if alpha else None
    if not np.isfinite(color).all():
        raise InputError(f"{label} contains NaN or infinite values; replace them before loading")
    if alp is not None and bmp.premultiplied_alpha():
        color = np.where(alp[..., None] > 0, color / np.maximum(alp[..., None], 1e-12), 0)
    if linear:
        if color.min() < 0 or color.max() > 1:
            notes.append("clipped linear values outside [0, 1] (the loss sees display values)")
        color = linear_to_srgb(np.clip(color, 0, 1))
        notes.append(f"converted linear {fmt.suffix[1:].upper()} to sRGB for the loss "
                     "(written back as linear)")
    elif fmt.bits == 16:
        notes.append("read 16-bit PNG at full precision")
    color = np.clip(color, 0, 1).astype(np.float32)
    color = color[..., 0] if color.shape[-1] == 1 else color
    return color, (None if alp is None else np.clip(alp, 0, 1).astype(np.float32))


def write_bitmap(path: PathLike, img: np.ndarray, fmt: ImageFormat) -> Path:
    """Write sRGB-encoded float ``img`` ((H, W) or (H, W, 3|4), [0, 1]) atomically as a 16-bit
    PNG (``fmt.bits == 16``) or, for a linear ``fmt``, as linear EXR/HDR (half floats when
    ``fmt.bits == 16``)."""
    import mitsuba as mi  # local: as read_bitmap

    a = np.asarray(img, np.float64)
    if not np.isfinite(a).all():
        raise ValueError("save_image: image contains NaN or infinite values")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (3, 4))) or 0 in a.shape:
        raise ValueError(f"save_image: expected (H,W), (H,W,3) or (H,W,4), got {a.shape}")
    PF = mi.Bitmap.PixelFormat
    pf = PF.Y if a.ndim == 2 else (PF.RGB if a.shape[2] == 3 else PF.RGBA)
    a = np.clip(a, 0, 1)
    if fmt.linear:
        if a.ndim == 3:
            a[..., :3] = srgb_to_linear(a[..., :3])
        else:
            a = srgb_to_linear(a)
        data = a.astype(np.float16 if fmt.bits == 16 else np.float32)
        file_format = (mi.Bitmap.FileFormat.OpenEXR if fmt.suffix == ".exr"
                       else mi.Bitmap.FileFormat.RGBE)
    else:
        data = np.round(a * 65535.0).astype(np.uint16)
        file_format = mi.Bitmap.FileFormat.PNG
    bmp = mi.Bitmap(np.ascontiguousarray(data), pf)
    bmp.set_srgb_gamma(not fmt.linear)
    p = Path(path)
    with atomic_path(p) as tmp:
        bmp.write(str(tmp), file_format)
    return p
