"""SIGTERM, then ``--resume``, in CI: a real ``stylebrush run`` subprocess is terminated as soon
as its first checkpoint appears, resumed, and must end with the texture of an uninterrupted run.

A micro configuration (two views at 48², a 32² texture, 2 × 3 steps) keeps it to seconds of
optimization; the slow variant with more steps is
``test_resume.py::test_sigterm_saves_and_resumes``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
SPOT = ROOT / "scenes" / "spot" / "spot.xml"
STYLE = ROOT / "scenes" / "styles" / "starry_night.jpg"
ITERS = 3
MICRO = ["--preset", "tiny", "--no-previews", "--n-views", "2", "--render-size", "48",
         "--texture-size", "32", "--style-size", "64", "--iterations", str(ITERS),
         "--scales", "2", "--checkpoint-every", "1"]


def test_sigterm_at_first_checkpoint_then_resume_equals_uninterrupted(tmp_path, variant):
    from sb_mitsuba.cli import main
    from sb_mitsuba.config import Config
    from sb_mitsuba.optim.checkpoint import load_checkpoint
    from sb_mitsuba.optim.optimize import stylize
    from sb_mitsuba.scene.imageio import load_image
    from sb_mitsuba.scene.scene import load_scene
    from sb_mitsuba.style.style import Style

    cache, out = tmp_path / "cache", tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "sb_mitsuba.cli", "run", str(SPOT), "--style", str(STYLE),
           *MICRO, "--out", str(out), "--cache", str(cache)]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    ck = out / "checkpoint.pt"
    t0 = time.monotonic()
    while not ck.exists():
        if proc.poll() is not None:
            raise AssertionError(f"run ended early ({proc.returncode}): "
                                 f"{proc.stderr.read().decode()[-2000:]}")
        assert time.monotonic() - t0 < 240, "no checkpoint after 240 s"
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(timeout=120)
    err = proc.stderr.read().decode()
    assert rc == 130, err[-2000:]
    assert "resume" in err and "Traceback" not in err
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted"
    assert (out / "texture.png").is_file()
    state = load_checkpoint(ck)
    stopped = (state["scale"], state["iteration"])
    assert (0, 1) <= stopped < (1, ITERS), stopped  # really mid-run

    assert main(["run", "--resume", str(out)]) == 0
    final = load_checkpoint(ck)
    assert (final["scale"], final["iteration"]) == (1, ITERS)
    assert len(final["history"]) == 2 * ITERS
    assert json.loads((out / "run.json").read_text())["status"] == "done"
    assert (out / "stylized.glb").is_file()

    # The same configuration, uninterrupted, through the Python API.
    cfg = Config(**Config.from_toml(out / "config.toml")).validate()
    full = stylize(load_scene(SPOT), [Style(load_image(STYLE), None, STYLE.stem)], cfg,
                   cache_dir=cache)
    assert not full.interrupted
    resumed = final["texture"]
    assert tuple(resumed.shape) == full.texture.shape
    np.testing.assert_allclose(resumed.numpy(), full.texture, atol=1e-5, rtol=0)
    np.testing.assert_allclose([h["total"] for h in final["history"]],
                               [h["total"] for h in full.history], rtol=1e-5)
    # The optimization did move the texture: the equality above is not that of two no-ops.
    assert np.abs(full.texture - full.original).max() > 1e-3
