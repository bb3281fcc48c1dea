"""Tests of imageio: every Pillow mode, corrupt inputs, atomic writes, resize, hashes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sb_mitsuba.errors import InputError
from sb_mitsuba.scene.imageio import (
    file_sha256,
    load_image,
    load_mask,
    resize_image,
    save_image,
    to_uint8,
)

RGB8 = np.array(
    [[[255, 0, 0], [0, 255, 0], [0, 0, 255]], [[0, 0, 0], [255, 255, 255], [10, 128, 200]]],
    dtype=np.uint8,
)  # (2, 3, 3): a 3-wide, 2-high image


def _luma(rgb: np.ndarray) -> np.ndarray:
    return rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114


def _leftover(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# --------------------------------------------------------------------------------------------
# modes
# --------------------------------------------------------------------------------------------


def test_rgb_png_exact(tmp_path):
    Image.fromarray(RGB8).save(tmp_path / "a.png")
    notes: list[str] = []
    img = load_image(tmp_path / "a.png", notices=notes)
    assert img.dtype == np.float32 and img.shape == (2, 3, 3) and img.flags.c_contiguous
    np.testing.assert_array_equal(img, RGB8.astype(np.float32) / 255)
    assert notes == []


def test_rgb_to_gray_uses_luma(tmp_path):
    Image.fromarray(RGB8).save(tmp_path / "a.png")
    notes: list[str] = []
    g = load_image(tmp_path / "a.png", mode="gray", notices=notes, what="guidance texture")
    assert g.shape == (2, 3) and g.dtype == np.float32
    np.testing.assert_allclose(g, _luma(RGB8 / 255.0), atol=1e-6)
    assert any("grayscale" in n and n.startswith("guidance texture 'a.png'") for n in notes)


def test_gray_l_to_rgb_and_gray(tmp_path):
    a = np.array([[0, 64], [128, 255]], np.uint8)
    Image.fromarray(a, mode="L").save(tmp_path / "g.png")
    notes: list[str] = []
    rgb = load_image(tmp_path / "g.png", notices=notes)
    assert rgb.shape == (2, 2, 3)
    for c in range(3):
        np.testing.assert_array_equal(rgb[..., c], a / np.float32(255))
    assert any("grayscale to RGB" in n for n in notes)
    g = load_image(tmp_path / "g.png", mode="gray")
    assert g.shape == (2, 2)
    np.testing.assert_array_equal(g, a / np.float32(255))


def test_bilevel_mode_1(tmp_path):
    a = np.array([[True, False, True], [False, False, True]])
    Image.fromarray(a).convert("1").save(tmp_path / "b.png")
    assert Image.open(tmp_path / "b.png").mode == "1"
    g = load_image(tmp_path / "b.png", mode="gray")
    np.testing.assert_array_equal(g, a.astype(np.float32))
    np.testing.assert_array_equal(load_mask(tmp_path / "b.png"), a)


def test_rgba_composited_over_white(tmp_path):
    a = np.zeros((1, 3, 4), np.uint8)
    a[0, 0] = [255, 0, 0, 255]  # opaque red
    a[0, 1] = [0, 0, 0, 0]  # fully transparent -> white
    a[0, 2] = [0, 0, 255, 51]  # 20 % blue over white
    Image.fromarray(a, mode="RGBA").save(tmp_path / "a.png")
    notes: list[str] = []
    img = load_image(tmp_path / "a.png", notices=notes, what="style image")
    assert img.shape == (1, 3, 3)
    np.testing.assert_allclose(img[0, 0], [1, 0, 0])
    np.testing.assert_allclose(img[0, 1], [1, 1, 1])
    np.testing.assert_allclose(img[0, 2], [0.8, 0.8, 1.0], atol=1e-6)
    assert notes == ["style image 'a.png': converted RGBA to RGB (alpha composited over white)"]


def test_opaque_rgba_drops_alpha(tmp_path):
    a = np.concatenate([RGB8, np.full((2, 3, 1), 255, np.uint8)], axis=2)
    Image.fromarray(a, mode="RGBA").save(tmp_path / "a.png")
    notes: list[str] = []
    img = load_image(tmp_path / "a.png", notices=notes)
    np.testing.assert_array_equal(img, RGB8 / np.float32(255))
    assert len(notes) == 1 and "dropped" in notes[0]


def test_la_gray_and_mask_backgrounds(tmp_path):
    a = np.array([[[0, 255], [0, 0], [255, 0]]], np.uint8)  # opaque black, clear, clear
    Image.fromarray(a, mode="LA").save(tmp_path / "la.png")
    g = load_image(tmp_path / "la.png", mode="gray")
    np.testing.assert_array_equal(g, [[0, 1, 1]])  # over white
    m = load_image(tmp_path / "la.png", mode="mask")
    np.testing.assert_array_equal(m, [[0, 0, 0]])  # over black
    rgb = load_image(tmp_path / "la.png")
    assert rgb.shape == (1, 3, 3)
    np.testing.assert_array_equal(rgb[..., 1], [[0, 1, 1]])


def test_mask_transparent_is_outside(tmp_path):
    a = np.zeros((2, 2, 4), np.uint8)
    a[0, 0] = [255, 255, 255, 255]  # painted white stroke
    a[1, 1] = [255, 255, 255, 0]  # white but transparent
    Image.fromarray(a, mode="RGBA").save(tmp_path / "m.png")
    m = load_mask(tmp_path / "m.png", what="region mask")
    assert m.dtype == np.bool_ and m.shape == (2, 2)
    np.testing.assert_array_equal(m, [[True, False], [False, False]])


def test_mask_threshold(tmp_path):
    a = np.array([[0, 127, 128, 255]], np.uint8)
    Image.fromarray(a, mode="L").save(tmp_path / "m.png")
    np.testing.assert_array_equal(load_mask(tmp_path / "m.png"), [[False, False, True, True]])


def test_16bit_gray_png(tmp_path):
    a = np.array([[0, 1, 257], [32768, 65534, 65535]], np.uint16)
    Image.fromarray(a).save(tmp_path / "g16.png")
    assert Image.open(tmp_path / "g16.png").mode.startswith("I")
    notes: list[str] = []
    g = load_image(tmp_path / "g16.png", mode="gray", notices=notes)
    assert g.dtype == np.float32 and g.shape == (2, 3)
    np.testing.assert_allclose(g, a / 65535.0, rtol=0, atol=1e-7)
    assert g[0, 1] > 0  # the low byte survives
    assert any("65535" in n for n in notes)
    rgb = load_image(tmp_path / "g16.png")
    assert rgb.shape == (2, 3, 3)
    np.testing.assert_allclose(rgb[..., 2], a / 65535.0, atol=1e-7)


def test_32bit_int_tiff_clipped_and_scaled(tmp_path):
    a = np.array([[-5, 0, 65535, 100000]], np.int32)
    Image.fromarray(a, mode="I").save(tmp_path / "i.tif")
    assert Image.open(tmp_path / "i.tif").mode == "I"
    notes: list[str] = []
    g = load_image(tmp_path / "i.tif", mode="gray", notices=notes)
    np.testing.assert_allclose(g, [[0, 0, 1, 1]])
    assert any("clipped" in n for n in notes)


def test_float_tiff(tmp_path):
    a = np.array([[0.25, -1.0, 2.0]], np.float32)
    Image.fromarray(a, mode="F").save(tmp_path / "f.tif")
    g = load_image(tmp_path / "f.tif", mode="gray")
    np.testing.assert_allclose(g, [[0.25, 0.0, 1.0]])


def test_float_tiff_with_nan_is_rejected(tmp_path):
    Image.fromarray(np.array([[0.5, np.nan]], np.float32), mode="F").save(tmp_path / "n.tif")
    with pytest.raises(InputError, match=r"guidance texture .*n\.tif.* NaN"):
        load_image(tmp_path / "n.tif", what="guidance texture", mode="gray")


def test_palette_png(tmp_path):
    p = Image.fromarray(RGB8).convert("P", palette=Image.Palette.ADAPTIVE, colors=8)
    p.save(tmp_path / "p.png")
    assert Image.open(tmp_path / "p.png").mode == "P"
    notes: list[str] = []
    img = load_image(tmp_path / "p.png", notices=notes)
    assert img.shape == (2, 3, 3)
    expected = np.asarray(p.convert("RGB")) / np.float32(255)
    np.testing.assert_array_equal(img, expected)
    assert any("palette" in n for n in notes)


def test_palette_with_transparency(tmp_path):
    p = Image.new("P", (2, 1))
    p.putpalette([255, 0, 0, 0, 255, 0] + [0] * (256 * 3 - 6))
    p.putpixel((0, 0), 0)
    p.putpixel((1, 0), 1)
    p.info["transparency"] = 1
    p.save(tmp_path / "pt.png", transparency=1)
    img = load_image(tmp_path / "pt.png")
    np.testing.assert_allclose(img[0, 0], [1, 0, 0])
    np.testing.assert_allclose(img[0, 1], [1, 1, 1])  # transparent index -> white


def test_cmyk_jpeg(tmp_path):
    cmyk = Image.new("CMYK", (4, 4), (0, 255, 255, 0))  # red
    cmyk.save(tmp_path / "c.jpg", quality=100)
    assert Image.open(tmp_path / "c.jpg").mode == "CMYK"
    notes: list[str] = []
    img = load_image(tmp_path / "c.jpg", notices=notes)
    assert img.shape == (4, 4, 3)
    np.testing.assert_allclose(img.reshape(-1, 3).mean(0), [1, 0, 0], atol=0.03)
    assert any("CMYK" in n for n in notes)


def test_cmyk_tiff_exact(tmp_path):
    Image.new("CMYK", (2, 2), (0, 0, 255, 0)).save(tmp_path / "c.tif")  # yellow
    np.testing.assert_allclose(load_image(tmp_path / "c.tif")[0, 0], [1, 1, 0])


def test_rgb_jpeg(tmp_path):
    Image.new("RGB", (5, 3), (0, 128, 255)).save(tmp_path / "c.jpeg", quality=100)
    img = load_image(tmp_path / "c.jpeg")
    assert img.shape == (3, 5, 3)
    np.testing.assert_allclose(img, np.broadcast_to([0, 128 / 255, 1], img.shape), atol=0.02)


def test_exif_orientation_applied(tmp_path):
    a = np.zeros((2, 4, 3), np.uint8)
    a[0, 0] = 255  # white top-left
    im = Image.fromarray(a)
    exif = im.getexif()
    exif[0x0112] = 6  # rotate 90 CW to display
    im.save(tmp_path / "o.png", exif=exif.tobytes())
    notes: list[str] = []
    img = load_image(tmp_path / "o.png", notices=notes)
    assert img.shape == (4, 2, 3)
    assert img[0, 1].min() == 1.0  # top-left moved to top-right
    assert any("EXIF" in n for n in notes)


def test_multiframe_uses_first(tmp_path):
    frames = [Image.new("RGB", (2, 2), c) for c in [(255, 0, 0), (0, 255, 0)]]
    frames[0].save(tmp_path / "m.tif", save_all=True, append_images=frames[1:])
    notes: list[str] = []
    img = load_image(tmp_path / "m.tif", notices=notes)
    np.testing.assert_allclose(img[0, 0], [1, 0, 0])
    assert any("2 frames" in n for n in notes)


def test_bad_mode_argument(tmp_path):
    Image.fromarray(RGB8).save(tmp_path / "a.png")
    with pytest.raises(ValueError, match="mode"):
        load_image(tmp_path / "a.png", mode="rgba")


# --------------------------------------------------------------------------------------------
# bad files
# --------------------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    p = tmp_path / "nope.png"
    with pytest.raises(InputError) as e:
        load_image(p, what="style image")
    msg = str(e.value)
    assert msg.startswith("style image file ") and str(p) in msg and "does not exist" in msg
    assert "\n" not in msg


def test_directory(tmp_path):
    with pytest.raises(InputError, match="texture .* is a directory"):
        load_image(tmp_path, what="texture")


def test_empty_file(tmp_path):
    (tmp_path / "e.png").write_bytes(b"")
    with pytest.raises(InputError, match=r"guidance texture .*e\.png.* empty"):
        load_image(tmp_path / "e.png", what="guidance texture")


@pytest.mark.parametrize(
    "name,content",
    [
        ("random.png", np.random.default_rng(0).bytes(300)),
        ("notes.txt", b"this is a text file, not an image\n" * 5),
        ("fake.jpg", b"\xff\xd8\xff\xe0" + b"\0" * 40),
    ],
)
def test_corrupt_files(tmp_path, name, content):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(InputError) as e:
        load_image(p, what="style image")
    msg = str(e.value)
    assert msg.startswith("style image ") and str(p) in msg
    assert "not a readable image" in msg and "\n" not in msg


def test_truncated_png(tmp_path):
    rng = np.random.default_rng(1)
    Image.fromarray(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(tmp_path / "f.png")
    data = (tmp_path / "f.png").read_bytes()
    (tmp_path / "t.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as e:
        load_image(tmp_path / "t.png", what="texture")
    msg = str(e.value)
    assert msg.startswith("texture ") and str(tmp_path / "t.png") in msg
    assert "not a readable image (" in msg and "truncated" in msg


def test_zero_size_image(tmp_path):
    # A structurally valid PNG header declaring 0 x 0 pixels.
    import struct
    import zlib

    def chunk(tag: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + tag + body + struct.pack(
            ">I", zlib.crc32(tag + body) & 0xFFFFFFFF
        )

    png = (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", 0, 0, 8, 2, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(b""))
        + chunk(b"IEND", b"")
    )
    (tmp_path / "z.png").write_bytes(png)
    with pytest.raises(InputError, match=r"style image .*z\.png"):
        load_image(tmp_path / "z.png", what="style image")


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores file permissions")
def test_unreadable_file(tmp_path):
    p = tmp_path / "a.png"
    Image.fromarray(RGB8).save(p)
    p.chmod(0)
    try:
        with pytest.raises(InputError, match="style image .* cannot be read"):
            load_image(p, what="style image")
    finally:
        p.chmod(0o644)


# --------------------------------------------------------------------------------------------
# saving and atomic writes
# --------------------------------------------------------------------------------------------


def test_save_png_roundtrip_float_and_uint8(tmp_path):
    rng = np.random.default_rng(2)
    f = rng.random((5, 7, 3)).astype(np.float32)
    out = save_image(tmp_path / "sub" / "dir" / "a.png", f)
    assert out == tmp_path / "sub" / "dir" / "a.png"
    back = load_image(out)
    np.testing.assert_allclose(back, f, atol=0.5 / 255 + 1e-6)
    np.testing.assert_array_equal(np.asarray(Image.open(out)), to_uint8(f))
    save_image(tmp_path / "u.png", RGB8)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "u.png")), RGB8)
    assert _leftover(tmp_path / "sub" / "dir") == ["a.png"]


def test_save_gray_bool_and_clip(tmp_path):
    save_image(tmp_path / "g.png", np.array([[-1.0, 0.5, 2.0]]))
    im = Image.open(tmp_path / "g.png")
    assert im.mode == "L"
    np.testing.assert_array_equal(np.asarray(im), [[0, 128, 255]])
    save_image(tmp_path / "b.png", np.array([[True, False]]))
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "b.png")), [[255, 0]])


def test_save_jpeg(tmp_path):
    img = np.full((8, 8, 3), [0.2, 0.4, 0.6], np.float32)
    save_image(tmp_path / "a.JPG", img)
    assert Image.open(tmp_path / "a.JPG").format == "JPEG"
    np.testing.assert_allclose(load_image(tmp_path / "a.JPG"), img, atol=0.02)


def test_save_rejects(tmp_path):
    with pytest.raises(InputError, match=r"\.bmp"):
        save_image(tmp_path / "a.bmp", RGB8)
    with pytest.raises(ValueError, match="NaN"):
        save_image(tmp_path / "a.png", np.full((2, 2), np.nan))
    with pytest.raises(ValueError):
        save_image(tmp_path / "a.png", np.zeros((2, 2, 2)))
    with pytest.raises(TypeError):
        save_image(tmp_path / "a.png", np.zeros((2, 2), np.int32))
    (tmp_path / "d.png").mkdir()
    with pytest.raises(InputError, match="directory"):
        save_image(tmp_path / "d.png", RGB8)
    assert _leftover(tmp_path) == ["d.png"]
    assert _leftover(tmp_path / "d.png") == []


def test_save_overwrites_atomically(tmp_path):
    p = tmp_path / "a.png"
    save_image(p, np.zeros((2, 2)))
    save_image(p, np.ones((3, 3)))
    assert load_image(p, mode="gray").shape == (3, 3)
    assert _leftover(tmp_path) == ["a.png"]
    umask = os.umask(0o022)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's 0o600


def test_save_image_leaves_nothing_when_encoder_fails(tmp_path):
    with pytest.raises(ValueError):
        save_image(tmp_path / "a.jpg", np.zeros((2, 2, 4), np.uint8))
    assert _leftover(tmp_path) == []


# --------------------------------------------------------------------------------------------
# resize and hashes
# --------------------------------------------------------------------------------------------


def test_resize_area_downscale_integer_factor():
    rng = np.random.default_rng(3)
    img = rng.random((8, 12, 3)).astype(np.float32)
    small = resize_image(img, (4, 6))
    assert small.shape == (4, 6, 3) and small.dtype == np.float32
    # Averages areas: the global mean is preserved and the output stays in range.
    np.testing.assert_allclose(small.mean(), img.mean(), atol=0.02)
    assert small.min() >= img.min() - 1e-6 and small.max() <= img.max() + 1e-6


def test_resize_antialiases_checkerboard():
    board = (np.indices((64, 64)).sum(0) % 2).astype(np.float32)
    small = resize_image(board, (8, 8))
    np.testing.assert_allclose(small, 0.5, atol=0.02)  # no aliasing


def test_resize_upscale_bilinear_and_constant():
    ramp = np.array([[0.0, 1.0]], np.float32)
    up = resize_image(ramp, (1, 4))
    np.testing.assert_allclose(up, [[0.0, 0.25, 0.75, 1.0]], atol=1e-6)
    const = np.full((3, 5, 3), 0.3, np.float32)
    for size in [(7, 2), (1, 1), (10, 11)]:
        np.testing.assert_allclose(resize_image(const, size), 0.3, atol=1e-6)
    same = resize_image(const, (3, 5))
    assert same is not const and np.array_equal(same, const)


def test_resize_nearest_keeps_dtype():
    m = np.array([[True, False], [False, True]])
    up = resize_image(m, (4, 4), nearest=True)
    assert up.dtype == np.bool_
    np.testing.assert_array_equal(up, np.kron(m, np.ones((2, 2), bool)))
    down = resize_image(np.kron(m, np.ones((2, 2), bool)), (2, 2), nearest=True)
    np.testing.assert_array_equal(down, m)
    with pytest.raises(ValueError):
        resize_image(m, (0, 3))


def test_hashes(tmp_path):
    (tmp_path / "f").write_bytes(b"abc")
    assert file_sha256(tmp_path / "f") == (
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    )


# --------------------------------------------------------------------------------------------
# Every format at its depth and colour space (issue 33): load -> save as the input -> load
# --------------------------------------------------------------------------------------------


def _write_format(path, kind, rng):
    import mitsuba as mi

    if kind == "png8":
        Image.fromarray((rng.random((12, 10, 3)) * 255).astype(np.uint8)).save(path)
        return None
    if kind == "jpeg":  # smooth: JPEG re-encodes smooth content nearly unchanged
        y, x = np.mgrid[:16, :16] / 15.0
        rgb = np.stack([x, y, 0.5 * (x + y)], -1)
        Image.fromarray(np.round(rgb * 255).astype(np.uint8)).save(path, quality=95)
        return None
    if kind == "png16":
        raw = (rng.random((12, 10, 3)) * 65535).astype(np.uint16)
        bmp = mi.Bitmap(raw, mi.Bitmap.PixelFormat.RGB)
        bmp.set_srgb_gamma(True)
        bmp.write(str(path))
        return raw
    raw = (rng.random((12, 10, 3)) * 0.9).astype(np.float16 if kind == "exr16" else np.float32)
    mi.Bitmap(raw, mi.Bitmap.PixelFormat.RGB).write(str(path))
    return raw


@pytest.mark.parametrize("kind, name", [("png8", "t.png"), ("png16", "t.png"),
                                        ("exr", "t.exr"), ("exr16", "t.exr"),
                                        ("jpeg", "t.jpg")])
def test_every_format_round_trips_at_its_depth(tmp_path, kind, name, rng):
    from sb_mitsuba.scene.imageio import image_format, save_texture

    src = tmp_path / name
    raw = _write_format(src, kind, rng)
    fmt = image_format(src)
    assert (fmt.bits, fmt.linear) == {"png8": (8, False), "png16": (16, False),
                                      "exr": (32, True), "exr16": (16, True),
                                      "jpeg": (8, False)}[kind]
    a = load_image(src)
    out = tmp_path / "out" / f"t{fmt.suffix}"
    save_image(out, a, fmt=fmt, quality=95)
    assert image_format(out) == fmt
    b = load_image(out)
    if kind == "jpeg":  # lossy: re-encoding moves values by a few levels
        assert np.abs(a - b).max() < 8 / 255
    else:
        assert np.array_equal(a, b) if kind in ("png8", "png16") else np.allclose(a, b, atol=2e-6)
    if kind == "png16":  # all 16 bits kept (Pillow alone would read 8)
        assert np.array_equal(np.round(a * 65535).astype(np.uint16), raw)
    if kind.startswith("exr"):  # sRGB in memory, linear in the file, at the file's precision
        import mitsuba as mi

        back = np.array(mi.Bitmap(str(out)))
        assert back.dtype == raw.dtype
        assert np.allclose(back.astype(np.float32), raw.astype(np.float32),
                           atol=1e-3 if kind == "exr16" else 1e-5)
        assert a.mean() > raw.astype(np.float32).mean()  # encoded: the loss sees sRGB
        save_texture(tmp_path / "run" / "texture.png", a, fmt)  # a run writes both
        assert (tmp_path / "run" / "texture.exr").is_file()
        assert image_format(tmp_path / "run" / "texture.png").bits == 8
