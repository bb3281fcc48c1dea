"""One job of ``stylebrush batch``: its state on disk, its command line, running it, and the
batch's summary (``batch.csv``, ``batch.png``).

A job runs the real CLI (``python -m sb_mitsuba.cli run ... --out DIR/<name>``) in a
subprocess, so it writes ``DIR/<name>/`` exactly as ``run`` would, and a crash, a bad input or
a killed worker fails that job only. Bookkeeping lives in ``DIR/.batch/<name>.json`` (status,
seconds, error) and ``DIR/.batch/<name>.log`` (the run's output). A job is ``done`` when its
``run.json`` says so, whatever else is on disk.

Owns the files under ``DIR/.batch`` and the summary; must not know about Ray (batch.py does).
"""

from __future__ import annotations

import csv
import ctypes
import io
import json
import os
import platform
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from .manifest import BOOL_KEYS, CONFIG_KEYS, NAME_LIST_KEYS, PATH_LIST_KEYS, Job

STATE_DIR = ".batch"
EXIT_INTERRUPTED = 130


def read_json(path: Path) -> dict[str, Any]:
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
    run = read_json(d / "run.json")
    if run.get("status") == "done" and (d / "texture.png").is_file():
        return "done"
    if read_json(status_path(out, name)).get("status") == "failed":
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
    for k in PATH_LIST_KEYS + NAME_LIST_KEYS:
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
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def execute_job(name: str, argv: list[str], out: str, env: dict[str, str],
                eval_views: int = 0) -> dict[str, Any]:
    """Run one job's CLI in a subprocess (the body of the Ray task). Returns its record:
    ``{"name", "status": done|failed|interrupted, "seconds", "error", "returncode", "node"}``.
    The run's stdout and stderr go to ``OUT/.batch/<name>.log``."""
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
    st = read_json(status_path(out, job.name))
    run = read_json(out / job.name / "run.json")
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
    # local: .cache imports torch (~1.5 s), and every Ray worker imports this module to run
    # execute_job, which needs none of it
    from ..cache import atomic_write_text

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
    from ..scene.imageio import save_image  # local: imports torch, as write_csv's .cache

    font = ImageFont.load_default(size=13)
    label_w, rows = 220, []
    for job, rec in zip(jobs, records, strict=True):
        d = out / job.name
        run = read_json(d / "run.json")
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
