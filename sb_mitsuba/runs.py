"""Run folders: the ``run`` and ``touchup`` commands, what they read from a run folder and
everything they write into one (texture, meshes, previews, run.json, checkpoints, live.png).

Owns a run folder's life: created only after the inputs are read, removed again when input is
refused, resumable after an interrupt; the CLI (cli.py) parses the arguments and reports errors.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from .cache import atomic_write_text, default_cache_dir
from .config import Config, make_config
from .display import Bars, JsonProgress
from .errors import InputError
from .optim.checkpoint import load_checkpoint
from .optim.optimize import stylize
from .optim.precompute import preflight
from .optim.touchup import NothingToDo, compose, touchup
from .outputs.export import export_mesh
from .outputs.outputs import (
    closeup_sheet,
    contact_sheet,
    final_texture,
    lit_previews,
    loss_plot,
    save_parts,
    write_run_json,
)
from .progress import Event
from .render.seams import gutter_map
from .scene.imageio import (
    file_sha256,
    load_image,
    load_mask,
    resize_image,
    save_image,
    save_texture,
)
from .scene.scene import SceneInput, load_scene
from .style.style import load_style

EXIT_INTERRUPTED = 130  # the exit status of an interrupted run (as a shell's Ctrl-C)


def config_from_args(args: argparse.Namespace) -> Config:
    overrides: dict[str, Any] = {}
    if getattr(args, "config", None):
        overrides.update(Config.from_toml(args.config))
    for f in dataclasses.fields(Config):
        v = getattr(args, f.name, None)
        if v is not None:
            overrides[f.name] = v
    return make_config(args.preset, **overrides)


def output_dir(path: str | None, force: bool, what: str = "output folder") -> Path:
    if not path:
        raise InputError("no output folder given; pass --out DIR")
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"{what} {out} exists and is not a folder")
    if out.exists() and any(out.iterdir()) and not force:
        raise InputError(f"{what} {out} already exists and is not empty; pass --force to "
                         "overwrite it, --resume to continue it, or choose another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):  # writable? (root ignores permission bits)
            pass
    except OSError as e:
        reason = e.strerror or str(e)
        if isinstance(e, (FileExistsError, NotADirectoryError)):
            reason = "a part of the path is a file"
        raise InputError(f"{what} {out} cannot be created or written ({reason}); choose "
                         "another --out") from None
    return out


def load_scene_args(args: argparse.Namespace, style_mask: str | None = None) -> SceneInput:
    src = args.scene or args.mesh
    if not src:
        raise InputError("no scene given; pass SCENE.xml or --mesh M.obj")
    if args.scene and args.mesh:
        raise InputError("give either SCENE or --mesh, not both")
    return load_scene(src, texture=args.texture, guide=args.guide, style_mask=style_mask,
                      unwrap=args.unwrap, shapes=getattr(args, "shape", None) or None)


def _on_signals(stop: dict, resume_hint: str):
    """Ctrl-C / SIGTERM set ``stop["flag"]`` (the run saves and stops); a second gives up."""

    def on_signal(signum, frame):
        if stop["flag"]:  # second Ctrl-C: give up immediately
            raise KeyboardInterrupt
        stop["flag"] = True
        print(f"\ninterrupt: saving the current texture and a checkpoint (resume with: "
              f"{resume_hint})", file=sys.stderr)

    return {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}


def _live(out: Path, every: int, finish, bars) -> tuple[int, Any] | None:
    """``--live-every N``: the texture so far written to ``out/live.png`` every N steps
    (atomically; ``finish`` maps a scale's texture to the output's), its path reported."""
    if not every:
        return None

    def write(scale: int, texture: np.ndarray, *more) -> None:
        save_image(out / "live.png", finish(texture, *more))
        if isinstance(bars, JsonProgress):
            bars.emit({"live": str(out / "live.png"), "scale": scale + 1})

    return every, write


def _write_outputs(out: Path, scene: SceneInput, styles: list, cfg: Config, result, tex,
                   orig, before: np.ndarray, no_previews: bool) -> None:
    """Everything a finished run writes beside texture.png (the README's table)."""
    export_mesh(out, "stylized", scene.mesh, tex, source=scene.source, **scene.sampling)
    save_texture(out / "texture_color_matched.png", orig, scene.texture_format)
    save_parts(out, scene, tex)
    if scene.guide is not None:  # what a touch-up of this run compares its new guide with
        save_image(out / "guide.png", scene.guide)
    loss_plot(result.history, out / "loss.png")
    contact_sheet(scene, before, tex, out / "views.png")
    closeup_sheet(scene, tex, [s.image for s in styles], result.views, cfg.style_size, out,
                  masks=[s.mask for s in styles], upscale=cfg.style_upscale)
    if not no_previews:
        lit_previews(scene, {"before": scene.texture, "after": tex}, out, cfg)


def _finish(out: Path, bars, result, timings: dict, resume_cmd: str) -> int:
    """The last line of a run or touch-up (JSON, or a sentence) and its exit status."""
    status = "interrupted" if result.interrupted else "done"
    if isinstance(bars, JsonProgress):
        done = not result.interrupted
        bars.emit({"status": status, "out": str(out), "texture": str(out / "texture.png"),
                   "glb": str(out / "stylized.glb") if done else None,
                   "checkpoint": None if done else str(out / "checkpoint.pt"),
                   "seconds": round(timings["total"], 2)})
    elif result.interrupted:
        print(f"interrupted: texture so far in {out / 'texture.png'}; resume with "
              f"`{resume_cmd}`", file=sys.stderr)
    else:
        print(f"done in {timings['total']:.0f} s: {out / 'texture.png'}, "
              f"{out / 'stylized.glb'}, views, close-ups and previews in {out}")
    return EXIT_INTERRUPTED if result.interrupted else 0


def cmd_run(args: argparse.Namespace) -> int:
    resume = None
    if args.resume:
        out = Path(args.resume)
        resume = load_checkpoint(out / "checkpoint.pt")
        saved = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else {}
        # The invocation is restored from the run folder; flags given now are ignored.
        for k, val in saved.get("invocation", {}).items():
            if k not in ("resume", "force", "debug"):
                setattr(args, k, val)
        cfg = Config(**resume["config"]).validate()
    else:
        cfg = config_from_args(args)
        out = None
    if not args.style:
        raise InputError("no style image given; pass --style S.jpg")
    if args.style_image_mask and len(args.style_image_mask) != len(args.style):
        raise InputError(f"{len(args.style_image_mask)} --style-image-mask for "
                         f"{len(args.style)} --style; give one mask per style, in order")
    # Read every input before touching the output folder: bad input loses nothing.
    scene = load_scene_args(args, args.style_mask_texture)
    styles = _styles(args, scene, cfg)
    fresh = out is None and not (args.out and Path(args.out).exists())
    if out is None:
        out = output_dir(args.out, args.force)
    created: list[Path] = [out] if fresh else []  # made by this run: removed if input is refused
    for n in scene.notices:
        print(f"note: {n}", file=sys.stderr)
    args.cache = str(Path(args.cache or default_cache_dir()).resolve())
    invocation = {k: getattr(args, k) for k in INVOCATION}
    invocation["out"] = str(out)
    atomic_write_text(out / "config.toml", cfg.to_toml())
    stop = {"flag": False}
    old = _on_signals(stop, f"stylebrush run --resume {out}")
    bars = JsonProgress() if args.progress == "json" else Bars()
    t0 = time.perf_counter()
    write_run_json(out / "run.json", cfg, scene=scene, styles=args.style, timings={},
                   history=[], extra={"invocation": invocation, "status": "running"})
    shape = scene.texture.shape[:2]
    # texture-independent: one for both textures below, and cached for the next run
    gutter = gutter_map(scene.mesh, shape, cache_dir=args.cache)
    try:
        result = stylize(scene, styles, cfg, callback=bars, cache_dir=args.cache,
                         should_stop=lambda: stop["flag"], checkpoint_path=out / "checkpoint.pt",
                         resume=resume, live=_live(out, getattr(args, "live_every", 0),
                                                   lambda t: resize_image(t, shape), bars))
    except InputError:
        if resume is None and not (out / "checkpoint.pt").exists():
            for name in ("config.toml", "run.json", "loss_history.json"):
                (out / name).unlink(missing_ok=True)
            for d in created:
                if not any(d.iterdir()):
                    d.rmdir()
        raise
    finally:
        bars.close()
        for s, h in old.items():
            signal.signal(s, h)
    tex = final_texture(result.texture, result.used, shape, scene, gutter)
    save_texture(out / "texture.png", tex, scene.texture_format)
    timings = dict(result.timings)
    if not result.interrupted:
        t1 = time.perf_counter()
        if isinstance(bars, JsonProgress):
            bars(Event("outputs", 0, 1))
        orig = final_texture(result.original, result.used, shape, scene, gutter)
        _write_outputs(out, scene, styles, cfg, result, tex, orig, orig, args.no_previews)
        timings["outputs"] = time.perf_counter() - t1
    timings["total"] = time.perf_counter() - t0
    write_run_json(out / "run.json", cfg, scene=scene, styles=args.style, timings=timings,
                   history=result.history, peaks=result.peak_rss_mib,
                   extra={"invocation": invocation,
                          "status": "interrupted" if result.interrupted else "done",
                          "notices": scene.notices + result.notices})
    for n in result.notices:
        print(f"note: {n}", file=sys.stderr)
    return _finish(out, bars, result, timings, f"stylebrush run --resume {out}")


#: The run folder's record of what a run read (run.json "invocation"), restored by --resume
#: and read by touchup.
INVOCATION = ("scene", "mesh", "texture", "guide", "unwrap", "shape", "style",
              "style_mask_texture", "style_image_mask", "cache", "no_previews", "preset")


def _styles(args: argparse.Namespace, scene: SceneInput, cfg: Config) -> list:
    styles = [load_style(s, args.style_image_mask[i] if args.style_image_mask else None,
                         notices=scene.notices) for i, s in enumerate(args.style)]
    return [st for st, _ in preflight(scene, styles, cfg, notices=scene.notices)]


def _finished_run(run: Path) -> dict:
    """run.json of a finished run folder, or InputError saying what is missing."""
    if not (run / "run.json").is_file():
        raise InputError(f"{run} is not a run folder (no run.json); pass the --out folder of a "
                         "finished `stylebrush run`")
    info = json.loads((run / "run.json").read_text())
    if info.get("status") != "done" or not (run / "texture.png").is_file():
        raise InputError(f"{run} is not a finished run (status {info.get('status')!r}); finish "
                         f"it first with `stylebrush run --resume {run}`")
    return info


def _old_guide(run: Path, info: dict) -> np.ndarray | None:
    """The guide the run was made with: its guide.png, or the invocation's file if unchanged."""
    if (run / "guide.png").is_file():
        return load_image(run / "guide.png", what="the run's guide", mode="gray")
    src = info.get("invocation", {}).get("guide")
    if src and Path(src).is_file() and file_sha256(src) == info.get("input_hashes", {}).get(
            "guide"):
        return load_image(src, what="the run's guide", mode="gray")
    return None


def cmd_touchup(args: argparse.Namespace) -> int:
    resume = resume_cfg = None
    if args.resume:  # the touch-up's own invocation, as run --resume restores a run's
        out = Path(args.resume)
        resume = load_checkpoint(out / "checkpoint.pt")
        saved = json.loads((out / "run.json").read_text())
        for k, val in saved.get("touchup_invocation", {}).items():
            setattr(args, k, val)
        resume_cfg = saved["config"]
    if not args.run_dir:
        raise InputError("no run folder given; pass RUN_DIR (a finished run's --out folder)")
    run = Path(args.run_dir)
    info = _finished_run(run)
    inv = info.get("invocation", {})
    # The touch-up's own options are this invocation's or the defaults: a run's config.toml
    # holds touchup_* only because it holds every field, and they never acted on the run.
    base = {k: v for k, v in Config.from_toml(run / "config.toml").items()
            if not k.startswith("touchup_")}
    over = {f.name: getattr(args, f.name) for f in dataclasses.fields(Config)
            if getattr(args, f.name, None) is not None}
    cfg = Config(**(resume_cfg if resume else {**base, **over})).validate()
    if not args.guide and not args.region:
        raise InputError("nothing to change: pass --guide NEW.png (the edited guidance) or "
                         "--region MASK.png")
    previous = load_image(run / "texture.png", what="the run's texture")
    old_guide = _old_guide(run, info)
    if old_guide is not None and old_guide.shape != previous.shape[:2]:
        old_guide = resize_image(old_guide, previous.shape[:2])
    if args.guide and old_guide is not None:
        new = load_image(args.guide, what="guidance texture", mode="gray")
        if new.shape not in (old_guide.shape, previous.shape[:2]):
            raise InputError(f"guidance texture {args.guide} is {new.shape[1]}x{new.shape[0]}; "
                             f"expected the run's {old_guide.shape[1]}x{old_guide.shape[0]}")
    elif args.guide and not args.region:
        raise InputError(f"{run} does not keep the guide it was made with (no guide.png and "
                         "its guide file changed); pass --region MASK.png to say what to redo")
    ns = argparse.Namespace(**{k: inv.get(k) for k in INVOCATION})
    ns.guide = args.guide or inv.get("guide")
    ns.style = args.style or inv.get("style") or []
    ns.style_image_mask = [] if args.style else (inv.get("style_image_mask") or [])
    scene = load_scene_args(ns, args.style_mask_texture or inv.get("style_mask_texture"))
    styles = _styles(ns, scene, cfg)
    region = load_mask(args.region, what="region mask") if args.region else None
    cache = str(Path(inv.get("cache") or default_cache_dir()).resolve())
    fresh = resume is None and not (args.out and Path(args.out).exists())
    out = Path(args.resume) if resume else output_dir(args.out, args.force)
    touch_inv = {k: getattr(args, k) for k in ("run_dir", "guide", "region", "style",
                                                "style_mask_texture", "no_previews")}
    shape = scene.texture.shape[:2]
    gutter = gutter_map(scene.mesh, shape, cache_dir=cache)
    stop = {"flag": False}
    old = _on_signals(stop, f"stylebrush touchup --resume {out}")
    bars = JsonProgress() if args.progress == "json" else Bars()
    t0 = time.perf_counter()
    atomic_write_text(out / "config.toml", cfg.to_toml())
    write_run_json(out / "run.json", cfg, scene=scene, styles=ns.style, timings={}, history=[],
                   extra={"touchup_of": str(run.resolve()), "touchup_invocation": touch_inv,
                          "status": "running"})
    try:
        tu = touchup(scene, styles, previous, cfg, region=region,
                     old_guide=old_guide if args.guide else None,
                     callback=bars, cache_dir=cache, should_stop=lambda: stop["flag"],
                     checkpoint_path=out / "checkpoint.pt", resume=resume,
                     live=_live(out, getattr(args, "live_every", 0), lambda t, reg: compose(
                         previous, resize_image(t, shape), reg), bars))
    except InputError as e:
        if fresh:  # an empty or whole-chart region: what was written goes again
            for name in ("config.toml", "run.json", "loss_history.json"):
                (out / name).unlink(missing_ok=True)
            if not any(out.iterdir()):
                out.rmdir()
        if isinstance(e, NothingToDo):
            print(f"{e}; {run} stays as it is", file=sys.stderr)
            return 0
        raise
    finally:
        bars.close()
        for s, h in old.items():
            signal.signal(s, h)
    result = tu.result
    new = final_texture(result.texture, result.used, shape, scene, gutter)
    tex = compose(previous, new, tu.region)
    save_texture(out / "texture.png", tex, scene.texture_format)
    save_image(out / "region.png", np.maximum(tu.region.weight * 0.6, tu.region.changed * 1.0))
    timings = dict(result.timings)
    if not result.interrupted:
        t1 = time.perf_counter()
        orig = (load_image(run / "texture_color_matched.png", what="the run's colour match")
                if (run / "texture_color_matched.png").is_file() else previous)
        _write_outputs(out, scene, styles, cfg, result, tex, orig, previous, args.no_previews)
        timings["outputs"] = time.perf_counter() - t1
    timings["total"] = time.perf_counter() - t0
    invocation = {**{k: getattr(ns, k) for k in INVOCATION}, "out": str(out), "cache": cache}
    write_run_json(out / "run.json", cfg, scene=scene, styles=ns.style, timings=timings,
                   history=result.history, peaks=result.peak_rss_mib,
                   extra={"invocation": invocation, "touchup_of": str(run.resolve()),
                          "touchup_invocation": touch_inv,
                          "region": {"share": round(tu.region.share, 4),
                                     "changed_share": round(float(tu.region.changed.mean()), 4),
                                     "reach_texels": round(tu.region.reach, 1),
                                     "views": tu.views},
                          "status": "interrupted" if result.interrupted else "done",
                          "notices": scene.notices + result.notices})
    return _finish(out, bars, result, timings, f"stylebrush touchup --resume {out}")


