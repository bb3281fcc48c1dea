"""``stylebrush batch``: many runs from one manifest, on Ray.

A manifest (TOML) lists jobs; every key of a job is a ``stylebrush run`` option with dashes
as underscores (``scene``, ``mesh``, ``texture``, ``guide``, ``style``/``styles``,
``style_mask_texture``, ``style_image_mask``, ``unwrap``, ``preset``, ``config``,
``no_previews`` and every :class:`~sb_mitsuba.config.Config` field), plus ``name`` (the output
subfolder) and the Ray resource request ``cpus``/``gpus``. Top-level keys are defaults for
every job; relative paths are relative to the manifest's folder. An optional ``[cross]`` table
makes the cross product of ``assets`` and ``styles``::

    preset = "preview"
    [[jobs]]
    name = "spot-starry"
    scene = "scenes/spot/spot.xml"
    styles = ["scenes/styles/starry_night.jpg"]

    [cross]
    assets = [{name = "spot", scene = "scenes/spot/spot.xml"},
              {name = "bob", scene = "scenes/bob/bob.xml"}]
    styles = ["scenes/styles/starry_night.jpg", {name = "wave", styles = ["wave.jpg"]}]
    exclude = ["bob-wave"]          # job names are <asset>-<style>

Each job is one Ray task that runs the real CLI (``python -m sb_mitsuba.cli run ... --out
DIR/<name>``) in a subprocess, so a job writes ``DIR/<name>/`` exactly as ``run`` would and a
crash, a bad input or a killed worker fails that job only. Bookkeeping lives in
``DIR/.batch/<name>.json`` (status, seconds, error) and ``DIR/.batch/<name>.log`` (the run's
output). Re-running skips jobs whose ``run.json`` says ``done``, resumes interrupted ones from
their checkpoint (``run --resume``) and leaves failed ones failed unless ``--retry-failed``.
At the end ``DIR/batch.csv`` and the contact sheet ``DIR/batch.png`` summarise every job.

Pure parts (manifest parsing, job state, command lines, summaries) are plain functions; only
:func:`run_batch` touches Ray.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config import PRESETS, Config, make_config
from .errors import InputError, SetupError

#: Keys of a job that are input paths (resolved against the manifest's folder).
PATH_KEYS = ("scene", "mesh", "texture", "guide", "style_mask_texture", "config")
#: Keys that are lists of input paths (a single string is accepted too).
PATH_LIST_KEYS = ("style", "style_image_mask")
BOOL_KEYS = ("unwrap", "no_previews")
#: Keys of the batch itself, not of ``run``.
BATCH_KEYS = ("name", "cpus", "gpus")
CONFIG_KEYS = tuple(f.name for f in dataclasses.fields(Config))
ALIASES = {"styles": "style", "style_image_masks": "style_image_mask"}
KNOWN_KEYS = (BATCH_KEYS + PATH_KEYS + PATH_LIST_KEYS + BOOL_KEYS + ("preset",) + CONFIG_KEYS
              + tuple(ALIASES))

STATE_DIR = ".batch"
EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


@dataclass
class Job:
    """One run of the batch: its name, ``run`` options (absolute paths) and Ray request."""

    name: str
    options: dict[str, Any]
    cpus: float | None = None  # None: the batch's --cpus-per-job
    gpus: float | None = None  # None: the batch's --gpus-per-job, else 1 if the cluster has GPUs
    line: int | None = None  # manifest line where the job starts (for messages)


# ------------------------------------------------------------------------------------------
# Manifest
# ------------------------------------------------------------------------------------------


class _Locator:
    """Finds the manifest line of a key (tomllib reports positions only for syntax errors)."""

    _header = re.compile(r"^\s*\[\[?\s*([^\]\s]+)\s*\]\]?")

    def __init__(self, text: str) -> None:
        self.lines = text.splitlines()
        self.sections: list[tuple[str, int]] = []  # (header name, 0-based line)
        for i, ln in enumerate(self.lines):
            m = self._header.match(ln)
            if m:
                self.sections.append((m.group(1), i))

    def _span(self, section: str | None, index: int) -> tuple[int, int]:
        if section is None:
            return 0, self.sections[0][1] if self.sections else len(self.lines)
        hits = [k for k, (name, _) in enumerate(self.sections) if name == section]
        if index >= len(hits):
            hits = [k for k, (name, _) in enumerate(self.sections)
                    if name.split(".")[0] == section.split(".")[0]]
            index = 0
        if not hits:
            return 0, len(self.lines)
        k = hits[index]
        end = self.sections[k + 1][1] if k + 1 < len(self.sections) else len(self.lines)
        return self.sections[k][1], end

    def line(self, section: str | None, index: int = 0, key: str | None = None,
             nth: int = 0) -> int | None:
        """1-based line of ``key`` (its ``nth`` occurrence) in the ``index``-th ``[[section]]``
        (None: top level); the section's header line when the key is not found."""
        a, b = self._span(section, index)
        if key is not None:
            pat = re.compile(rf"(^|[\s{{,]){re.escape(key)}\s*=")
            seen = 0
            for i in range(a, b):
                if pat.search(self.lines[i]):
                    if seen == nth:
                        return i + 1
                    seen += 1
        if section is None:
            return None
        return a + 1


def _type_name(v: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(v), type(v).__name__)


def _check_options(opts: dict[str, Any], base: Path, where: str,
                   at: Callable[[str], int | None], manifest: Path) -> dict[str, Any]:
    """Validate one job's (or the defaults') keys; returns them with aliases folded and paths
    made absolute. Raises InputError naming the manifest line and key."""

    def fail(key: str, msg: str) -> None:
        ln = at(key)
        loc = f"{manifest}:{ln}" if ln else str(manifest)
        raise InputError(f"{loc}: {where}: key '{key}' {msg}")

    out: dict[str, Any] = {}
    for key, val in opts.items():
        if key not in KNOWN_KEYS:
            import difflib

            near = difflib.get_close_matches(key, KNOWN_KEYS, n=1)
            fail(key, "is not a `run` option" + (f"; did you mean '{near[0]}'?" if near else
                                                 "; see `stylebrush run --help` (dashes as "
                                                 "underscores)"))
        k = ALIASES.get(key, key)
        if k in out:
            fail(key, f"repeats '{k}'; give one of them")
        if k in PATH_KEYS:
            if not isinstance(val, str) or not val:
                fail(key, f"must be a path string, got {_type_name(val)}")
            out[k] = str((base / val).resolve()) if not Path(val).is_absolute() else val
        elif k in PATH_LIST_KEYS:
            vals = [val] if isinstance(val, str) else val
            if not isinstance(vals, list) or not all(isinstance(v, str) and v for v in vals):
                fail(key, f"must be a path or an array of paths, got {_type_name(val)}")
            out[k] = [str((base / v).resolve()) if not Path(v).is_absolute() else v
                      for v in vals]
        elif k in BOOL_KEYS:
            if not isinstance(val, bool):
                fail(key, f"must be true or false, got {val!r}")
            out[k] = val
        elif k == "preset":
            if val not in PRESETS:
                fail(key, f"= {val!r} is not a preset; expected one of {', '.join(PRESETS)}")
            out[k] = val
        elif k == "name":
            if not isinstance(val, str) or not val.strip() or "/" in val or "\\" in val \
                    or val.startswith(".") or val != val.strip():
                fail(key, f"= {val!r} is not a usable folder name (non-empty, no slashes, not "
                          "starting with '.', no surrounding spaces)")
            out[k] = val
        elif k in ("cpus", "gpus"):
            if isinstance(val, bool) or not isinstance(val, (int, float)) or val < 0:
                fail(key, f"= {val!r} must be a number >= 0")
            out[k] = float(val)
        else:  # a Config field: check type and range alone, so the message names this key
            try:
                make_config("paper", **{k: val})
            except InputError as e:
                fail(key, str(e).removeprefix("config: "))
            out[k] = val
    return out


def _style_label(spec: dict[str, Any]) -> str:
    return spec.get("name") or "+".join(Path(s).stem for s in spec.get("style", []))


def parse_manifest(path: str | Path) -> list[Job]:
    """Read and validate a manifest. Returns its jobs in order (explicit ``[[jobs]]`` first,
    then the cross product, asset-major).

    Raises:
        InputError: unreadable file, TOML syntax, unknown keys, wrong types, out-of-range
            values, duplicate or missing names, no scene/style: the message starts with
            ``MANIFEST:LINE:`` and names the key.
    """
    import tomllib

    manifest = Path(path)
    try:
        text = manifest.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"manifest {manifest} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"manifest {manifest} cannot be read: {e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        line = m.group(1) if m else str(max(1, len(text.splitlines())))  # "at end of document"
        raise InputError(f"{manifest}:{line}: not valid TOML: {e}") from None
    loc = _Locator(text)
    base = manifest.resolve().parent

    top = {k: v for k, v in data.items() if k not in ("jobs", "cross")}
    defaults = _check_options(top, base, "defaults", lambda k: loc.line(None, 0, k), manifest)
    if "name" in defaults:
        raise InputError(f"{manifest}:{loc.line(None, 0, 'name')}: defaults: key 'name' "
                         "belongs in each [[jobs]] table, not at the top level")

    specs: list[tuple[dict[str, Any], int | None, str]] = []
    jobs_raw = data.get("jobs", [])
    if not isinstance(jobs_raw, list) or not all(isinstance(j, dict) for j in jobs_raw):
        raise InputError(f"{manifest}:{loc.line(None, 0, 'jobs')}: 'jobs' must be an array of "
                         "tables ([[jobs]])")
    for i, raw in enumerate(jobs_raw):
        where = f"jobs[{i}]" + (f" ({raw['name']!r})" if isinstance(raw.get("name"), str)
                                else "")
        opts = _check_options(raw, base, where, lambda k, i=i: loc.line("jobs", i, k),
                              manifest)
        if "name" not in opts:
            raise InputError(f"{manifest}:{loc.line('jobs', i)}: {where}: key 'name' is "
                             "missing; every job needs a name (its output subfolder)")
        specs.append((opts, loc.line("jobs", i), where))

    cross = data.get("cross")
    if cross is not None:
        cl = loc.line("cross") or loc.line(None, 0, "cross")
        if not isinstance(cross, dict):
            raise InputError(f"{manifest}:{cl}: 'cross' must be a table ([cross])")
        extra = sorted(set(cross) - {"assets", "styles", "exclude"})
        if extra:
            raise InputError(f"{manifest}:{loc.line('cross', 0, extra[0])}: cross: key "
                             f"'{extra[0]}' is unknown; expected assets, styles, exclude")
        parts = {}
        for part in ("assets", "styles"):
            items = cross.get(part)
            if not isinstance(items, list) or not items:
                raise InputError(f"{manifest}:{loc.line('cross', 0, part) or cl}: cross: key "
                                 f"'{part}' must be a non-empty array")
            checked = []
            for j, it in enumerate(items):
                if part == "styles" and isinstance(it, str):
                    it = {"style": [it]}
                if not isinstance(it, dict):
                    raise InputError(f"{manifest}:{loc.line('cross', 0, part) or cl}: cross."
                                     f"{part}[{j}] must be a table (or, for styles, a path)")
                where = f"cross.{part}[{j}]"
                o = _check_options(it, base, where,
                                   lambda k, part=part, j=j: loc.line(
                                       "cross", 0, k) or loc.line(f"cross.{part}", j, k),
                                   manifest)
                if part == "assets" and not (o.get("scene") or o.get("mesh")):
                    raise InputError(f"{manifest}:{loc.line('cross', 0, part) or cl}: {where}: "
                                     "needs 'scene' or 'mesh'")
                if part == "assets" and "name" not in o:
                    src = o.get("scene") or o.get("mesh")
                    o["name"] = Path(src).stem
                if part == "styles" and "style" not in o:
                    raise InputError(f"{manifest}:{loc.line('cross', 0, part) or cl}: {where}: "
                                     "needs 'styles'")
                checked.append(o)
            parts[part] = checked
        exclude = cross.get("exclude", [])
        if not isinstance(exclude, list) or not all(isinstance(x, str) for x in exclude):
            raise InputError(f"{manifest}:{loc.line('cross', 0, 'exclude') or cl}: cross: key "
                             "'exclude' must be an array of job names")
        made = set()
        for a in parts["assets"]:
            for s in parts["styles"]:
                name = f"{a['name']}-{_style_label(s)}"
                made.add(name)
                if name in exclude:
                    continue
                opts = {**{k: v for k, v in a.items() if k != "name"},
                        **{k: v for k, v in s.items() if k != "name"}, "name": name}
                specs.append((opts, cl, f"cross job {name!r}"))
        unknown = sorted(set(exclude) - made)
        if unknown:
            raise InputError(f"{manifest}:{loc.line('cross', 0, 'exclude') or cl}: cross: "
                             f"exclude names {unknown}, which the cross product does not make; "
                             f"it makes {sorted(made)}")

    if not specs:
        raise InputError(f"{manifest}: no jobs; add [[jobs]] tables or a [cross] table")
    jobs: list[Job] = []
    seen: dict[str, int | None] = {}
    for opts, line, where in specs:
        merged = {**defaults, **opts}
        name = merged.pop("name")
        at = f"{manifest}:{line}" if line else str(manifest)
        if name in seen:
            raise InputError(f"{at}: {where}: name {name!r} is used twice (also line "
                             f"{seen[name]}); names are output folders and must be unique")
        seen[name] = line
        if not (merged.get("scene") or merged.get("mesh")):
            raise InputError(f"{at}: {where}: needs 'scene' (or 'mesh' and 'texture')")
        if merged.get("scene") and merged.get("mesh"):
            raise InputError(f"{at}: {where}: give 'scene' or 'mesh', not both")
        if not merged.get("style"):
            raise InputError(f"{at}: {where}: needs 'styles' (one or more style images)")
        cfg_over = {k: merged[k] for k in CONFIG_KEYS if k in merged}
        try:
            make_config(merged.get("preset", "paper"), **cfg_over)
        except InputError as e:
            raise InputError(f"{at}: {where}: {e}") from None
        cpus = merged.pop("cpus", None)
        gpus = merged.pop("gpus", None)
        jobs.append(Job(name, merged, cpus=cpus, gpus=gpus, line=line))
    return jobs


# ------------------------------------------------------------------------------------------
# One job: its state on disk, its command line, the Ray task
# ------------------------------------------------------------------------------------------


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def status_path(out: Path, name: str) -> Path:
    return out / STATE_DIR / f"{name}.json"


def log_path(out: Path, name: str) -> Path:
    return out / STATE_DIR / f"{name}.log"


def stop_path(out: Path) -> Path:
    """While this file exists, running jobs save a checkpoint and stop (batch interrupted)."""
    return out / STATE_DIR / "STOP"


def job_state(out: Path, name: str) -> str:
    """``done`` (its run.json says so), ``failed`` (its status file says so), ``resume``
    (a checkpoint to continue from) or ``new``."""
    d = out / name
    run = _read_json(d / "run.json")
    if run.get("status") == "done" and (d / "texture.png").is_file():
        return "done"
    if _read_json(status_path(out, name)).get("status") == "failed":
        return "failed"
    if (d / "checkpoint.pt").is_file() and run:
        return "resume"
    return "new"


def run_argv(job: Job, out: Path, *, variant: str, cache: str | None,
             resume: bool) -> list[str]:
    """The ``python -m sb_mitsuba.cli`` arguments that run ``job`` into ``out/<name>``."""
    dest = str(out / job.name)
    argv = ["--variant", variant, "run"]
    if resume:
        return argv + ["--resume", dest]
    o = job.options
    if o.get("scene"):
        argv.append(o["scene"])
    for k in ("mesh", "texture", "guide", "style_mask_texture", "config", "preset"):
        if o.get(k):
            argv += ["--" + k.replace("_", "-"), o[k]]
    for k in PATH_LIST_KEYS:
        for v in o.get(k, []):
            argv += ["--" + k.replace("_", "-"), v]
    for k in BOOL_KEYS:
        if o.get(k):
            argv.append("--" + k.replace("_", "-"))
    for k in CONFIG_KEYS:
        if k in o:
            v = o[k]
            flag = "--" + k.replace("_", "-")
            if isinstance(v, bool):
                argv.append(flag if v else "--no-" + k.replace("_", "-"))
            else:
                argv += [flag, repr(v) if isinstance(v, float) else str(v)]
    if cache:
        argv += ["--cache", cache]
    return argv + ["--out", dest, "--force"]


_TQDM = re.compile(r"^\s*([^\r\n:|]{1,40}?):\s+(\d+)%\|")


def last_phase(log: Path, tail: int = 4096) -> str:
    """The phase a running job shows last in its log (``"scale 1/2 45%"``), or ``""``; reads
    the run's tqdm bars or its ``--progress json`` lines."""
    try:
        with open(log, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - tail))
            chunk = f.read().decode("utf-8", "replace")
    except OSError:
        return ""
    for piece in reversed(re.split(r"[\r\n]", chunk)):
        m = _TQDM.match(piece)
        if m:
            return f"{m.group(1).strip()} {m.group(2)}%"
        if piece.startswith('{"phase"'):  # `run --progress json` lines
            try:
                ev = json.loads(piece)
                return f"{ev['phase']} {100 * ev['step'] // max(1, ev['total'])}%"
            except (ValueError, KeyError, TypeError):
                continue
    return ""


def error_text(log_text: str, returncode: int) -> str:
    """One line saying why a run failed: its ``error:`` line, the last line of a traceback,
    or the signal that killed it."""
    if returncode < 0:
        try:
            sig = signal.Signals(-returncode).name
        except ValueError:
            sig = f"signal {-returncode}"
        hint = " (out of memory?)" if -returncode == signal.SIGKILL else ""
        return f"killed by {sig}{hint}"
    lines = [ln.strip() for ln in re.split(r"[\r\n]", log_text) if ln.strip()]
    for ln in reversed(lines):
        if ln.startswith("error:"):
            return ln.removeprefix("error:").strip()
    if "Traceback (most recent call last)" in log_text and lines:
        return f"crashed: {lines[-1]}"
    return f"exit status {returncode}" + (f": {lines[-1]}" if lines else "")


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    """Ask Linux to SIGTERM this process when its parent (the Ray worker) dies, so an
    orphaned run saves its checkpoint and stops instead of running on unattended."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def execute_job(name: str, argv: list[str], out: str, env: dict[str, str],
                eval_views: int = 0) -> dict[str, Any]:
    """Run one job's CLI in a subprocess (the body of the Ray task). Returns its record:
    ``{"name", "status": done|failed|interrupted, "seconds", "error", "returncode", "node"}``.
    The run's stdout and stderr go to ``OUT/.batch/<name>.log``."""
    import platform

    outp = Path(out)
    log = log_path(outp, name)
    log.parent.mkdir(parents=True, exist_ok=True)
    full_env = {**os.environ, **env, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "sb_mitsuba.cli", *argv]
    t0 = time.time()
    rec: dict[str, Any] = {"name": name, "node": platform.node(), "argv": argv}
    with open(log, "ab") as f:
        f.write(f"\n$ {' '.join(cmd)}\n".encode())
        f.flush()
        proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=full_env,
                                stdin=subprocess.DEVNULL, preexec_fn=_die_with_parent)
        stop = stop_path(outp)
        try:
            while (rc := proc.poll()) is None:
                if stop.exists():  # the batch was interrupted: let the run save and stop
                    proc.send_signal(signal.SIGTERM)
                    break
                time.sleep(0.5)
            rc = proc.wait(timeout=300) if rc is None else rc
        except BaseException:  # cancelled (KeyboardInterrupt from ray.cancel): save, then stop
            proc.send_signal(signal.SIGTERM)
            try:
                rc = proc.wait(timeout=300)
            except BaseException:
                proc.kill()
                rc = proc.wait()
        if rc == 0 and eval_views > 0:
            ev = subprocess.run([sys.executable, "-m", "sb_mitsuba.cli", "--variant",
                                 argv[1], "eval", str(outp / name), "--views", str(eval_views)],
                                stdout=f, stderr=subprocess.STDOUT, env=full_env,
                                stdin=subprocess.DEVNULL)
            if ev.returncode != 0:
                rec["eval_error"] = f"eval failed with status {ev.returncode}"
    rec["seconds"] = round(time.time() - t0, 1)
    rec["returncode"] = rc
    if rc == 0:
        rec["status"], rec["error"] = "done", ""
    elif rc == EXIT_INTERRUPTED or rc == -signal.SIGTERM:
        rec["status"], rec["error"] = "interrupted", "interrupted; resumes on the next run"
    else:
        rec["status"] = "failed"
        rec["error"] = error_text(log.read_text(encoding="utf-8", errors="replace")[-20000:], rc)
    return rec


# ------------------------------------------------------------------------------------------
# Summary: batch.csv and batch.png
# ------------------------------------------------------------------------------------------


def _flat(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[f"{prefix}{k}"] = v
    return out


def job_record(out: Path, job: Job) -> dict[str, Any]:
    """What is known about ``job`` on disk: status, seconds, error, metrics."""
    st = _read_json(status_path(out, job.name))
    run = _read_json(out / job.name / "run.json")
    state = job_state(out, job.name)
    rec = {"name": job.name, "status": {"done": "done", "failed": "failed"}.get(
        state, st.get("status") if st.get("status") in ("interrupted",) else "pending"),
        "seconds": st.get("seconds", ""), "error": st.get("error", "") if state != "done"
        else "", "folder": str(out / job.name)}
    if state == "done":
        rec["seconds"] = run.get("seconds", {}).get("total", rec["seconds"])
    metrics = run.get("metrics") if state == "done" else None
    if metrics:
        rec.update({f"metric.{k}": v for k, v in _flat(metrics).items()
                    if k.startswith("heldout.") and k.count(".") == 1})
    return rec


def write_csv(path: Path, records: list[dict[str, Any]]) -> None:
    from .imageio import atomic_write_text

    cols = ["name", "status", "seconds", "error", "folder"]
    for r in records:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for r in records:
        w.writerow({k: r.get(k, "") for k in cols})
    atomic_write_text(path, buf.getvalue())


def _thumb(path: Path | None, h: int, w: int | None = None):
    """The image at ``path`` fitted into ``(h, w or h)`` on white, uint8; None if unreadable."""
    import numpy as np
    from PIL import Image

    if path is None or not Path(path).is_file():
        return None
    w = w or h
    try:
        with Image.open(path) as im:
            # Refuse huge images from the header; the summary must never exhaust memory.
            if im.width * im.height > 64_000_000:
                return None
            im = im.convert("RGB")
            s = min(h / im.height, w / im.width)
            im = im.resize((max(1, round(im.width * s)), max(1, round(im.height * s))),
                           Image.BILINEAR)
            tile = Image.new("RGB", (w, h), (255, 255, 255))
            tile.paste(im, ((w - im.width) // 2, (h - im.height) // 2))
            return np.asarray(tile)
    except (OSError, ValueError, Image.DecompressionBombError):
        return None


def contact_sheet(path: Path, out: Path, jobs: list[Job], records: list[dict[str, Any]],
                  h: int = 128) -> None:
    """``batch.png``: one row per job: label | input texture | style | stylized texture |
    unlit views of the result (from its ``views.png``). A failed job's row shows its error."""
    import textwrap

    import numpy as np
    from PIL import Image, ImageDraw, ImageFont

    from .imageio import save_image

    font = ImageFont.load_default(size=13)
    label_w, rows = 220, []
    for job, rec in zip(jobs, records, strict=True):
        d = out / job.name
        run = _read_json(d / "run.json")
        tex_in = run.get("texture") or job.options.get("texture")
        tiles = [_thumb(Path(tex_in), h) if tex_in else None,
                 _thumb(Path(job.options["style"][0]), h),
                 _thumb(d / "texture.png", h) if rec["status"] == "done" else None]
        views = None
        if rec["status"] == "done" and (d / "views.png").is_file():
            v = _thumb(d / "views.png", 2 * h, 4 * h)  # 4 views, top before, bottom after
            views = v[h:] if v is not None else None
        canvas = Image.new("RGB", (label_w, h), (255, 255, 255))
        dr = ImageDraw.Draw(canvas)
        colour = {"done": (0, 110, 0), "failed": (180, 0, 0)}.get(rec["status"], (90, 90, 90))
        dr.text((6, 6), job.name, fill=(0, 0, 0), font=font)
        sec = f" {float(rec['seconds']):.0f} s" if rec.get("seconds") not in ("", None) else ""
        dr.text((6, 26), rec["status"] + sec, fill=colour, font=font)
        parts = [np.asarray(canvas)]
        for t in tiles:
            parts.append(t if t is not None else np.full((h, h, 3), 230, np.uint8))
        if rec["status"] == "done":
            parts.append(views if views is not None else np.full((h, 4 * h, 3), 230, np.uint8))
        else:
            box = Image.new("RGB", (4 * h, h), (255, 235, 235))
            db = ImageDraw.Draw(box)
            msg = rec.get("error") or rec["status"]
            db.multiline_text((6, 6), "\n".join(textwrap.wrap(msg, 70)[:7]), fill=(120, 0, 0),
                              font=font)
            parts.append(np.asarray(box))
        rows.append(np.concatenate(parts, axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 2), (0, width - r.shape[1]), (0, 0)), constant_values=255)
            for r in rows]
    header = Image.new("RGB", (width, 22), (255, 255, 255))
    dh = ImageDraw.Draw(header)
    for x, t in ((6, "job"), (label_w + 4, "input texture"), (label_w + h + 4, "style"),
                 (label_w + 2 * h + 4, "stylized"), (label_w + 3 * h + 4, "result views")):
        dh.text((x, 4), t, fill=(0, 0, 0), font=font)
    save_image(path, np.concatenate([np.asarray(header)] + rows, axis=0))


def write_summary(out: Path, jobs: list[Job]) -> list[dict[str, Any]]:
    records = [job_record(out, j) for j in jobs]
    write_csv(out / "batch.csv", records)
    contact_sheet(out / "batch.png", out, jobs, records)
    return records


# ------------------------------------------------------------------------------------------
# The batch on Ray
# ------------------------------------------------------------------------------------------


@dataclass
class BatchOptions:
    max_parallel: int = 0  # 0: as many as the cluster's resources allow
    address: str | None = None
    retry_failed: bool = False
    variant: str = "auto"
    cache: str | None = None
    cpus: float = 1.0
    gpus: float | None = None
    eval_views: int = 0
    progress: bool = True
    env: dict[str, str] = field(default_factory=dict)


def _init_ray(address: str | None):
    try:
        import ray
    except ImportError:
        raise SetupError("`stylebrush batch` needs Ray: pip install 'sb_mitsuba[batch]' "
                         "(or pip install ray==2.60.0)") from None
    import logging
    import tempfile

    if address:
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 logging_level=logging.WARNING)
    else:
        tmp = tempfile.mkdtemp(prefix="sb_ray_")
        ray.init(num_cpus=os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                 _temp_dir=tmp, object_store_memory=128 * 2**20,
                 logging_level=logging.WARNING)

    def on_term(signum, frame):  # replaces Ray's handler: SIGTERM is a Ctrl-C
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    return ray


def run_batch(jobs: list[Job], out: Path, opts: BatchOptions,
              echo: Callable[[str], None] = print) -> int:
    """Run every job that is not finished; returns the exit status (0 ok, 1 any failed,
    130 interrupted). Writes ``batch.csv`` and ``batch.png`` at the end."""
    out.mkdir(parents=True, exist_ok=True)
    (out / STATE_DIR).mkdir(exist_ok=True)
    from .imageio import atomic_write_text

    todo: list[tuple[Job, bool]] = []
    for j in jobs:
        st = job_state(out, j.name)
        if st == "done":
            echo(f"skip  {j.name}: finished")
        elif st == "failed" and not opts.retry_failed:
            err = _read_json(status_path(out, j.name)).get("error", "")
            echo(f"skip  {j.name}: failed before ({err}); pass --retry-failed to run it again")
        else:
            todo.append((j, (out / j.name / "checkpoint.pt").is_file() and
                         bool(_read_json(out / j.name / "run.json"))))
    interrupted = False
    if todo:
        ray = _init_ray(opts.address)
        try:
            interrupted = _run_on_ray(ray, todo, out, opts, echo, atomic_write_text)
        finally:
            ray.shutdown()
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
    records = write_summary(out, jobs)
    n_ok = sum(r["status"] == "done" for r in records)
    n_bad = sum(r["status"] == "failed" for r in records)
    echo(f"batch: {n_ok} done, {n_bad} failed, {len(records) - n_ok - n_bad} not finished; "
         f"summary in {out / 'batch.csv'} and {out / 'batch.png'}")
    if interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if n_ok == len(records) else EXIT_FAILED


def _run_on_ray(ray, todo, out: Path, opts: BatchOptions, echo, write_text) -> bool:
    from tqdm import tqdm

    has_gpu = ray.cluster_resources().get("GPU", 0) > 0
    task = ray.remote(execute_job)
    limit = opts.max_parallel if opts.max_parallel > 0 else len(todo)
    pending = list(todo)
    inflight: dict[Any, Job] = {}
    bar = tqdm(total=len(todo), desc="jobs", unit="job", dynamic_ncols=True, file=sys.stderr,
               disable=not opts.progress)

    def submit(job: Job, resume: bool) -> None:
        gpus = job.gpus if job.gpus is not None else opts.gpus
        if gpus is None:
            gpus = 1.0 if has_gpu else 0.0
        argv = run_argv(job, out, variant=opts.variant, cache=opts.cache, resume=resume)
        write_text(status_path(out, job.name), json.dumps(
            {"name": job.name, "status": "running", "argv": argv,
             "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}) + "\n")
        cpus = job.cpus if job.cpus is not None else opts.cpus
        ref = task.options(num_cpus=cpus, num_gpus=gpus, max_retries=0,
                           name=f"stylebrush:{job.name}").remote(
            job.name, argv, str(out), opts.env, opts.eval_views)
        inflight[ref] = job

    def finish(job: Job, rec: dict[str, Any]) -> None:
        rec["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        write_text(status_path(out, job.name), json.dumps(rec, indent=1) + "\n")
        tag = {"done": "ok   ", "failed": "FAIL ", "interrupted": "stop "}[rec["status"]]
        bar.write(f"{tag} {job.name} ({rec.get('seconds', 0):.0f} s)"
                  + (f": {rec['error']}" if rec["status"] != "done" else ""))
        bar.update(1)

    stop_path(out).unlink(missing_ok=True)
    try:
        while pending or inflight:
            while pending and len(inflight) < limit:
                submit(*pending.pop(0))
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
            for ref in ready:
                job = inflight.pop(ref)
                try:
                    rec = ray.get(ref)
                except Exception as e:  # the worker died, the node was lost, ...
                    first = (str(e).strip().splitlines() or [type(e).__name__])[0]
                    rec = {"name": job.name, "status": "failed", "seconds": 0.0,
                           "error": f"Ray task failed: {type(e).__name__}: {first}"}
                finish(job, rec)
            phases = [f"{j.name}: {last_phase(log_path(out, j.name)) or 'starting'}"
                      for j in inflight.values()]
            bar.set_postfix_str("; ".join(phases)[:120], refresh=True)
    except KeyboardInterrupt:
        bar.write("interrupt: stopping the running jobs (they save a checkpoint and resume "
                  "on the next run)")
        write_text(stop_path(out), "stop\n")
        for ref, job in list(inflight.items()):
            try:
                rec = ray.get(ref, timeout=300)
            except Exception:
                rec = {"name": job.name, "status": "interrupted", "seconds": 0.0,
                       "error": "interrupted; resumes on the next run"}
            if rec.get("status") == "failed" and rec.get("returncode") is None:
                rec["status"] = "interrupted"
            finish(job, rec)
        return True
    finally:
        bar.close()
        stop_path(out).unlink(missing_ok=True)
    return False


# ------------------------------------------------------------------------------------------
# Command line (hooked into ``stylebrush`` by sb_mitsuba.cli)
# ------------------------------------------------------------------------------------------


def add_parser(sub) -> None:
    """Add ``batch`` to the ``stylebrush`` subcommands."""
    b = sub.add_parser("batch", help="many runs from a TOML manifest, on Ray (local or cluster)")
    b.add_argument("manifest", help="TOML manifest of jobs (see docs/SCALING.md, README)")
    b.add_argument("--out", required=True, help="output folder: one subfolder per job, "
                   "batch.csv, batch.png")
    b.add_argument("--max-parallel", type=int, default=0, metavar="N",
                   help="at most N jobs at once (default: as many as the cluster's CPUs/GPUs "
                        "allow)")
    b.add_argument("--address", help="join an existing Ray cluster (default: start a local one)")
    b.add_argument("--retry-failed", action="store_true", help="run failed jobs again")
    b.add_argument("--cache", help="cache folder shared by all jobs (on a cluster: a path on "
                   "a shared filesystem)")
    b.add_argument("--cpus-per-job", type=float, default=1.0, metavar="C",
                   help="Ray CPU request per job (manifest key: cpus)")
    b.add_argument("--gpus-per-job", type=float, default=None, metavar="G",
                   help="Ray GPU request per job (manifest key: gpus; default 1 when the "
                        "cluster has GPUs, else 0)")
    b.add_argument("--eval", type=int, default=0, metavar="VIEWS",
                   help="after each job, `stylebrush eval` on VIEWS held-out views; the "
                        "metrics go into batch.csv (default 0: no eval)")
    b.add_argument("--check", action="store_true",
                   help="validate the manifest and list its jobs; run nothing")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")


def cmd_batch(args) -> int:
    """``stylebrush batch``: exit 0 when every job is done, 1 when any failed, 2 for an
    invalid manifest or output folder, 130 when interrupted."""
    jobs = parse_manifest(args.manifest)
    out = Path(args.out)
    if args.check:
        for j in jobs:
            print(f"{j.name}: {j.options.get('scene') or j.options.get('mesh')} x "
                  f"{', '.join(Path(s).name for s in j.options['style'])}")
        print(f"{len(jobs)} jobs; manifest ok")
        return EXIT_OK
    if args.max_parallel < 0:
        raise InputError(f"--max-parallel {args.max_parallel}: expected N >= 1 (or 0: no limit)")
    if out.exists() and not out.is_dir():
        raise InputError(f"output folder {out} exists and is not a folder")
    try:
        (out / STATE_DIR).mkdir(parents=True, exist_ok=True)
        probe = out / STATE_DIR / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise InputError(f"output folder {out} cannot be written: {e.strerror or e}; choose "
                         "another --out") from None
    cache = args.cache or str(Path(".cache/sb_mitsuba").resolve())
    env = {k: os.environ[k] for k in ("PYTHONPATH", "DRJIT_LIBLLVM_PATH", "SB_MITSUBA_CACHE")
           if k in os.environ and not args.address}
    opts = BatchOptions(max_parallel=args.max_parallel, address=args.address,
                        retry_failed=args.retry_failed, variant=args.variant,
                        cache=str(Path(cache).resolve()) if not args.address else cache,
                        cpus=args.cpus_per_job, gpus=args.gpus_per_job,
                        eval_views=args.eval, progress=not args.no_progress, env=env)
    return run_batch(jobs, out.resolve(), opts)
