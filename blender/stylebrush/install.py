"""Install backend: make the CLI's environment from Blender (no ``bpy`` here).

The environment is a venv holding sb_mitsuba and its pinned dependencies (Mitsuba, Dr.Jit,
torch ...). :func:`build_commands` says how it is made: ``python -m venv DIR``, then
``DIR/bin/python -m pip install PACKAGE`` (a wheel or a checkout folder); it is looked up on
this module at each run, so a test can put quicker commands in its place. The check,
:func:`check_command` (``DIR/bin/python -m sb_mitsuba.cli --version``), always runs last.
:class:`Install` runs the steps one after another on a thread and keeps their last output
line and a progress fraction for the caller's timer, as :class:`runner.Job` does for runs.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from collections import deque
from pathlib import Path

#: About how many distributions ``pip install sb_mitsuba`` collects (its dependency tree):
#: the progress of the pip step rises with each "Collecting" line towards this.
EXPECTED_PACKAGES = 40


class InstallError(Exception):
    """Install backend cannot start; the message says what to set."""


def venv_python(venv: Path) -> Path:
    """The Python of a venv: ``bin/python`` (Linux, macOS) or ``Scripts/python.exe``."""
    return Path(venv) / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def base_python() -> str:
    """The Python the venv is made from: Blender's own (same version, so Mitsuba's and torch's
    wheels for it are the ones pip picks)."""
    return sys.executable


def find_package(explicit: str = "", source: str = "", addon_dir: Path | None = None) -> str:
    """What to ``pip install``: ``explicit`` (a wheel or a checkout folder), else ``source``
    (the add-on's Source folder preference), else the checkout the add-on runs from
    (``<repo>/blender/stylebrush``). Raises :class:`InstallError` when there is none."""
    for path in (explicit, source):
        if not path:
            continue
        p = Path(os.path.expanduser(path))
        if p.is_file() and p.suffix == ".whl":
            return str(p)
        if p.is_dir() and (p / "pyproject.toml").is_file() and (p / "sb_mitsuba").is_dir():
            return str(p)
        raise InstallError(f"{p} is neither a sb_mitsuba wheel (.whl) nor a checkout of "
                           "sb_mitsuba (a folder with pyproject.toml and sb_mitsuba/)")
    if addon_dir is not None:
        repo = Path(addon_dir).resolve().parents[1]
        if (repo / "pyproject.toml").is_file() and (repo / "sb_mitsuba").is_dir():
            return str(repo)
    raise InstallError("Nothing to install: set Preferences > Add-ons > Style Brush > Package "
                       "to a sb_mitsuba wheel (.whl) or checkout folder")


def check_folder(venv: Path) -> None:
    """A folder Install backend may use: missing, empty, or an environment already."""
    venv = Path(venv)
    if venv.is_file() or (venv.is_dir() and any(venv.iterdir())
                          and not (venv / "pyvenv.cfg").is_file()):
        raise InstallError(f"{venv} is not empty and not a Python environment: choose an "
                           "empty folder for the backend")


def build_commands(venv: Path, package: str, python: str) -> list[tuple[str, list[str], float]]:
    """The steps that make the environment: ``(label, command, share of the progress)``."""
    py = str(venv_python(venv))
    return [("creating the environment", [python, "-m", "venv", str(venv)], 0.1),
            ("installing sb_mitsuba and its dependencies",
             [py, "-m", "pip", "install", "--progress-bar", "off", package], 0.8)]


def check_command(venv: Path) -> tuple[str, list[str], float]:
    """The last step: the installed CLI answers ``--version``."""
    return ("checking stylebrush --version",
            [str(venv_python(venv)), "-m", "sb_mitsuba.cli", "--version"], 0.1)


class Install:
    """Runs the steps in order on a thread, each a subprocess whose output (stdout and stderr)
    is read line by line. The caller polls: ``poll()``, ``done``, ``fraction``, ``text``;
    ``ok`` once done; ``version`` is the check's ``stylebrush ...`` line; ``error_text()``."""

    def __init__(self, steps: list[tuple[str, list[str], float]], env: dict | None = None,
                 cwd: str | None = None) -> None:
        self.steps = steps
        self.env, self.cwd = env, cwd
        self.lines: deque[str] = deque(maxlen=200)
        self.ran: list[list[str]] = []
        self.step = 0
        self.part = 0.0
        self.text = "starting"
        self.last: dict | None = None
        self.version = ""
        self.failed: str | None = None
        self.cancelled = False
        self._proc: subprocess.Popen | None = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        for i, (label, cmd, _share) in enumerate(self.steps):
            with self._lock:
                if self.cancelled:
                    break
                self.step, self.part, self.text = i, 0.0, label
                try:
                    self._proc = subprocess.Popen(
                        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                        stdin=subprocess.DEVNULL, env=self.env, cwd=self.cwd, text=True,
                        encoding="utf-8", errors="replace", bufsize=1)
                except OSError as e:
                    self.failed = f"{label}: cannot start {cmd[0]}: {e.strerror or e}"
                    break
                self.ran.append(cmd)
            collected = 0
            for line in self._proc.stdout:
                line = line.rstrip()
                if not line:
                    continue
                self.lines.append(line)
                if line.startswith("Collecting "):
                    collected += 1
                    self.part = min(0.8, collected / EXPECTED_PACKAGES)
                elif line.startswith("Installing collected packages"):
                    self.part = 0.9
                elif line.startswith("stylebrush "):
                    self.version = line
                self.text = f"{label}: {line[:70]}"
                self.last = {"step": i, "line": line}
            rc = self._proc.wait()
            if self.cancelled:
                break
            if rc != 0:
                self.failed = f"{label} failed (exit status {rc}): {self._tail()}"
                break
            self.part = 1.0
        else:
            if not self.version:
                self.failed = "the installed CLI did not answer --version: " + self._tail()
        if self.cancelled and not self.failed:
            self.failed = "cancelled"
        self.step = len(self.steps) if not self.failed else self.step

    def _tail(self) -> str:
        tail = [ln for ln in self.lines if ln.strip()][-3:]
        return " | ".join(tail) if tail else "no output"

    def poll(self) -> list[dict]:
        return [self.last] if self.last else []

    @property
    def fraction(self) -> float:
        shares = [s for _l, _c, s in self.steps]
        total = sum(shares) or 1.0
        done = sum(shares[: self.step]) + (shares[self.step] * self.part
                                           if self.step < len(shares) else 0.0)
        return min(1.0, done / total)

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    @property
    def ok(self) -> bool:
        return self.done and self.failed is None

    @property
    def returncode(self) -> int | None:
        return None if not self.done else (0 if self.ok else 1)

    def cancel(self) -> None:
        with self._lock:
            self.cancelled = True
            if self._proc is not None and self._proc.poll() is None:
                self._proc.terminate()

    def error_text(self) -> str:
        return self.failed or ""
