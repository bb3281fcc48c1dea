"""``stylebrush batch`` (issue #15): manifest parsing and validation, the command line each job
runs, job states, and a real batch on a local Ray cluster that is killed and run again."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sb_mitsuba.batch import (
    Job,
    error_text,
    job_state,
    last_phase,
    parse_manifest,
    run_argv,
    status_path,
)
from sb_mitsuba.cli import build_parser, main
from sb_mitsuba.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"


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


# ------------------------------------------------------------------------------------------
# One job
# ------------------------------------------------------------------------------------------


def test_run_argv_is_what_run_parses(tmp_path):
    """The command line of a job, parsed by `stylebrush run`'s own parser, gives back every
    option of the job."""
    opts = {"scene": "/d/s p ä.xml", "guide": "/d/g.png", "style": ["/d/x.jpg", "/d/y.jpg"],
            "style_image_mask": ["/d/mx.png", "/d/my.png"], "style_mask_texture": "/d/m.png",
            "preset": "tiny", "no_previews": True, "unwrap": True, "iterations": 7,
            "tv_weight": 1e-5, "color_match": False, "method": "nnfm"}
    argv = run_argv(Job("j", opts), tmp_path, variant="llvm_ad_rgb", cache="/c", resume=False)
    a = build_parser().parse_args(argv)
    assert (a.command, a.variant, a.scene, a.guide, a.style, a.style_image_mask) == \
        ("run", "llvm_ad_rgb", opts["scene"], "/d/g.png", opts["style"], opts["style_image_mask"])
    assert (a.style_mask_texture, a.preset, a.no_previews, a.unwrap) == \
        ("/d/m.png", "tiny", True, True)
    assert (a.iterations, a.tv_weight, a.color_match, a.method) == (7, 1e-5, False, "nnfm")
    assert (a.cache, a.out, a.force) == ("/c", str(tmp_path / "j"), True)
    r = build_parser().parse_args(run_argv(Job("j", opts), tmp_path, variant="auto",
                                           cache="/c", resume=True))
    assert r.resume == str(tmp_path / "j") and r.style == []


def test_job_state(tmp_path):
    d = tmp_path / "j"
    assert job_state(tmp_path, "j") == "new"
    write(d / "run.json", json.dumps({"status": "running"}))
    assert job_state(tmp_path, "j") == "new"  # no checkpoint: start again
    write(d / "checkpoint.pt", "x")
    assert job_state(tmp_path, "j") == "resume"
    write(status_path(tmp_path, "j"), json.dumps({"status": "failed", "error": "e"}))
    assert job_state(tmp_path, "j") == "failed"
    write(d / "run.json", json.dumps({"status": "done"}))
    assert job_state(tmp_path, "j") == "failed"  # done needs the texture too
    write(d / "texture.png", "x")
    assert job_state(tmp_path, "j") == "done"  # run.json wins over an old status file


def test_error_text():
    assert error_text("note: x\nerror: style image s.jpg is corrupt\n", 2) == \
        "style image s.jpg is corrupt"
    tb = "Traceback (most recent call last):\n  File x\nRuntimeError: boom\n"
    assert error_text(tb, 1) == "crashed: RuntimeError: boom"
    assert error_text("", -signal.SIGKILL) == "killed by SIGKILL (out of memory?)"
    assert error_text("", -signal.SIGSEGV) == "killed by SIGSEGV"


def test_last_phase(tmp_path):
    log = write(tmp_path / "j.log", "$ python -m sb_mitsuba.cli run\n"
                "       fragments: 100%|####| 8/8 [00:00<00:00]\n"
                "       scale 1/2:  10%|#   | 1/10 [00:01<00:09]\r"
                "       scale 1/2:  40%|##  | 4/10 [00:02<00:06, loss=0.5]\r")
    assert last_phase(log) == "scale 1/2 40%"
    with open(log, "a") as f:
        f.write('{"phase": "scale 2/2", "step": 3, "total": 4, "elapsed": 1.0}\n')
    assert last_phase(log) == "scale 2/2 75%"
    assert last_phase(tmp_path / "none.log") == ""


def test_invalid_option_values_rejected_before_anything_runs(tmp_path):
    with pytest.raises(InputError, match="cpus"):
        parse_manifest(write(tmp_path / "m.toml", '[[jobs]]\nname = "a"\nscene = "s.xml"\n'
                             'styles = ["x.jpg"]\ncpus = -1\n'))


# ------------------------------------------------------------------------------------------
# A real batch on a local Ray cluster: 2 assets x 2 styles minus one, one job bad
# ------------------------------------------------------------------------------------------

MICRO = """
preset = "tiny"
no_previews = true
n_views = 4
render_size = 48
texture_size = 64
style_size = 64
iterations = 2

[cross]
assets = [{{name = "spot", scene = "{spot}"}}, {{name = "bob", scene = "{bob}"}}]
styles = ["{style}", {{name = "bad", styles = ["bad style.jpg"]}}]
exclude = ["bob-bad"]
"""


def _done(run_json: Path) -> bool:
    try:
        return json.loads(run_json.read_text()).get("status") == "done"
    except (OSError, ValueError):
        return False


def test_batch_on_ray_killed_and_rerun(tmp_path):
    pytest.importorskip("ray")
    d = tmp_path / "lib ä"  # a space and a non-ASCII character in every path
    write(d / "bad style.jpg", "this is not a JPEG\n")
    m = write(d / "manifest.toml", MICRO.format(spot=SCENES / "spot" / "spot.xml",
                                                bob=SCENES / "bob" / "bob.xml",
                                                style=SCENES / "styles" / "starry_night.jpg"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "sb_mitsuba.cli", "--variant", "llvm_ad_rgb", "batch", str(m),
           "--out", str(out), "--max-parallel", "2", "--cache", str(tmp_path / "cache"),
           "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    # 1. Start, and kill the whole batch (its process group) once the first job is finished.
    log1 = open(tmp_path / "batch1.log", "wb")
    proc = subprocess.Popen(cmd, stdout=log1, stderr=subprocess.STDOUT, env=env,
                            start_new_session=True, stdin=subprocess.DEVNULL)
    first = out / "spot-starry_night" / "run.json"
    t0 = time.monotonic()
    while not _done(first):
        assert proc.poll() is None, (tmp_path / "batch1.log").read_text()[-3000:]
        assert time.monotonic() - t0 < 240, "first job not done after 240 s"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    finished = {p.name: p.stat().st_mtime_ns for p in (out / "spot-starry_night").iterdir()}
    assert "texture.png" in finished and "stylized.glb" in finished
    # The killed batch's runs stop too (their parent died); none runs on unattended.
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and _runs_writing_to(out):
        time.sleep(0.5)
    assert not _runs_writing_to(out)

    # 2. Run the same command again: the finished job is not redone, the others complete.
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=400)
    assert r.returncode == 1, r.stdout + r.stderr  # one job failed, after the others ran
    assert "skip  spot-starry_night: finished" in r.stdout
    assert {p.name: p.stat().st_mtime_ns for p in (out / "spot-starry_night").iterdir()} == \
        finished
    assert _done(out / "bob-starry_night" / "run.json")
    assert (out / "bob-starry_night" / "texture.png").is_file()
    rows = {row["name"]: row for row in csv.DictReader(open(out / "batch.csv"))}
    assert {k: v["status"] for k, v in rows.items()} == {
        "spot-starry_night": "done", "spot-bad": "failed", "bob-starry_night": "done"}
    assert "bad style.jpg" in rows["spot-bad"]["error"]
    assert "not a readable image" in rows["spot-bad"]["error"]
    from PIL import Image

    with Image.open(out / "batch.png") as im:
        assert im.height > 3 * 100 and im.width > 500
    assert "Traceback" not in r.stderr


def _runs_writing_to(out: Path) -> list[int]:
    """Pids of `stylebrush run` processes whose command line names ``out``."""
    pids = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().decode("utf-8", "replace")
            state = (p / "stat").read_text().split(")")[-1].split()[0]
        except OSError:
            continue
        if "sb_mitsuba.cli" in cmd and str(out) in cmd and state != "Z":
            pids.append(int(p.name))
    return pids
