"""``stylebrush batch``: many runs from one manifest (see :mod:`sb_mitsuba.batch.manifest`), on Ray.

``ray.init()`` starts a local cluster by default; ``--address`` joins an existing one. Each job
is one Ray task with its CPU/GPU request (which is also its thread count); ``--max-parallel N``
caps how many run at once. Re-running skips jobs whose ``run.json`` says ``done``, resumes
interrupted ones from their checkpoint (``run --resume``) and leaves failed ones failed unless
``--retry-failed``. Ctrl-C or SIGTERM asks the running jobs to save a checkpoint and stop.
At the end ``DIR/batch.csv`` and the contact sheet ``DIR/batch.png`` summarise every job.
Exit status: 0 all done, 1 any failed (after all the others ran), 2 invalid manifest, 130
interrupted.

Owns the Ray driver loop and the command's arguments; one job's files and the summary are
:mod:`sb_mitsuba.batch.jobs`'s.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from ..cache import atomic_write_text, default_cache_dir
from ..errors import InputError, SetupError
from .jobs import (
    STATE_DIR,
    execute_job,
    job_state,
    last_phase,
    log_path,
    read_json,
    run_argv,
    status_path,
    stop_path,
    write_summary,
)
from .manifest import Job, parse_manifest

EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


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
    """Ray, connected to ``address`` or to a local cluster it starts, and the folder of that
    local cluster's session files (None with ``address``) for the caller to remove."""
    try:
        import ray  # local: an optional dependency (extra "batch"), needed only to run jobs
    except ImportError:
        raise SetupError("`stylebrush batch` needs Ray: pip install 'sb_mitsuba[batch]' "
                         "(or pip install ray==2.60.0)") from None

    tmp = None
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
    return ray, tmp


def run_batch(jobs: list[Job], out: Path, opts: BatchOptions,
              echo: Callable[[str], None] = print) -> int:
    """Run every job that is not finished; returns the exit status (0 ok, 1 any failed,
    130 interrupted). Writes ``batch.csv`` and ``batch.png`` at the end."""
    out.mkdir(parents=True, exist_ok=True)
    (out / STATE_DIR).mkdir(exist_ok=True)
    todo: list[tuple[Job, bool]] = []
    for j in jobs:
        st = job_state(out, j.name)
        if st == "done":
            echo(f"skip  {j.name}: finished")
        elif st == "failed" and not opts.retry_failed:
            err = read_json(status_path(out, j.name)).get("error", "")
            echo(f"skip  {j.name}: failed before ({err}); pass --retry-failed to run it again")
        else:
            todo.append((j, (out / j.name / "checkpoint.pt").is_file() and
                         bool(read_json(out / j.name / "run.json"))))
    interrupted = False
    if todo:
        ray, ray_tmp = _init_ray(opts.address)
        try:
            interrupted = _run_on_ray(ray, todo, out, opts, echo, atomic_write_text)
        finally:
            ray.shutdown()
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            if ray_tmp:  # the local cluster's session files; jobs' logs are under `out`
                shutil.rmtree(ray_tmp, ignore_errors=True)
    records = write_summary(out, jobs)
    n_ok = sum(r["status"] == "done" for r in records)
    n_bad = sum(r["status"] == "failed" for r in records)
    echo(f"batch: {n_ok} done, {n_bad} failed, {len(records) - n_ok - n_bad} not finished; "
         f"summary in {out / 'batch.csv'} and {out / 'batch.png'}")
    if interrupted:
        return EXIT_INTERRUPTED
    return EXIT_OK if n_ok == len(records) else EXIT_FAILED


def _run_on_ray(ray, todo, out: Path, opts: BatchOptions, echo, write_text) -> bool:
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


def add_arguments(b) -> None:
    """The arguments of ``stylebrush batch`` (its row in :data:`sb_mitsuba.cli.COMMANDS`)."""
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
                   help="validate the manifest, open every file it names (missing or unreadable "
                        "ones listed with their manifest line) and list its jobs; run nothing")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")


#: What each path key of a job is, for messages; and how its file is opened by ``--check``.
_INPUT_KINDS = {"scene": "scene", "mesh": "mesh", "texture": "texture", "guide": "guidance texture",
                "style_mask_texture": "style-mask texture", "config": "config file",
                "style": "style image", "style_image_mask": "style-image mask"}


def _open_input(key: str, path: Path) -> None:
    """Open one input file as its run would (images decoded, scene XML parsed and the files
    it names looked for, meshes and configs read); raises InputError saying what is wrong."""
    import xml.etree.ElementTree as ET

    from ..scene.imageio import load_image

    what = _INPUT_KINDS[key]
    if key in ("scene", "mesh", "config"):
        if not path.is_file():
            raise InputError(f"{what} {path} does not exist" if not path.exists() else
                             f"{what} {path} is not a file")
        try:
            data = path.read_bytes()
        except OSError as e:
            raise InputError(f"{what} {path} cannot be read ({e.strerror or e})") from None
        if not data:
            raise InputError(f"{what} {path} is empty (0 bytes)")
        if path.suffix.lower() == ".xml":
            try:
                root = ET.fromstring(data)
            except ET.ParseError as e:
                raise InputError(f"{what} {path} is not valid XML: {e}") from None
            for s in root.iter("string"):
                f = path.parent / s.get("value", "")
                if s.get("name") == "filename" and not f.is_file():
                    raise InputError(f"{what} {path} names {s.get('value')!r}, which does not "
                                     f"exist ({f})")
        return
    load_image(path, what=what, mode="gray" if key == "guide" else "rgb")


def check_inputs(manifest: Path, jobs: list[Job]) -> None:
    """``batch --check``: open every file the jobs name (each once); raise one InputError
    listing every missing or unreadable one as ``MANIFEST:LINE: job NAME: key: problem``."""
    lines = manifest.read_text(encoding="utf-8").splitlines()

    def line_of(path: str, start: int | None) -> int | None:
        """The manifest line naming ``path`` (its file name, quoted): the first at or after
        the job's own line, else the first anywhere (a default or a [cross] entry)."""
        name = Path(path).name
        hits = [i + 1 for i, ln in enumerate(lines)
                if f'{name}"' in ln or f"{name}'" in ln]
        after = [h for h in hits if start is not None and h >= start]
        return (after or hits or [start])[0]

    seen: dict[str, str | None] = {}
    problems: list[str] = []
    for j in jobs:
        for key in _INPUT_KINDS:
            val = j.options.get(key)
            for v in ([val] if isinstance(val, str) else val or []):
                if v not in seen:
                    try:
                        _open_input(key, Path(v))
                        seen[v] = None
                    except InputError as e:
                        seen[v] = str(e)
                if seen[v] is not None:
                    ln = line_of(v, j.line)
                    problems.append(f"{manifest}:{ln}: job {j.name!r}: {key}: {seen[v]}"
                                    if ln else f"{manifest}: job {j.name!r}: {key}: {seen[v]}")
    if problems:
        raise InputError(f"{len(problems)} input file problem(s) in the manifest; fix them "
                         "and run --check again:\n  " + "\n  ".join(problems))


def cmd_batch(args) -> int:
    """``stylebrush batch``: exit 0 when every job is done, 1 when any failed, 2 for an
    invalid manifest or output folder, 130 when interrupted."""
    jobs = parse_manifest(args.manifest)
    out = Path(args.out)
    if args.check:
        check_inputs(Path(args.manifest), jobs)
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
    cache = args.cache or str(default_cache_dir())
    env = {k: os.environ[k] for k in ("PYTHONPATH", "DRJIT_LIBLLVM_PATH", "SB_MITSUBA_CACHE")
           if k in os.environ and not args.address}
    opts = BatchOptions(max_parallel=args.max_parallel, address=args.address,
                        retry_failed=args.retry_failed, variant=args.variant,
                        cache=str(Path(cache).resolve()) if not args.address else cache,
                        cpus=args.cpus_per_job, gpus=args.gpus_per_job,
                        eval_views=args.eval, progress=not args.no_progress, env=env)
    return run_batch(jobs, out.resolve(), opts)
