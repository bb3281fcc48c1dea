"""One batch job (issue #15): the command line it runs, its state on disk, its error line and
its phase."""

from __future__ import annotations

import json
import signal
from pathlib import Path

from sb_mitsuba.batch.jobs import error_text, job_state, last_phase, run_argv, status_path
from sb_mitsuba.batch.manifest import Job
from sb_mitsuba.cli import build_parser


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_run_argv_is_what_run_parses(tmp_path):
    """The command line of a job, parsed by `stylebrush run`'s own parser, gives back every
    option of the job."""
    opts = {"scene": "/d/s p ä.xml", "guide": "/d/g.png", "style": ["/d/x.jpg", "/d/y.jpg"],
            "style_image_mask": ["/d/mx.png", "/d/my.png"], "style_mask_texture": "/d/m.png",
            "preset": "tiny", "no_previews": True, "unwrap": True, "iterations": 7,
            "tv_weight": 1e-5, "color_match": False, "method": "nnfm", "shape": ["a", "b"]}
    argv = run_argv(Job("j", opts), tmp_path, variant="llvm_ad_rgb", cache="/c", resume=False)
    a = build_parser().parse_args(argv)
    assert (a.command, a.variant, a.scene, a.guide, a.style, a.style_image_mask) == \
        ("run", "llvm_ad_rgb", opts["scene"], "/d/g.png", opts["style"], opts["style_image_mask"])
    assert (a.style_mask_texture, a.preset, a.no_previews, a.unwrap) == \
        ("/d/m.png", "tiny", True, True)
    assert (a.iterations, a.tv_weight, a.color_match, a.method) == (7, 1e-5, False, "nnfm")
    assert a.shape == ["a", "b"]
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
