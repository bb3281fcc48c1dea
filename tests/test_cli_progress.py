"""``stylebrush run --progress json``: every stdout line is one JSON object, phases in order,
a final status line; a SIGINT gives an ``interrupted`` final line with a checkpoint."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SPOT = ROOT / "scenes" / "spot" / "spot.xml"
STYLE = ROOT / "scenes" / "styles" / "starry_night.jpg"
FLAGS = ["--preset", "tiny", "--no-previews", "--n-views", "4", "--render-size", "48",
         "--texture-size", "64", "--style-size", "64", "--progress", "json"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "sb_mitsuba.cli", "run", str(SPOT), "--style", str(STYLE),
            *FLAGS, *args]


def env() -> dict:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(ROOT), e.get("PYTHONPATH", "")])
    return e


def phase_key(phase: str) -> tuple[int, int]:
    """Where a phase may come: the style dictionaries per scale, then the other set-up phases
    per scale, then the scales, then outputs."""
    kind = phase.split()[0]
    if kind == "outputs":
        return (3, 0)
    k = int(phase.split()[-1].split("/")[0])
    return ({"dictionary": 0, "scale": 2}.get(kind, 1), k)


def check_updates(lines: list[dict]) -> None:
    firsts: list[str] = []
    last_step: dict[str, int] = {}
    for ln in lines:
        assert set(ln) >= {"phase", "step", "total", "seconds_left", "elapsed"}, ln
        assert ln["phase"].split()[0] in ("fragments", "contours", "dictionary", "scale",
                                           "outputs"), ln
        assert 0 <= ln["step"] <= ln["total"], ln
        assert ln["seconds_left"] is None or ln["seconds_left"] >= 0, ln
        assert ln["step"] >= last_step.get(ln["phase"], 0), ln
        last_step[ln["phase"]] = ln["step"]
        if ln["phase"] not in firsts:
            firsts.append(ln["phase"])
    keys = [phase_key(p) for p in firsts]
    assert keys == sorted(keys), firsts
    elapsed = [ln["elapsed"] for ln in lines]
    assert elapsed == sorted(elapsed)


def test_json_progress_done(cache, tmp_path):
    out = tmp_path / "run"
    p = subprocess.run(cli("--out", str(out), "--cache", str(cache)), capture_output=True,
                       text=True, env=env(), timeout=600)
    assert p.returncode == 0, p.stderr
    lines = [json.loads(s) for s in p.stdout.splitlines()]  # every line parses
    *updates, final = lines
    check_updates(updates)
    phases = [u["phase"] for u in updates]
    assert "scale 1/2" in phases and "scale 2/2" in phases and phases[-1] == "outputs"
    assert any(p.startswith("dictionary") for p in phases)  # a fresh cache builds it
    steps = [u for u in updates if u["phase"] == "scale 2/2"]
    assert [u["step"] for u in steps] == list(range(1, 7))
    assert all("loss" in u for u in steps) and steps[-1]["seconds_left"] == 0
    assert final["status"] == "done" and final["checkpoint"] is None
    assert Path(final["texture"]).is_file() and Path(final["glb"]).is_file()
    assert Path(final["out"]) == out


def test_json_progress_interrupted(cache, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(cli("--out", str(out), "--cache", str(cache)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env())
    lines = []
    for s in proc.stdout:
        lines.append(json.loads(s))
        if lines[-1].get("phase") == "scale 1/2" and lines[-1]["step"] == 2:
            proc.send_signal(signal.SIGINT)
    proc.wait(timeout=600)
    assert proc.returncode == 130, proc.stderr.read()
    *updates, final = lines
    check_updates(updates)
    assert final["status"] == "interrupted" and final["glb"] is None
    assert Path(final["checkpoint"]).is_file()
    assert not any(u["phase"] == "outputs" for u in updates)
