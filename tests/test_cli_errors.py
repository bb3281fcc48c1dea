"""Bad input through ``stylebrush run`` (issue #7): one clear line, exit status 2, nothing written.

Every case calls :func:`sb_mitsuba.cli.main` and checks the return code, the ``error:`` line
on stderr (what is wrong and how to fix it, no traceback) and that ``--out`` was not created.
The few runs that must succeed use a small UV sphere and a micro configuration.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from sb_mitsuba.cli import COMMANDS, main
from sb_mitsuba.optim import precompute

#: A micro run: one scale, one step, two views.
MICRO = ["--preset", "tiny", "--no-previews", "--iterations", "1", "--scales", "1",
         "--n-views", "2", "--render-size", "48", "--style-size", "32", "--texture-size", "32"]


# ------------------------------------------------------------------------------------------
# Inputs, written once per module
# ------------------------------------------------------------------------------------------


def sphere_obj(path: Path, uv_scale: float = 1.0, n_lat: int = 8, n_lon: int = 12) -> Path:
    """A UV sphere with one texture coordinate per vertex (seam vertices duplicated)."""
    lines = []
    for i in range(n_lat + 1):
        th = np.pi * i / n_lat
        for j in range(n_lon + 1):
            ph = 2 * np.pi * j / n_lon
            lines.append(f"v {np.sin(th) * np.cos(ph):.6f} {np.cos(th):.6f} "
                         f"{np.sin(th) * np.sin(ph):.6f}")
    for i in range(n_lat + 1):
        for j in range(n_lon + 1):
            lines.append(f"vt {uv_scale * j / n_lon:.6f} {uv_scale * (1 - i / n_lat):.6f}")
    for i in range(n_lat):
        for j in range(n_lon):
            a = i * (n_lon + 1) + j + 1
            b, c, d = a + 1, a + n_lon + 1, a + n_lon + 2
            lines += [f"f {a}/{a} {c}/{c} {b}/{b}", f"f {b}/{b} {c}/{c} {d}/{d}"]
    path.write_text("\n".join(lines) + "\n")
    return path


def save(path: Path, arr: np.ndarray, mode: str | None = None) -> Path:
    """Write an array (float in [0, 1] or integer) as an image file."""
    a = np.asarray(arr)
    if a.dtype.kind == "f":
        a = np.round(np.clip(a, 0, 1) * 255).astype(np.uint8)
    img = Image.fromarray(a, mode) if mode else Image.fromarray(a)
    img.save(path)
    return path


def stripes(h: int, w: int, period: int = 6) -> np.ndarray:
    """Diagonal black-and-white stripes ``(h, w)`` float32 (a guide, or a style's luma)."""
    y, x = np.mgrid[:h, :w]
    return (((x + y) // period) % 2).astype(np.float32)


def xml_scene(path: Path, body: str) -> Path:
    path.write_text(f'<scene version="3.0.0">{body}</scene>\n')
    return path


def obj_shape(mesh: str, texture: str = "tex.png") -> str:
    return (f'<shape type="obj"><string name="filename" value="{mesh}"/><bsdf type="diffuse">'
            f'<texture type="bitmap" name="reflectance"><string name="filename" '
            f'value="{texture}"/></texture></bsdf></shape>')


@pytest.fixture(scope="module")
def assets(tmp_path_factory, variant) -> Path:
    d = tmp_path_factory.mktemp("inputs")
    rng = np.random.default_rng(0)
    sphere_obj(d / "sphere.obj")
    sphere_obj(d / "half_uv.obj", uv_scale=0.5)
    save(d / "tex.png", rng.random((64, 64, 3)))
    save(d / "guide.png", stripes(64, 64))
    save(d / "white.png", np.ones((64, 64)))
    corner = np.ones((64, 64), np.float32)
    corner[52:, 52:] = 0  # dark only where half_uv.obj's UVs never reach
    save(d / "guide_corner.png", corner)
    style = np.stack([stripes(64, 64, 4), rng.random((64, 64)), 1 - stripes(64, 64, 4)], -1)
    save(d / "style.png", style)
    save(d / "tiny_style.png", rng.random((8, 8, 3)))
    save(d / "thin_style.png", rng.random((20, 512, 3)))
    save(d / "mask_one_colour.png", np.zeros((64, 64)))
    few = np.zeros((64, 64))
    few[:2, :2] = 1
    save(d / "mask_few.png", few)
    good = (d / "tex.png").read_bytes()
    (d / "truncated.png").write_bytes(good[: len(good) // 3])
    (d / "random.png").write_bytes(rng.bytes(4096))
    (d / "empty.png").write_bytes(b"")
    (d / "a_folder.png").mkdir()
    (d / "nouv.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
                                "f 1 2 3\nf 1 3 4\nf 1 4 2\nf 2 4 3\n")
    (d / "quad.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
                                "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n")
    (d / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
                                "f 1/1 2/2 3/3\n")
    xml_scene(d / "scene.xml", obj_shape("sphere.obj"))
    xml_scene(d / "two.xml", obj_shape("sphere.obj") + obj_shape("sphere.obj"))
    xml_scene(d / "quad.xml", obj_shape("quad.obj"))
    xml_scene(d / "unknown_plugin.xml",
              '<shape type="blobby"><string name="filename" value="sphere.obj"/></shape>')
    (d / "malformed.xml").write_text('<scene version="3.0.0"><shape type="obj">\n')
    xml_scene(d / "missing_mesh.xml", obj_shape("nowhere.obj"))
    xml_scene(d / "missing_tex.xml", obj_shape("sphere.obj", "nowhere.png"))
    return d


@pytest.fixture()
def run(assets, tmp_path, capsys):
    """``run(*args, scene=..., style=...)`` → (rc, stderr, out folder)."""

    def call(*args: str, scene: str | None = "scene.xml", style: str | None = "style.png",
             guide: str | None = "guide.png", out: Path | None = None):
        out = out or tmp_path / "out"
        argv = ["run"] + ([str(assets / scene)] if scene else [])
        if style:
            argv += ["--style", str(assets / style)]
        if guide:
            argv += ["--guide", str(assets / guide)]
        argv += ["--out", str(out), "--cache", str(tmp_path / "cache"), *MICRO, *args]
        capsys.readouterr()
        rc = main(argv)
        return rc, capsys.readouterr().err, out

    return call


def refused(rc: int, err: str, out: Path, *needles: str) -> None:
    """Exit 2, one ``error:`` line containing every needle, no traceback, no output folder."""
    assert rc == 2, err
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in errors[0], (n, errors[0])
    assert not out.exists() or not any(out.iterdir()), sorted(out.iterdir())


# ------------------------------------------------------------------------------------------
# Missing, unreadable and corrupt files
# ------------------------------------------------------------------------------------------


def test_missing_scene(run):
    rc, err, out = run(scene="nowhere.xml")
    refused(rc, err, out, "nowhere.xml", "does not exist")


@pytest.mark.parametrize("flag,what", [("--texture", "texture"), ("--style", "style image"),
                                       ("--guide", "guidance texture"),
                                       ("--style-mask-texture", "style-mask texture")])
def test_missing_input_file(run, assets, flag, what):
    rc, err, out = run(flag, str(assets / "nowhere.png"))
    refused(rc, err, out, what, "nowhere.png", "does not exist")


def test_missing_style_image_mask(run, assets):
    rc, err, out = run("--style-image-mask", str(assets / "nowhere.png"))
    refused(rc, err, out, "style-image mask", "nowhere.png", "does not exist")


def test_input_is_a_folder_or_empty(run, assets):
    rc, err, out = run("--texture", str(assets / "a_folder.png"))
    refused(rc, err, out, "a_folder.png", "directory")
    rc, err, out = run("--texture", str(assets / "empty.png"))
    refused(rc, err, out, "empty.png", "empty (0 bytes)")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their permissions")
def test_unreadable_file(run, assets, tmp_path):
    p = tmp_path / "locked.png"
    p.write_bytes((assets / "tex.png").read_bytes())
    p.chmod(0)
    rc, err, out = run("--texture", str(p))
    refused(rc, err, out, "locked.png", "cannot be read")


@pytest.mark.parametrize("flag", ["--texture", "--style", "--guide"])
@pytest.mark.parametrize("bad,reason", [("truncated.png", "truncated"),
                                        ("random.png", "not a readable image")])
def test_corrupt_image(run, assets, flag, bad, reason):
    rc, err, out = run(flag, str(assets / bad))
    refused(rc, err, out, bad, reason, "re")  # "re-export" / "save it as PNG"


@pytest.mark.parametrize("xml,reason", [
    ("unknown_plugin.xml", 'Plugin "blobby" not found'),
    ("malformed.xml", "Parsing of XML file"),
    ("missing_mesh.xml", "nowhere.obj"),
    ("missing_tex.xml", "nowhere.png"),
])
def test_scene_rejected_by_mitsuba(run, xml, reason):
    rc, err, out = run(scene=xml)
    refused(rc, err, out, xml, "Mitsuba rejected it", reason)


# ------------------------------------------------------------------------------------------
# Geometry
# ------------------------------------------------------------------------------------------


def test_mesh_without_uvs_suggests_unwrap(run, assets):
    rc, err, out = run("--texture", str(assets / "tex.png"), scene="nouv.obj")
    refused(rc, err, out, "nouv.obj", "no texture coordinates", "--unwrap")


def test_unwrap_gives_uvs(assets):
    pytest.importorskip("xatlas")
    from sb_mitsuba.scene.scene import load_scene

    scene = load_scene(assets / "nouv.obj", texture=assets / "tex.png", unwrap=True)
    m = scene.mesh
    assert m.uvs is not None and m.uvs.shape == (len(m.vertices), 2)
    assert np.isfinite(m.uvs).all() and m.uvs.min() >= 0 and m.uvs.max() <= 1
    assert len(m.faces) == 4 and m.faces.max() < len(m.vertices)
    # every face keeps a non-degenerate UV triangle
    t = m.uvs[m.faces]
    area = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert (np.abs(area) > 1e-6).all()


@pytest.mark.parametrize("scene", ["quad.obj", "quad.xml"])
def test_quads_are_triangulated_and_stylized(run, assets, scene):
    """Blender's default OBJ export (quads): triangulated on load, as Mitsuba does (issue 33)."""
    rc, err, out = run("--texture", str(assets / "tex.png"), "--method", "nnfm", scene=scene,
                       guide=None)
    assert rc == 0, err
    assert "triangulated 1 polygons" in err
    assert (out / "texture.png").is_file() and (out / "stylized.glb").is_file()


def test_glb_in_with_its_embedded_texture(run, assets, tmp_path):
    """A GLB's base-colour image is the texture when no --texture is given (issue 33)."""
    import trimesh

    sphere = trimesh.load(assets / "sphere.obj", process=False)
    sphere.visual = trimesh.visual.TextureVisuals(uv=sphere.visual.uv,
                                                  image=Image.open(assets / "tex.png"))
    glb = tmp_path / "sphere.glb"
    sphere.export(glb)
    rc, err, out = run("--method", "nnfm", scene=str(glb), guide=None)
    assert rc == 0, err
    assert (out / "texture.png").is_file()
    assert Image.open(out / "texture.png").size == (64, 64)


def test_mesh_without_faces(run, assets, tmp_path):
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n")
    rc, err, out = run("--texture", str(assets / "tex.png"), scene=str(tmp_path / "points.obj"))
    refused(rc, err, out, "points.obj", "has no faces", "export the mesh itself")
    assert "texture coordinates" not in err


def test_unknown_shape(run):
    rc, err, out = run("--shape", "nope", scene="two.xml")
    refused(rc, err, out, "two.xml", "--shape nope", "one of shape0, shape1")


def test_degenerate_geometry(run, assets):
    rc, err, out = run("--texture", str(assets / "tex.png"), scene="flat.obj")
    refused(rc, err, out, "flat.obj", "degenerate", "zero total area")


# ------------------------------------------------------------------------------------------
# Texture formats and sizes: accepted with a notice
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["gray", "rgba", "16bit", "palette", "non_square"])
def test_texture_formats_load(assets, tmp_path, kind):
    from sb_mitsuba.scene.scene import load_scene

    rng = np.random.default_rng(1)
    p = tmp_path / f"{kind}.png"
    if kind == "gray":
        save(p, rng.random((64, 64)))
        expect = "grayscale"
    elif kind == "rgba":
        a = (rng.random((64, 64, 4)) * 255).astype(np.uint8)
        a[..., 3] = 128
        save(p, a, "RGBA")
        expect = "RGBA"
    elif kind == "16bit":
        Image.fromarray((rng.random((64, 64)) * 65535).astype(np.uint16)).save(p)
        expect = "16-bit"
    elif kind == "palette":
        Image.fromarray((rng.random((64, 64, 3)) * 255).astype(np.uint8)).quantize(16).save(p)
        expect = "palette"
    else:
        save(p, rng.random((32, 64, 3)))
        expect = "not square"
    scene = load_scene(assets / "scene.xml", texture=p, guide=assets / "guide.png")
    tex = scene.texture
    assert tex.dtype == np.float32 and tex.ndim == 3 and tex.shape[2] == 3
    assert np.isfinite(tex).all() and 0 <= tex.min() and tex.max() <= 1
    assert scene.guide.shape == tex.shape[:2]
    assert any(expect in n for n in scene.notices), scene.notices


def test_guide_and_mask_resampled_to_texture(assets, tmp_path):
    from sb_mitsuba.scene.scene import load_scene

    save(tmp_path / "g.png", stripes(40, 40))
    mask = np.zeros((96, 96))
    mask[:, 48:] = 1
    save(tmp_path / "m.png", mask)
    scene = load_scene(assets / "scene.xml", guide=tmp_path / "g.png",
                       style_mask=tmp_path / "m.png")
    assert scene.guide.shape == scene.texture.shape[:2] == (64, 64)
    assert scene.style_mask.shape[:2] == (64, 64)
    # nearest resampling keeps the mask's two flat colours
    assert set(np.unique(np.round(scene.style_mask * 255))) == {0.0, 255.0}
    assert sum("resampled" in n for n in scene.notices) == 2, scene.notices


# ------------------------------------------------------------------------------------------
# Guidance and masks
# ------------------------------------------------------------------------------------------


def test_guide_without_contours_then_nnfm_runs(run):
    rc, err, out = run(guide="white.png")
    refused(rc, err, out, "no contour lines", "--method nnfm")
    rc, err, out = run("--method", "nnfm", guide="white.png")
    assert rc == 0, err
    assert (out / "texture.png").is_file() and (out / "run.json").is_file()
    img = np.asarray(Image.open(out / "texture.png"))
    assert img.shape == (64, 64, 3)


def test_contours_invisible_in_every_view_leaves_nothing(run, assets):
    """Dark lines exist, but only where no UV reaches: found late (after precomputing),
    and the output folder the run had made is removed again."""
    rc, err, out = run("--texture", str(assets / "tex.png"), scene="half_uv.obj",
                       guide="guide_corner.png")
    refused(rc, err, out, "no contours visible", "--method nnfm")
    assert not out.exists()


def test_style_mask_colours_do_not_match_styles(run, assets):
    rc, err, out = run("--style", str(assets / "style.png"), "--style-mask-texture",
                       str(assets / "mask_one_colour.png"))
    refused(rc, err, out, "1 colour(s) but 2 styles", "one flat colour per style")


def test_two_styles_need_a_mask(run, assets):
    rc, err, out = run("--style", str(assets / "style.png"))
    refused(rc, err, out, "2 styles need a style-mask texture", "--style-mask-texture")


def test_partial_style_mask_keeps_too_few_pixels(run, assets):
    rc, err, out = run("--style-image-mask", str(assets / "mask_few.png"))
    refused(rc, err, out, "mask_few.png", "keeps only", "too few pixels")


# ------------------------------------------------------------------------------------------
# Style sizes
# ------------------------------------------------------------------------------------------


def test_style_too_small(run):
    rc, err, out = run(style="tiny_style.png")
    refused(rc, err, out, "tiny_style.png", "8x8", "too small", "at least 16")


def test_style_too_small_at_the_coarsest_scale(run):
    # 512x20 passes the size check of the file itself, but its coarse scale is 16x1 px
    rc, err, out = run("--scales", "2", style="thin_style.png")
    refused(rc, err, out, "thin_style", "coarsest of 2 scales", "too small", "--style-size")


def test_style_dictionary_over_memory_limit(run, monkeypatch, tmp_path):
    monkeypatch.setattr(precompute, "MAX_DICTIONARY_BYTES", 2**20)
    rc, err, out = run()
    refused(rc, err, out, "style", "MiB", "over the limit of 1 MiB", "--style-size")
    # refused before building: nothing was computed into the cache either
    cache = tmp_path / "cache"
    assert not cache.exists() or not list(cache.glob("style_dict_*"))


# ------------------------------------------------------------------------------------------
# Parameters
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("args,needles", [
    (["--tau", "7"], ["tau = 7.0", "divides 180"]),
    (["--iterations", "-1"], ["iterations = -1", ">= 0"]),
    (["--lr", "0"], ["lr = 0.0", "> 0"]),
    (["--beta", "2"], ["beta = 2.0", "[0, 1]"]),
    (["--preset", "huge"], ["--preset", "invalid choice", "'huge'", "--help"]),
    (["--iterations", "many"], ["--iterations", "invalid int value"]),
    (["--bogus-flag"], ["unrecognized arguments", "--bogus-flag"]),
])
def test_parameter_out_of_range(run, args, needles):
    rc, err, out = run(*args)
    refused(rc, err, out, *needles)


@pytest.mark.parametrize("command", [[], *([c] for c in COMMANDS), ["guidance", "preview"],
                                     ["guidance", "generate"]])
def test_every_command_prints_its_help(command, capsys):
    """``--help`` works for every command (argparse %-formats help texts: a config field's
    help with a bare "%" broke ``run --help``)."""
    with pytest.raises(SystemExit) as e:
        main([*command, "--help"])
    assert e.value.code == 0
    assert "usage: stylebrush" in capsys.readouterr().out


@pytest.mark.parametrize("toml,needles", [
    ("iterations = 3\nwarp_speed = 9\n", ["unknown keys", "warp_speed"]),
    ("iterations = = 3\n", ["not valid TOML"]),
    ('seed = "zero"\n', ["seed = 'zero'", "wrong type", "an integer"]),
    ("beta = -0.5\n", ["beta = -0.5", "[0, 1]"]),
])
def test_bad_config_file(run, tmp_path, toml, needles):
    p = tmp_path / "c.toml"
    p.write_text(toml)
    rc, err, out = run("--config", str(p))
    refused(rc, err, out, *needles)


def test_missing_config_file(run, tmp_path):
    rc, err, out = run("--config", str(tmp_path / "none.toml"))
    refused(rc, err, out, "none.toml", "does not exist")


def test_debug_shows_the_traceback(assets, tmp_path):
    from sb_mitsuba.errors import InputError

    out = tmp_path / "never"
    with pytest.raises(InputError, match="--method nnfm"):
        main(["--debug", "run", str(assets / "scene.xml"), "--style", str(assets / "style.png"),
              "--guide", str(assets / "white.png"), "--out", str(out), *MICRO])
    assert not out.exists()


def test_the_command_skips_teardown_but_keeps_its_output_and_status(tmp_path):
    """``stylebrush`` (:func:`sb_mitsuba.cli.console`) ends the process without the
    interpreter's teardown: its exit status is main's, and what it printed to a pipe (block
    buffered) arrives; an exit handler, which a normal exit would run, does not run."""
    code = ("import atexit, sys; from sb_mitsuba.cli import console; "
            "atexit.register(lambda: print('teardown ran')); "
            f"sys.argv = ['stylebrush', 'eval', {str(tmp_path / 'none')!r}]; "
            "print('buffered', end=''); console()")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, cwd=tmp_path)
    assert p.returncode == 2, p.stderr
    assert p.stdout == "buffered"
    assert "is not a finished run folder" in p.stderr and "Traceback" not in p.stderr


# ------------------------------------------------------------------------------------------
# The output folder
# ------------------------------------------------------------------------------------------


def test_existing_output_folder_is_refused_and_untouched(run, tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "texture.png").write_bytes(b"precious")
    (out / "notes.txt").write_text("mine")
    before = {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir()}
    rc, err, _ = run(out=out)
    assert rc == 2 and "already exists and is not empty" in err and "--force" in err
    assert "Traceback" not in err
    assert {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.iterdir()} == before


# ------------------------------------------------------------------------------------------
# Faults a long job meets (issue #15): full disks, unwritable folders, huge images, bad
# geometry, unusual paths. Each: a message, a non-zero exit, no traceback, nothing lost.
# ------------------------------------------------------------------------------------------


def _png_header_only(path: Path, width: int, height: int) -> Path:
    """A PNG whose header says ``width`` x ``height`` RGB, with (almost) no pixel data: what a
    decoder would allocate is known from the header alone."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr)
                     + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))
    return path


@pytest.mark.parametrize("flag", ["--texture", "--style", "--guide"])
def test_image_too_large_to_decode_is_refused_from_its_header(run, tmp_path, flag):
    from sb_mitsuba.scene.imageio import MAX_PIXELS

    big = _png_header_only(tmp_path / "huge.png", 40000, 30000)  # 1.2 Gpx: 13 GiB as float32
    t0 = time.perf_counter()
    rc, err, out = run(flag, str(big))
    refused(rc, err, out, "huge.png", "40000x30000", f"{MAX_PIXELS / 1e6:.0f} Mpx")
    assert time.perf_counter() - t0 < 30  # refused from the header, not after decoding


def test_scene_bitmap_too_large_is_refused_before_mitsuba_decodes_it(run, assets, tmp_path):
    (tmp_path / "sphere.obj").write_bytes((assets / "sphere.obj").read_bytes())
    _png_header_only(tmp_path / "huge.png", 40000, 30000)
    xml_scene(tmp_path / "big.xml", obj_shape("sphere.obj", "huge.png"))
    rc, err, out = run(scene=str(tmp_path / "big.xml"))
    refused(rc, err, out, "huge.png", "40000x30000", "limit")


@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_non_finite_vertices(run, assets, tmp_path, bad):
    text = (assets / "sphere.obj").read_text().replace("v 0.000000 1.000000 0.000000",
                                                       f"v {bad} 1.000000 0.000000", 1)
    assert bad in text
    p = tmp_path / f"{bad}.obj"
    p.write_text(text)
    rc, err, out = run("--texture", str(assets / "tex.png"), scene=str(p))
    refused(rc, err, out, f"{bad}.obj", "vertex position")  # Mitsuba's OBJ reader or ours


def test_degenerate_uvs(run, assets, tmp_path):
    lines = [ln if not ln.startswith("vt ") else "vt 0.5 0.5"
             for ln in (assets / "sphere.obj").read_text().splitlines()]
    p = tmp_path / "one_uv.obj"
    p.write_text("\n".join(lines) + "\n")
    rc, err, out = run("--texture", str(assets / "tex.png"), scene=str(p))
    refused(rc, err, out, "one_uv.obj", "texture coordinates", "zero area")


def test_non_finite_uvs(run, assets, tmp_path):
    text = (assets / "sphere.obj").read_text()
    i = text.index("vt ")
    p = tmp_path / "nan_uv.obj"
    p.write_text(text[:i] + "vt nan 0.5\n" + text[text.index("\n", i) + 1:])
    rc, err, out = run("--texture", str(assets / "tex.png"), scene=str(p))
    refused(rc, err, out, "nan_uv.obj", "non-finite texture coordinates")


def test_paths_with_spaces_and_non_ascii(assets, tmp_path, capsys):
    d = tmp_path / "my assets ä" / "ünïcødé folder"
    d.mkdir(parents=True)
    for src, dst in (("sphere.obj", "sphère mesh.obj"), ("tex.png", "tèx ture.png"),
                     ("style.png", "stÿle 画.png"), ("guide.png", "guíde.png")):
        (d / dst).write_bytes((assets / src).read_bytes())
    xml_scene(d / "scène.xml", obj_shape("sphère mesh.obj", "tèx ture.png"))
    out = tmp_path / "out put ø"
    rc = main(["run", str(d / "scène.xml"), "--style", str(d / "stÿle 画.png"), "--guide",
               str(d / "guíde.png"), "--out", str(out), "--cache", str(tmp_path / "cäche"),
               *MICRO])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert (out / "texture.png").is_file() and (out / "stylized.glb").is_file()
    import json

    info = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert info["status"] == "done" and "stÿle 画.png" in info["styles"][0]


def test_output_folder_below_a_file(run, tmp_path):
    f = tmp_path / "a_file"
    f.write_text("precious")
    rc, err, out = run(out=f / "out")
    refused(rc, err, out, "a_file", "cannot be created")
    assert f.read_text() == "precious"


def _mount_tmpfs(path: Path, *options: str) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        return False
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(options), "tmpfs", str(path)],
                       capture_output=True)
    return r.returncode == 0


@pytest.fixture()
def tmpfs(tmp_path):
    """``tmpfs(name, *options)``: a fresh tmpfs mounted under tmp_path (root only; unmounted
    after the test)."""
    mounted = []

    def make(name: str, *options: str) -> Path:
        p = tmp_path / name
        if not _mount_tmpfs(p, *options):
            pytest.skip("needs root and tmpfs mounts (a small filesystem to fill)")
        mounted.append(p)
        return p

    yield make
    for p in reversed(mounted):
        subprocess.run(["umount", "-l", str(p)], capture_output=True)


def test_output_folder_on_a_read_only_filesystem(run, tmpfs):
    ro = tmpfs("ro", "ro", "size=1m")
    rc, err, out = run(out=ro / "out")
    refused(rc, err, out, "out", "cannot be created", "Read-only")


def test_disk_full_keeps_the_last_checkpoint_then_resumes(assets, tmp_path, tmpfs):
    """The output folder's filesystem fills up mid-run: a clear error, exit 1, the last
    checkpoint intact (and loadable); with space freed, --resume finishes the run."""
    from sb_mitsuba.optim.checkpoint import load_checkpoint

    disk = tmpfs("disk", "size=4m")
    out = disk / "run"
    cmd = [sys.executable, "-m", "sb_mitsuba.cli", "--variant", "llvm_ad_rgb", "run",
           str(assets / "scene.xml"), "--style", str(assets / "style.png"), "--guide",
           str(assets / "guide.png"), "--out", str(out), "--cache", str(tmp_path / "cache"),
           *MICRO, "--iterations", "60", "--checkpoint-every", "3"]
    log = tmp_path / "run.log"  # a file, not a pipe: the progress bars would fill a pipe
    with open(log, "wb") as f:
        proc = subprocess.Popen(cmd, stdout=f, stderr=f, stdin=subprocess.DEVNULL,
                                env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    t0 = time.monotonic()
    while not (out / "checkpoint.pt").exists():
        assert proc.poll() is None, log.read_text()[-2000:]
        assert time.monotonic() - t0 < 120
        time.sleep(0.05)
    with contextlib.suppress(OSError), open(disk / "filler", "wb", buffering=0) as f:
        while True:  # fill the disk
            f.write(b"\0" * 65536)
    rc = proc.wait(timeout=180)
    err = log.read_text()
    assert rc == 1, err[-2000:]
    assert "No space left on device" in err and "--resume" in err, err[-2000:]
    assert "Traceback" not in err
    state = load_checkpoint(out / "checkpoint.pt")  # the last good one, intact
    assert 0 < state["iteration"] <= 60
    assert not [p for p in out.iterdir() if ".tmp" in p.name]  # no half-written files left
    (disk / "filler").unlink()
    r = subprocess.run([sys.executable, "-m", "sb_mitsuba.cli", "run", "--resume", str(out)],
                       capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    assert r.returncode == 0, r.stderr[-2000:]
    assert (out / "texture.png").is_file()
