"""Find and drive the project's ``stylebrush`` CLI in a subprocess (no ``bpy`` here).

Blender's interpreter has neither torch nor Mitsuba, so the add-on runs the CLI of the
project's own environment. :func:`find_cli` resolves which command to run; :class:`Job` runs
it, reads ``--progress json`` lines (one JSON object per stdout line, see
``sb_mitsuba.display.JsonProgress``) on a thread and keeps stderr for error messages; the caller
polls it from a timer, so Blender stays responsive.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import signal
import subprocess
import threading
from collections import deque
from pathlib import Path

#: Environment variable naming the project's Python (or its environment folder).
ENV_VAR = "STYLEBRUSH_PYTHON"

#: The one run in flight: {"job": Job, "info": dict, "kind": "stylize" | "preview" |
#: "install"}; "live": how many times the run's live texture was shown (kept after it ends).
RUN: dict = {"job": None, "info": None, "kind": None, "finish": None, "text": "", "live": 0}


class CliNotFound(Exception):
    """No usable ``stylebrush`` CLI; the message says what was tried and what to set."""


def _python_in(env_dir: Path) -> Path | None:
    for rel in ("bin/python", "bin/python3", "Scripts/python.exe"):
        p = env_dir / rel
        if p.is_file():
            return p
    return None


def _command_for(path: Path) -> list[str] | None:
    """The command prefix for a path: an environment folder, its python, or ``stylebrush``."""
    if path.is_dir():
        py = _python_in(path)
        return [str(py), "-m", "sb_mitsuba.cli"] if py else None
    if not path.is_file():
        return None
    if path.name.lower().startswith("stylebrush"):
        return [str(path)]
    return [str(path), "-m", "sb_mitsuba.cli"]


def find_cli(preference: str = "", environ: dict | None = None,
             addon_dir: Path | None = None) -> tuple[list[str], str]:
    """Resolve the CLI: ``(command prefix, where it was found)``.

    Tried in order: the add-on preference (an environment folder, its python, or the
    ``stylebrush`` script), the ``STYLEBRUSH_PYTHON`` environment variable (same forms), the
    ``.venv`` of the checkout the add-on runs from (``<repo>/blender/stylebrush``), and
    ``stylebrush`` on ``PATH``. Raises :class:`CliNotFound` with a one-line message otherwise.
    """
    environ = os.environ if environ is None else environ
    tried = []
    if preference:
        p = Path(os.path.expanduser(preference))
        cmd = _command_for(p)
        if cmd:
            return cmd, "preference"
        raise CliNotFound(f"the Style Brush preference points at {p}, which is neither the "
                          "project's environment folder, its python, nor the stylebrush script")
    if environ.get(ENV_VAR):
        p = Path(environ[ENV_VAR])
        cmd = _command_for(p)
        if cmd:
            return cmd, ENV_VAR
        tried.append(f"{ENV_VAR}={p} (not found)")
    if addon_dir is not None:
        repo = Path(addon_dir).resolve().parents[1]
        if (repo / "sb_mitsuba").is_dir():  # the add-on runs from a checkout
            py = _python_in(repo / ".venv")
            if py:
                return [str(py), "-m", "sb_mitsuba.cli"], "checkout"
            tried.append(f"{repo / '.venv'} (not set up: make setup)")
    exe = shutil.which("stylebrush", path=environ.get("PATH"))
    if exe:
        return [exe], "PATH"
    tried.append("stylebrush on PATH")
    raise CliNotFound("Style Brush CLI not found (tried " + ", ".join(tried) + "): set "
                      "Preferences > Add-ons > Style Brush > Project Python to the project's "
                      ".venv (or its bin/python)")


def child_env(pythonpath: str = "", environ: dict | None = None) -> dict:
    """The environment of the CLI: Blender's, without its Python settings, plus ``pythonpath``
    (a project source folder to run instead of the installed package) when given."""
    env = dict(os.environ if environ is None else environ)
    env.pop("PYTHONHOME", None)
    if pythonpath:
        env["PYTHONPATH"] = os.pathsep.join([pythonpath] + [p for p in
                                            env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env["PYTHONUNBUFFERED"] = "1"
    return env


def describe(update: dict | None) -> str:
    """One line for the status bar: ``scale 1/2: 3/6, 7 s left in this phase``."""
    if not update:
        return "starting"
    text = f"{update['phase']}: {update['step']}/{update['total']}"
    left = update.get("seconds_left")
    if left is not None:
        text += (f", {left:.0f} s" if left < 120 else f", {left / 60:.0f} min") + \
            " left in this phase"
    return text


def _index(token: str) -> tuple[int, int]:
    """``"2/3"`` -> ``(1, 3)`` (0-based index, count); ``(0, 1)`` if it is not that."""
    try:
        k, n = token.split("/")
        return max(0, int(k) - 1), max(1, int(n))
    except ValueError:
        return 0, 1


def fraction(update: dict | None, scales: int) -> float:
    """Overall progress in [0, 1], rising through the CLI's phases (see
    ``sb_mitsuba.display.JsonProgress``) in their order: set-up 5 % (the style dictionaries
    ``dictionary j/m k/N`` of every scale first, then ``fragments`` and ``contours`` per scale),
    the optimization (``scale k/N``) 90 %, ``outputs`` the rest."""
    if not update:
        return 0.0
    words = update["phase"].split()
    part = min(1.0, update["step"] / max(1, update["total"]))
    if words[0] == "outputs":
        return 0.97
    k, n = _index(words[-1])
    if words[0] == "scale":
        return 0.05 + 0.9 * min(1.0, (k + part) / max(1, n, scales))
    if words[0] == "dictionary":  # the first third of the set-up
        if len(words) == 3:  # "dictionary j/m k/N"
            j, m = _index(words[1])
            part = (j + part) / m
        return 0.05 / 3 * (k + part) / n
    kinds = ("fragments", "contours")
    i = kinds.index(words[0]) if words[0] in kinds else 0
    return 0.05 * (1 / 3 + 2 / 3 * (k + (i + part) / len(kinds)) / n)


class Job:
    """A CLI subprocess whose stdout lines are JSON progress updates.

    ``poll()`` (call it from a timer) returns the updates read since the last call; ``done``
    says the process has ended and its output is read; ``final`` is the CLI's last status line
    (``{"status": "done" | "interrupted", ...}``) or None; ``error_text()`` the CLI's error.
    ``last`` is the last progress update (one with a ``phase``); ``--live-every`` lines
    (``{"live": PNG, "scale": k}``) are returned by ``poll()`` too but leave ``last`` as it is.
    """

    def __init__(self, cmd: list[str], env: dict | None = None, cwd: str | None = None) -> None:
        self.cmd = cmd
        kw = {}
        if os.name == "posix":
            kw["start_new_session"] = True  # Ctrl-C in Blender's terminal does not reach it
        else:
            kw["creationflags"] = subprocess.CREATE_NEW_PROCESS_GROUP  # type: ignore[attr-defined]
        try:
            self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                         stdin=subprocess.DEVNULL, env=env, cwd=cwd, text=True,
                                         encoding="utf-8", errors="replace", bufsize=1, **kw)
        except OSError as e:
            raise CliNotFound(f"cannot start {cmd[0]}: {e.strerror or e}") from None
        self.lines: queue.Queue = queue.Queue()
        self.stderr: deque[str] = deque(maxlen=200)
        self.last: dict | None = None
        self.final: dict | None = None
        self.cancelled = False
        self._threads = [threading.Thread(target=self._read_stdout, daemon=True),
                         threading.Thread(target=self._read_stderr, daemon=True)]
        for t in self._threads:
            t.start()

    def _read_stdout(self) -> None:
        for line in self.proc.stdout:
            line = line.strip()
            if not line:
                continue
            try:
                obj = json.loads(line)
            except ValueError:
                self.stderr.append(line)  # not ours: keep it with the messages
                continue
            if isinstance(obj, dict):
                self.lines.put(obj)

    def _read_stderr(self) -> None:
        for line in self.proc.stderr:
            if line.strip():
                self.stderr.append(line.rstrip())

    def poll(self) -> list[dict]:
        out = []
        while True:
            try:
                obj = self.lines.get_nowait()
            except queue.Empty:
                break
            if "status" in obj:
                self.final = obj
                continue
            if "phase" in obj:
                self.last = obj
            out.append(obj)
        return out

    @property
    def done(self) -> bool:
        if self.proc.poll() is None:
            return False
        for t in self._threads:
            t.join(timeout=5)
        return self.lines.empty()

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode

    def cancel(self) -> None:
        """Ask the CLI to stop: it saves its texture and a checkpoint (SIGINT; on Windows the
        process is terminated and no checkpoint is written)."""
        if self.proc.poll() is not None:
            return
        self.cancelled = True
        if os.name == "posix":
            self.proc.send_signal(signal.SIGINT)
        else:
            self.proc.terminate()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()

    def messages(self) -> list[str]:
        """What the CLI wrote on stderr (the last 200 lines), e.g. a touch-up's "nothing to
        do" that exits 0 without a status line."""
        return list(self.stderr)

    def error_text(self) -> str:
        """The CLI's ``error: ...`` line, else the last lines it wrote on stderr."""
        for line in reversed(self.stderr):
            if line.startswith("error:"):
                return line[len("error:"):].strip()
        tail = [ln for ln in self.stderr if ln.strip()][-3:]
        return " | ".join(tail) if tail else f"exit status {self.returncode}"
