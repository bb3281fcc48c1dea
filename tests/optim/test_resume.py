"""Nothing lost (issue #7): checkpoints, resuming, the non-finite-loss guard, SIGKILL/SIGTERM.

The Python API runs on the bundled Spot scene with a shrunken ``tiny`` config; the CLI runs
are real subprocesses (``python -m sb_mitsuba.cli``) that are killed or terminated.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sb_mitsuba.config import make_config
from sb_mitsuba.optim import optimize
from sb_mitsuba.optim.checkpoint import load_checkpoint
from sb_mitsuba.optim.optimize import stylize
from sb_mitsuba.scene.imageio import load_image
from sb_mitsuba.style.style import Style

ROOT = Path(__file__).resolve().parents[2]
SPOT = ROOT / "scenes" / "spot" / "spot.xml"
STYLE = ROOT / "scenes" / "styles" / "starry_night.jpg"
#: Smaller than ``tiny``: every step is a fraction of a second on two cores.
SMALL = {"n_views": 4, "render_size": 48, "texture_size": 64, "style_size": 64}
SMALL_FLAGS = ["--preset", "tiny", "--no-previews", "--n-views", "4", "--render-size", "48",
               "--texture-size", "64", "--style-size", "64"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def style() -> Style:
    return Style(load_image(STYLE), None, "starry_night")


def stop_after(n: int):
    """A ``should_stop`` that answers True from its ``n + 1``-th poll on (after n steps)."""
    calls = {"n": 0}

    def should_stop() -> bool:
        calls["n"] += 1
        return calls["n"] > n

    return should_stop


# ------------------------------------------------------------------------------------------
# Python API
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("k, jitter", [(3, 0.0), (4, 0.0), (6, 0.0), (3, 0.2)])
def test_interrupted_then_resumed_equals_uninterrupted(spot, style, cache, tmp_path, k, jitter):
    """k: mid scale 1, at the scale change, mid scale 2; jitter: the scale jitter's draws are
    the same after a resume (objectives.jitter_scale)."""
    cfg = make_config("tiny", iterations=4, checkpoint_every=3, scale_jitter=jitter, **SMALL)
    full = stylize(spot, [style], cfg, cache_dir=cache)
    assert not full.interrupted and len(full.history) == 8

    ck = tmp_path / "checkpoint.pt"
    part = stylize(spot, [style], cfg, cache_dir=cache, should_stop=stop_after(k),
                   checkpoint_path=ck)
    assert part.interrupted and len(part.history) == k
    state = load_checkpoint(ck)
    assert (state["scale"], state["iteration"]) == divmod(k, 4)

    done = stylize(spot, [style], cfg, cache_dir=cache, resume=state,
                   checkpoint_path=tmp_path / "checkpoint2.pt")
    assert not done.interrupted
    assert done.texture.shape == full.texture.shape
    np.testing.assert_allclose(done.texture, full.texture, atol=1e-5, rtol=0)
    assert [h["iteration"] for h in done.history] == [h["iteration"] for h in full.history]
    np.testing.assert_allclose([h["total"] for h in done.history],
                               [h["total"] for h in full.history], rtol=1e-5)


def test_resume_with_other_parameters_is_refused(spot, style, cache, tmp_path):
    from sb_mitsuba.errors import InputError

    cfg = make_config("tiny", iterations=2, checkpoint_every=1, scales=1, **SMALL)
    ck = tmp_path / "checkpoint.pt"
    stylize(spot, [style], cfg, cache_dir=cache, should_stop=stop_after(1), checkpoint_path=ck)
    with pytest.raises(InputError, match="other parameters.*lr"):
        stylize(spot, [style], cfg.replace(lr=0.5), cache_dir=cache, resume=load_checkpoint(ck))


def test_corrupt_checkpoint_is_refused(tmp_path):
    from sb_mitsuba.errors import InputError

    p = tmp_path / "checkpoint.pt"
    p.write_bytes(b"\x80\x02 not a checkpoint")
    with pytest.raises(InputError, match="corrupt"):
        load_checkpoint(p)
    with pytest.raises(InputError, match="nothing to resume"):
        load_checkpoint(tmp_path / "none.pt")


def test_non_finite_loss_is_skipped_and_rolled_back(spot, style, cache, tmp_path, monkeypatch):
    """A wrapped objective returns NaN at step 5: the step is skipped, the state of the last
    good snapshot (step 3, a checkpoint boundary) is restored, texture and Adam state alike."""
    real = optimize.make_objective
    calls = {"n": 0}

    def nan_at_step_5(cfg, data, extractor, device="cpu"):
        obj = real(cfg, data, extractor, device)

        def call(img, view, window=None, scale=1.0, focus=None):
            loss, terms = obj(img, view, window, scale, focus=focus)
            calls["n"] += 1
            if calls["n"] == 5:
                return loss * float("nan"), {**terms, "total": float("nan")}
            return loss, terms

        return call

    monkeypatch.setattr(optimize, "make_objective", nan_at_step_5)
    events = []
    cfg = make_config("tiny", iterations=6, checkpoint_every=3, scales=1, **SMALL)
    ck = tmp_path / "checkpoint.pt"
    res = stylize(spot, [style], cfg, cache_dir=cache, callback=events.append,
                  checkpoint_path=ck)
    msgs = [e.message for e in events if e.message]
    assert len(msgs) == 1 and "non-finite loss at step 5" in msgs[0]
    assert "restored the last good state" in msgs[0]
    assert np.isfinite(res.texture).all()
    # step 4 was rolled back with the snapshot of step 3, step 5 skipped
    assert [h["iteration"] for h in res.history] == [0, 1, 2, 5]
    assert all(np.isfinite(h["total"]) for h in res.history)
    state = load_checkpoint(ck)  # written after step 6
    assert state["iteration"] == 6
    assert int(state["optimizer"]["state"][0]["step"]) == 4  # Adam went back to 3, then +1


# ------------------------------------------------------------------------------------------
# The CLI, killed and terminated
# ------------------------------------------------------------------------------------------


def start_run(out: Path, cache: Path, *extra: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "sb_mitsuba.cli", "run", str(SPOT), "--style", str(STYLE),
           *SMALL_FLAGS, "--out", str(out), "--cache", str(cache), *extra]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"run ended early ({proc.returncode}): "
                                 f"{proc.stderr.read().decode()[-2000:]}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError(f"no {path.name} after {timeout} s")
        time.sleep(0.05)


def test_kill_and_resume(tmp_path, cache, capsys):
    from sb_mitsuba.cli import main

    out = tmp_path / "run"
    proc = start_run(out, cache, "--iterations", "40", "--checkpoint-every", "5")
    wait_for(out / "checkpoint.pt", proc)
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=30) == -signal.SIGKILL
    state = load_checkpoint(out / "checkpoint.pt")  # complete: written atomically
    assert state["scale"] == 0 and 0 < state["iteration"] < 40
    assert not (out / "texture.png").exists()
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp") or ".tmp." in p.name]

    assert main(["run", "--resume", str(out)]) == 0, capsys.readouterr().err
    assert (out / "texture.png").is_file() and (out / "stylized.glb").is_file()
    final = load_checkpoint(out / "checkpoint.pt")
    assert (final["scale"], final["iteration"]) == (1, 40)
    assert len(final["history"]) == 80


@pytest.mark.slow  # ~40 s; the kill-and-resume test above covers resuming in CI
def test_sigterm_saves_and_resumes(tmp_path, cache, capsys):
    import json

    from sb_mitsuba.cli import main

    out = tmp_path / "run"
    proc = start_run(out, cache, "--iterations", "12", "--checkpoint-every", "2")
    wait_for(out / "checkpoint.pt", proc)
    proc.send_signal(signal.SIGTERM)
    rc = proc.wait(timeout=120)
    err = proc.stderr.read().decode()
    assert rc == 130, err[-2000:]
    assert "resume" in err and "Traceback" not in err
    assert (out / "texture.png").is_file() and (out / "checkpoint.pt").is_file()
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted"
    state = load_checkpoint(out / "checkpoint.pt")
    assert (state["scale"], state["iteration"]) < (1, 12)

    assert main(["run", "--resume", str(out)]) == 0, capsys.readouterr().err
    assert json.loads((out / "run.json").read_text())["status"] == "done"
    assert len(load_checkpoint(out / "checkpoint.pt")["history"]) == 24
