"""The batch manifest (issue #15): defaults, relative paths, the cross product, and validation
messages that name the line and key at fault (exit 2, nothing written)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sb_mitsuba.batch.manifest import parse_manifest
from sb_mitsuba.cli import main
from sb_mitsuba.errors import InputError


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


# ------------------------------------------------------------------------------------------
# Manifest
# ------------------------------------------------------------------------------------------


def test_manifest_defaults_relative_paths_and_cross_product(tmp_path, monkeypatch):
    m = write(tmp_path / "lib" / "m.toml", """
preset = "tiny"
iterations = 3
no_previews = true

[[jobs]]
name = "one"
scene = "a/one.xml"
styles = ["s/x.jpg", "s/y.jpg"]
style_mask_texture = "a/mask.png"
shape = "bob"
iterations = 7
color_match = false

[cross]
assets = [{name = "m1", mesh = "a/m1.obj", texture = "a/t1.png"}, {scene = "/abs/two.xml"}]
styles = ["s/x.jpg", {name = "yy", styles = ["s/y.jpg"], tau = 10.0}]
exclude = ["two-yy"]
""")
    monkeypatch.chdir(tmp_path)  # relative paths are the manifest's, not the cwd's
    jobs = parse_manifest(Path("lib/m.toml"))
    lib = (tmp_path / "lib").resolve()
    assert [j.name for j in jobs] == ["one", "m1-x", "m1-yy", "two-x"]
    one = jobs[0].options
    assert one["scene"] == str(lib / "a" / "one.xml")
    assert one["shape"] == ["bob"]  # a name, not a path: not resolved
    assert one["style"] == [str(lib / "s" / "x.jpg"), str(lib / "s" / "y.jpg")]
    assert one["style_mask_texture"] == str(lib / "a" / "mask.png")
    assert (one["iterations"], one["preset"], one["no_previews"], one["color_match"]) == \
        (7, "tiny", True, False)
    m1yy = jobs[2].options
    assert m1yy["mesh"] == str(lib / "a" / "m1.obj") and m1yy["texture"] == str(lib / "a/t1.png")
    assert m1yy["style"] == [str(lib / "s" / "y.jpg")] and m1yy["tau"] == 10.0
    assert m1yy["iterations"] == 3  # the default
    assert jobs[3].options["scene"] == "/abs/two.xml"
    assert m.exists()


# (manifest text, line at fault, words the message must contain)
BAD = [
    ('preset = "tiny"\n[[jobs]]\nname = "a"\nscene = "s.xml"\nstyles = ["x.jpg"]\n'
     '[[jobs]]\nname = "b"\nscene = "s.xml"\nstlye = ["x.jpg"]\n', 9,
     ["jobs[1]", "'stlye'", "did you mean 'style'"]),
    ('[[jobs]]\nname = "a"\nscene = "s.xml"\nstyles = ["x.jpg"]\nn_views = "many"\n', 5,
     ["'n_views'", "wrong type", "integer"]),
    ('tau = 7.0\n[[jobs]]\nname = "a"\nscene = "s.xml"\nstyles = ["x.jpg"]\n', 1,
     ["defaults", "'tau'", "divides 180"]),
    ('[[jobs]]\nname = "a"\nscene = "s.xml"\nstyles = ["x.jpg"]\n'
     '[[jobs]]\nname = "a"\nscene = "t.xml"\nstyles = ["x.jpg"]\n', 5, ["'a' is used twice"]),
    ('[[jobs]]\nname = "a"\nscene = "s.xml"\nstyles = [1, 2]\n', 4,
     ["'styles'", "array of paths"]),
    ('[[jobs]]\nname = "a"\nscene = "s.xml"\nstyles = ["x.jpg"]\nshape = 3\n', 5,
     ["'shape'", "array of names"]),
    ('[[jobs]]\nname = "a"\nscene = s.xml\nstyles = ["x.jpg"]\n', 3, ["not valid TOML"]),
    ('[[jobs]]\nname = "a"\nscene = "s.xml"\nstyles = ["x.jpg"\n', 4, ["not valid TOML"]),
    ('[[jobs]]\nscene = "s.xml"\nstyles = ["x.jpg"]\n', 1, ["'name' is missing"]),
    ('[[jobs]]\nname = "a"\nstyles = ["x.jpg"]\n', 1, ["needs 'scene'"]),
    ('[[jobs]]\nname = "a/b"\nscene = "s.xml"\nstyles = ["x.jpg"]\n', 2, ["'name'", "folder"]),
    ('[[jobs]]\nname = "a"\nscene = "s.xml"\nstyles = ["x.jpg"]\npreset = "huge"\n', 5,
     ["'preset'", "expected one of"]),
    ('[cross]\nassets = [{scene = "s.xml"}]\nstyles = ["x.jpg"]\nexclude = ["nope"]\n', 4,
     ["exclude", "'nope'", "s-x"]),
]


@pytest.mark.parametrize("text,line,needles", BAD)
def test_invalid_manifest_names_line_and_key(tmp_path, capsys, text, line, needles):
    m = write(tmp_path / "m.toml", text)
    out = tmp_path / "out"
    assert main(["batch", str(m), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {m}:{line}: "), err
    assert all(n in err for n in needles), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # nothing written for an invalid manifest


def test_missing_manifest(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_invalid_option_values_rejected_before_anything_runs(tmp_path):
    with pytest.raises(InputError, match="cpus"):
        parse_manifest(write(tmp_path / "m.toml", '[[jobs]]\nname = "a"\nscene = "s.xml"\n'
                             'styles = ["x.jpg"]\ncpus = -1\n'))
