"""Image files in and out: loading with clear errors, atomic saving, resizing, hashing.

Conventions
-----------
* In memory an image is ``float32`` in ``[0, 1]``, shaped ``(H, W, 3)`` (RGB) or ``(H, W)``
  (grey or mask). Row 0 is the top row of the file.
* 16-bit colour PNGs, OpenEXR and Radiance HDR are read (and, given their format, written)
  at full precision through ``mi.Bitmap`` (:mod:`.bitmaps`; linear ones converted to sRGB).
* Everything else goes through Pillow (PNG, JPEG, TIFF, BMP, WebP, GIF ...) in the
  modes ``1``, ``L``, ``LA``, ``La``, ``P``, ``PA``, ``RGB``, ``RGBA``, ``RGBa``, ``RGBX``,
  ``CMYK``, ``YCbCr``, ``LAB``, ``HSV``, ``I;16*`` (scaled by 1/65535), ``I`` (clipped to
  ``[0, 65535]`` and scaled by 1/65535) and ``F`` (clipped to ``[0, 1]``).
* Alpha is composited, never kept: over **white** for ``mode="rgb"`` and ``mode="gray"``, and
  over **black** for ``mode="mask"`` (transparent pixels are outside the mask, so strokes
  painted on a transparent layer select what was painted).
* Colour to grey uses the ITU-R 601 luma weights (0.299, 0.587, 0.114), as Pillow's ``L`` does.
* Every conversion is reported as a one-line notice when a ``notices`` list is passed.
* Every user mistake raises :class:`~sb_mitsuba.errors.InputError` with a one-line message
  naming the input (``what``, e.g. ``"style image"``) and the file.

Every file written here is written atomically: to a temporary file in the destination folder,
then ``os.replace``-d over the destination, so a crash or an exception never leaves a partial
file behind.

Owns image files and resizing; it must not write files except through cache.atomic_path.
"""

from __future__ import annotations

import contextlib
import hashlib
import struct
import zlib
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image, ImageOps, UnidentifiedImageError

from ..cache import PathLike, atomic_path
from ..errors import InputError
from .bitmaps import ImageFormat, image_format, needs_bitmap, read_bitmap, write_bitmap
from .color import to_gray

__all__ = [
    "ImageFormat",
    "check_image_size",
    "file_sha256",
    "image_format",
    "load_image",
    "load_mask",
    "resize_image",
    "save_image",
    "save_texture",
    "to_uint8",
]


_MODES = ("rgb", "gray", "mask")
_SAVE_FORMATS = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG"}
# Exceptions Pillow's decoders raise for corrupt or truncated data.
_DECODE_ERRORS = (
    OSError,
    SyntaxError,
    ValueError,
    EOFError,
    IndexError,
    KeyError,
    TypeError,
    struct.error,
    zlib.error,
    Image.DecompressionBombError,
)


# --------------------------------------------------------------------------------------------
# pure array helpers
# --------------------------------------------------------------------------------------------


def _composite(color: np.ndarray, alpha: np.ndarray, background: float) -> np.ndarray:
    """Composite ``color`` ((H,W) or (H,W,C), [0,1]) with ``alpha`` ((H,W), [0,1]) over a
    uniform ``background`` grey level. Returns float32 of ``color``'s shape."""
    a = alpha if color.ndim == 2 else alpha[..., None]
    return (color * a + background * (1.0 - a)).astype(np.float32)


def resize_image(
    img: np.ndarray, size: tuple[int, int], *, nearest: bool = False
) -> np.ndarray:
    """Resize an image to ``size = (H, W)``.

    Args:
        img: (h, w) or (h, w, C) array. For the default filter any real dtype (returned as
            float32); for ``nearest=True`` any dtype, including bool (returned unchanged in
            dtype).
        size: target (H, W), both >= 1.
        nearest: nearest-neighbour sampling at pixel centres (for masks and labels).

    Returns:
        (H, W) or (H, W, C) array. The default filter is antialiased along every axis that
        shrinks (a triangle filter widened to the scale factor, like Pillow's reduce, so it
        averages areas) and bilinear (half-pixel centres) along every axis that grows. It is a
        convex combination, so the output stays within the input's range and a constant image
        stays constant.
    """
    H, W = int(size[0]), int(size[1])
    if H < 1 or W < 1:
        raise ValueError(f"resize_image: target size must be positive, got {size}")
    if img.ndim not in (2, 3):
        raise ValueError(f"resize_image: expected (H,W) or (H,W,C), got shape {img.shape}")
    h, w = img.shape[:2]
    if nearest:
        rows = np.minimum(((np.arange(H) + 0.5) * (h / H)).astype(np.int64), h - 1)
        cols = np.minimum(((np.arange(W) + 0.5) * (w / W)).astype(np.int64), w - 1)
        return np.ascontiguousarray(img[rows][:, cols])
    x = np.asarray(img, dtype=np.float32)
    if (h, w) == (H, W):
        return x.copy()
    t = torch.from_numpy(np.ascontiguousarray(x))
    t = t[None, None] if x.ndim == 2 else t.permute(2, 0, 1)[None]
    with torch.no_grad():
        out = F.interpolate(t, size=(H, W), mode="bilinear", align_corners=False, antialias=True)
    out = out[0, 0] if x.ndim == 2 else out[0].permute(1, 2, 0)
    return np.ascontiguousarray(out.numpy(), dtype=np.float32)


def scaled_size(shape: tuple[int, int], longest: int) -> tuple[int, int]:
    """(h, w) with the long side ``longest``, aspect ratio kept."""
    h, w = shape
    f = longest / max(h, w)
    return max(1, round(h * f)), max(1, round(w * f))


def file_sha256(path: PathLike) -> str:
    """Hex SHA-256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# --------------------------------------------------------------------------------------------
# loading
# --------------------------------------------------------------------------------------------


def _check_file(path: Path, what: str) -> None:
    """Raise InputError unless ``path`` is an existing, non-empty regular file."""
    if not path.exists():
        raise InputError(
            f"{what} file '{path}' does not exist; check the path "
            f"(relative paths start at {Path.cwd()})"
        )
    if path.is_dir():
        raise InputError(f"{what} '{path}' is a directory, not an image file; name a file in it")
    if path.stat().st_size == 0:
        raise InputError(f"{what} '{path}' is empty (0 bytes); re-export the image")


def _decode(img: Image.Image, mode: str, notes: list[str], label: str) -> np.ndarray:
    """Pillow image (loaded) -> float32 (H,W,3) or (H,W) in [0,1], per the module rules.

    Appends one line per conversion to ``notes``; ``label`` names the input in errors.
    """
    m = img.mode
    background = 0.0 if mode == "mask" else 1.0
    bg_name = "black" if mode == "mask" else "white"

    if m in ("RGBa", "La"):
        img = img.convert(m[0:-1] + "A")
        notes.append(f"un-premultiplied {m} to {img.mode}")
        m = img.mode
    if m == "P":
        target = "RGBA" if "transparency" in img.info else "RGB"
        img = img.convert(target)
        notes.append(f"converted palette image to {target}")
        m = target
    elif m == "PA":
        img = img.convert("RGBA")
        notes.append("converted palette image to RGBA")
        m = "RGBA"
    elif m == "1":
        img = img.convert("L")
        m = "L"
    elif m in ("CMYK", "YCbCr", "LAB", "HSV", "RGBX"):
        img = img.convert("RGB")
        notes.append(f"converted {m} to RGB")

    m = img.mode
    a = np.asarray(img)
    if m.startswith("I;16"):
        data = a.astype(np.float32) / 65535.0
        notes.append(f"scaled 16-bit {m} by 1/65535")
    elif m == "I":
        if a.min() < 0 or a.max() > 65535:
            notes.append("clipped 32-bit integer values to [0, 65535]")
        data = np.clip(a, 0, 65535).astype(np.float32) / 65535.0
        notes.append("scaled 32-bit integer image by 1/65535")
    elif m == "F":
        if not np.all(np.isfinite(a)):
            raise InputError(
                f"{label} contains NaN or infinite values; replace them before loading"
            )
        if a.min() < 0 or a.max() > 1:
            notes.append("clipped float values to [0, 1]")
        data = np.clip(a, 0.0, 1.0).astype(np.float32)
    elif m in ("L", "RGB"):
        data = a.astype(np.float32) / 255.0
    elif m in ("LA", "RGBA"):
        f = a.astype(np.float32) / 255.0
        color, alpha = f[..., :-1], f[..., -1]
        if color.shape[-1] == 1:
            color = color[..., 0]
        if np.all(alpha >= 1.0):
            notes.append(f"dropped the fully opaque alpha channel of {m}")
            data = color
        else:
            data = _composite(color, alpha, background)
            notes.append(f"converted {m} to {m[:-1]} (alpha composited over {bg_name})")
    else:
        img = img.convert("RGB")
        notes.append(f"converted {m} to RGB")
        data = np.asarray(img).astype(np.float32) / 255.0
    return _to_mode(data, mode, notes)


def _to_mode(data: np.ndarray, mode: str, notes: list[str]) -> np.ndarray:
    """Float (H,W) or (H,W,3) in [0, 1] -> what ``mode`` asks for (RGB or grey)."""
    if mode == "rgb" and data.ndim == 2:
        data = np.repeat(data[..., None], 3, axis=2)
        notes.append("converted grayscale to RGB")
    elif mode != "rgb" and data.ndim == 3:
        if not (np.array_equal(data[..., 0], data[..., 1])
                and np.array_equal(data[..., 0], data[..., 2])):
            notes.append("converted RGB to grayscale (ITU-R 601 luma)")
        data = np.clip(to_gray(data), 0.0, 1.0).astype(np.float32)
    return np.ascontiguousarray(np.clip(data, 0.0, 1.0), dtype=np.float32)


#: Largest image decoded (8192², 67 Mpx): above it decoding and the float32 copies would take
#: gigabytes (about :data:`BYTES_PER_PIXEL` each), so such a file is refused from its header.
MAX_PIXELS = 8192 * 8192
#: Peak bytes per pixel of a load: the decoded 8-bit image, its float32 RGB copy and one more.
BYTES_PER_PIXEL = 28


def _open_lazily(p: Path) -> Image.Image:
    """``Image.open`` (reads the header only) without Pillow's own decompression-bomb check,
    which would refuse a huge file with a message that names no size: ours follows."""
    old = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None
    try:
        return Image.open(p)
    finally:
        Image.MAX_IMAGE_PIXELS = old


def _check_decodable(img: Image.Image, label: str) -> None:
    """Refuse an image whose header says decoding it would take more than MAX_PIXELS."""
    n = img.width * img.height
    if n > MAX_PIXELS:
        raise InputError(
            f"{label} is {img.width}x{img.height} ({n / 1e6:.0f} Mpx): decoding it would need "
            f"about {n * BYTES_PER_PIXEL / 2**30:.0f} GiB of memory; the limit is "
            f"{MAX_PIXELS / 1e6:.0f} Mpx ({int(MAX_PIXELS ** 0.5)}x{int(MAX_PIXELS ** 0.5)}); "
            "downscale it first (textures and styles are resampled anyway)"
        )


def check_image_size(path: PathLike, what: str = "image") -> None:
    """Refuse (InputError) an image file whose header says it is over :data:`MAX_PIXELS`;
    reads the header only. Unreadable files pass: their loader reports them."""
    try:
        img = _open_lazily(Path(path))
    except (UnidentifiedImageError, *_DECODE_ERRORS):
        return
    with img:
        _check_decodable(img, f"{what} '{path}'")


def load_image(
    path: PathLike,
    *,
    what: str = "image",
    mode: str = "rgb",
    notices: list[str] | None = None,
) -> np.ndarray:
    """Load an image file as float32 in [0, 1].

    Args:
        path: image file (anything Pillow reads; see the module docstring for modes).
        what: which input this is ("style image", "texture", "guidance texture" ...); every
            error message starts with it.
        mode: ``"rgb"`` -> (H, W, 3); ``"gray"`` or ``"mask"`` -> (H, W). They differ only in
            the compositing background of alpha (white for rgb/gray, black for mask).
        notices: if given, one line per conversion applied is appended, each prefixed with
            ``"{what} '{name}': "`` (e.g. ``"converted RGBA to RGB (alpha composited over
            white)"``).

    Returns:
        float32 array in [0, 1], C-contiguous, row 0 = top of the image. EXIF orientation is
        applied; of a multi-frame file only the first frame is read.

    Raises:
        InputError: the file is missing, a directory, empty, unreadable, corrupt, or has zero
            width or height.
        ValueError: ``mode`` is not one of "rgb", "gray", "mask" (a programming error).
    """
    if mode not in _MODES:
        raise ValueError(f"load_image: mode must be one of {_MODES}, got {mode!r}")
    p = Path(path)
    _check_file(p, what)
    notes: list[str] = []
    label = f"{what} '{p}'"
    if needs_bitmap(p):  # 16-bit colour PNG, EXR, HDR: Pillow would lose bits or not read it
        color, alpha = read_bitmap(p, label, notes, MAX_PIXELS)
        if alpha is not None and not np.all(alpha >= 1.0):
            color = _composite(color, alpha, 0.0 if mode == "mask" else 1.0)
            notes.append("alpha composited over " + ("black" if mode == "mask" else "white"))
        data = _to_mode(color, mode, notes)
        if notices is not None:
            notices.extend(f"{what} '{p.name}': {n}" for n in notes)
        return data
    with contextlib.ExitStack() as stack:
        # Only Pillow's reading is guarded, so a bug in the conversion below is not reported
        # as a corrupt file.
        try:
            img = stack.enter_context(_open_lazily(p))
            _check_decodable(img, label)  # from the header, before any pixel is decoded
            n_frames = getattr(img, "n_frames", 1)
            img.load()
            if n_frames > 1:
                notes.append(f"file has {n_frames} frames; using the first")
            orientation = img.getexif().get(0x0112, 1)
            if orientation not in (1, None):
                img = ImageOps.exif_transpose(img)
                notes.append(f"applied EXIF orientation {orientation}")
        except InputError:  # too large (a ValueError: not to be taken for a decoder's error)
            raise
        except PermissionError as e:
            raise InputError(
                f"{label} cannot be read ({e.strerror or 'permission denied'}); "
                "check the file's permissions"
            ) from e
        except UnidentifiedImageError as e:
            raise InputError(
                f"{label} is not a readable image (unknown format or corrupt header); "
                "save it as PNG or JPEG"
            ) from e
        except _DECODE_ERRORS as e:
            reason = " ".join(str(e).split()) or type(e).__name__
            raise InputError(
                f"{label} is not a readable image ({reason}); re-export it as PNG or JPEG"
            ) from e
        if img.width == 0 or img.height == 0:
            raise InputError(
                f"{label} has zero size ({img.width}x{img.height} pixels); re-export the image"
            )
        data = _decode(img, mode, notes, label)
    if notices is not None:
        notices.extend(f"{what} '{p.name}': {n}" for n in notes)
    return data


def load_mask(
    path: PathLike, *, what: str = "mask", notices: list[str] | None = None
) -> np.ndarray:
    """Load a mask: ``load_image(mode="mask") > 0.5``, shape (H, W), dtype bool.

    Transparent pixels count as black (outside the mask); colour is converted to luma first.
    Raises InputError as :func:`load_image` does.
    """
    return load_image(path, what=what, mode="mask", notices=notices) > 0.5


def to_uint8(img: np.ndarray) -> np.ndarray:
    """float [0,1] / uint8 / bool image -> uint8 of the same shape.

    Floats are clipped to [0, 1] and rounded (x * 255); bool becomes 0/255; uint8 passes
    through. Raises ValueError on NaN/inf and TypeError on other dtypes.
    """
    a = np.asarray(img)
    if a.dtype == np.uint8:
        return a
    if a.dtype == np.bool_:
        return a.astype(np.uint8) * 255
    if np.issubdtype(a.dtype, np.floating):
        if not np.all(np.isfinite(a)):
            raise ValueError("save_image: image contains NaN or infinite values")
        return np.round(np.clip(a, 0.0, 1.0) * 255.0).astype(np.uint8)
    raise TypeError(f"save_image: expected a float, uint8 or bool array, got dtype {a.dtype}")


#: zlib level of the PNGs written (Pillow's default is 6): the outputs of a touch-up are
#: written while the artist waits; a 1024² texture takes 0.11 s instead of 0.37 s and is 19 %
#: larger.
PNG_LEVEL = 1


def save_image(path: PathLike, img: np.ndarray, *, quality: int = 95,
               fmt: ImageFormat | None = None) -> Path:
    """Save an image as an 8-bit PNG or JPEG (picked by the suffix), atomically; with ``fmt``
    (an input's :func:`image_format`) a 16-bit PNG or a linear EXR/HDR is written at its
    depth through :func:`~.bitmaps.write_bitmap` (``path``'s suffix must match it).

    Args:
        path: destination ending in ``.png``, ``.jpg`` or ``.jpeg``; parent folders are made.
        img: (H, W), (H, W, 1), (H, W, 3) or, for PNG, (H, W, 4); float in [0, 1] (clipped,
            rounded to 8 bits), uint8, or bool (0/255).
        quality: JPEG quality (ignored for PNG).

    Returns:
        ``Path(path)``.

    Raises:
        InputError: unsupported suffix, or the destination is a directory.
        ValueError / TypeError: bad shape, dtype or non-finite values (programming errors).
    """
    p = Path(path)
    if fmt is not None and fmt.high:
        if p.suffix.lower() != fmt.suffix:
            raise ValueError(f"save_image: {p} does not end in {fmt.suffix}")
        return write_bitmap(p, img, fmt)
    fmt = _SAVE_FORMATS.get(p.suffix.lower())
    if fmt is None:
        raise InputError(
            f"output image '{p}' has suffix '{p.suffix}'; expected one of "
            f"{', '.join(_SAVE_FORMATS)}"
        )
    a = to_uint8(img)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[..., 0]
    if not (a.ndim == 2 or (a.ndim == 3 and a.shape[2] in (3, 4))) or 0 in a.shape:
        raise ValueError(f"save_image: expected (H,W), (H,W,3) or (H,W,4), got {a.shape}")
    if fmt == "JPEG" and a.ndim == 3 and a.shape[2] == 4:
        raise ValueError("save_image: JPEG has no alpha; pass (H,W,3) or save as PNG")
    pil = Image.fromarray(np.ascontiguousarray(a))
    with atomic_path(p) as tmp:
        if fmt == "JPEG":
            pil.save(tmp, format=fmt, quality=quality)
        else:
            pil.save(tmp, format=fmt, compress_level=PNG_LEVEL)
    return p


def save_texture(path: PathLike, img: np.ndarray, fmt: ImageFormat | None) -> Path:
    """Save a texture as ``path`` (a ``.png``) at the depth of the input's ``fmt`` (16 bits
    for a 16-bit PNG, else 8); for a linear input (EXR, HDR) also as ``path`` with the input's
    suffix, linear again, at its precision. Returns ``path``."""
    p = Path(path)
    save_image(p, img, fmt=fmt if fmt is not None and fmt.suffix == ".png" else None)
    if fmt is not None and fmt.linear:
        save_image(p.with_suffix(fmt.suffix), img, fmt=fmt)
    return p
