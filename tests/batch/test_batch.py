"""``stylebrush batch`` on a local Ray cluster (issue #15): 2 assets x 2 styles minus one, one
job bad; the batch is killed once the first job is finished and run again."""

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

ROOT = Path(__file__).resolve().parents[2]
SCENES = ROOT / "scenes"


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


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


# ------------------------------------------------------------------------------------------
# --check opens every file the manifest names (issue 33)
# ------------------------------------------------------------------------------------------


def test_check_reports_missing_and_unreadable_inputs_with_their_lines(tmp_path, capsys):
    from sb_mitsuba.cli import main

    write(tmp_path / "broken.png", "not an image")
    manifest = write(tmp_path / "m.toml", f"""preset = "tiny"

[[jobs]]
name = "ok"
scene = "{SCENES / 'spot' / 'spot.xml'}"
styles = ["{SCENES / 'styles' / 'starry_night.jpg'}"]

[[jobs]]
name = "missing"
scene = "{SCENES / 'spot' / 'spot.xml'}"
styles = ["nowhere.jpg"]

[[jobs]]
name = "corrupt"
scene = "{SCENES / 'spot' / 'spot.xml'}"
guide = "broken.png"
styles = ["{SCENES / 'styles' / 'starry_night.jpg'}"]
""")
    rc = main(["batch", str(manifest), "--check", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "manifest ok" not in err and "Traceback" not in err
    assert f"{manifest}:11: job 'missing': style: style image file" in err, err
    assert "nowhere.jpg' does not exist" in err
    assert f"{manifest}:16: job 'corrupt': guide: guidance texture" in err, err
    assert "not a readable image" in err
    assert "job 'ok'" not in err
    assert not (tmp_path / "out").exists()
