"""``stylebrush``: the command line. Owns progress bars, saving and Ctrl-C; the library reports
progress through callbacks.

Commands:
  run        stylize a scene's texture (flags generated from :class:`~sb_mitsuba.config.Config`)
  render     fragments, unlit views and lit previews of a scene (no stylization)
  guidance   ``preview``: what the guidance says, per view; ``generate``: a guidance texture
  eval       metrics of a finished run (direction alignment, style and content distance)
  batch      many runs from a TOML manifest, on Ray (sb_mitsuba/batch.py)

Errors on bad input print one line (``error: ...``) and exit with status 2; ``--debug``
shows the traceback. Owns argument parsing, progress display and error reporting only; the
work is done by the library modules it calls.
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
from tqdm import tqdm

from .batch.batch import add_arguments as batch_args
from .batch.batch import cmd_batch
from .cache import atomic_write_text, default_cache_dir
from .config import PRESETS, Config, make_config
from .errors import InputError, OutputError, SetupError
from .evaluate.metrics import evaluate_run
from .guidance.guidance import generate_guidance, guidance_preview
from .optim.checkpoint import load_checkpoint
from .optim.optimize import stylize
from .optim.precompute import preflight
from .outputs.export import export_mesh
from .outputs.outputs import (
    closeup_sheet,
    contact_sheet,
    final_texture,
    lit_previews,
    loss_plot,
    metrics_lines,
    scene_views,
    write_run_json,
)
from .progress import Event
from .render.fragments import render_fragments
from .render.seams import gutter_map
from .render.variant import choose_variant
from .scene.imageio import save_image
from .scene.scene import SceneInput, load_scene
from .scene.views import make_views
from .style.style import load_style

EXIT_OUTPUT = 1  # an output could not be written (disk full, read-only): nothing else is lost
EXIT_INPUT = 2
EXIT_INTERRUPTED = 130


# ------------------------------------------------------------------------------------------
# Argument parsing, generated from the Config dataclass
# ------------------------------------------------------------------------------------------


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("parameters (the paper's values unless the help says otherwise)")
    for f in dataclasses.fields(Config):
        flag = "--" + f.name.replace("_", "-")
        help_ = (f.metadata.get("help", "") + f" (default: {f.default}; see --preset)"
                 ).replace("%", "%%")  # argparse %-formats help texts
        kw: dict[str, Any] = {"dest": f.name, "default": None, "help": help_}
        if f.type in (bool, "bool"):
            kw["action"] = argparse.BooleanOptionalAction
        else:
            kw["type"] = {"int": int, "float": float, "str": str}.get(str(f.type), str)
            if f.metadata.get("choices"):
                kw["choices"] = f.metadata["choices"]
        g.add_argument(flag, **kw)


def config_from_args(args: argparse.Namespace) -> Config:
    overrides: dict[str, Any] = {}
    if getattr(args, "config", None):
        overrides.update(Config.from_toml(args.config))
    for f in dataclasses.fields(Config):
        v = getattr(args, f.name, None)
        if v is not None:
            overrides[f.name] = v
    return make_config(args.preset, **overrides)


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors raise :class:`InputError` (one line, exit 2)."""

    def error(self, message: str):  # type: ignore[override]
        raise InputError(f"{self.prog}: {message}; see `{self.prog} --help`")


def scene_args(q: argparse.ArgumentParser, scene_required: bool = True) -> None:
    """The scene inputs every subcommand reads (SCENE or --mesh, --texture, --guide ...)."""
    q.add_argument("scene", nargs=None if scene_required else "?",
                   help="Mitsuba scene .xml, or a mesh (.obj/.ply/.glb) with UVs")
    q.add_argument("--mesh", help="mesh file instead of a scene (same as SCENE)")
    q.add_argument("--texture", help="content texture (default: the scene's/material's)")
    q.add_argument("--guide", help="guidance texture with painted contour lines")
    q.add_argument("--unwrap", action="store_true",
                   help="unwrap a mesh without UVs automatically (xatlas)")


def run_args(r: argparse.ArgumentParser) -> None:
    scene_args(r, scene_required=False)
    r.add_argument("--style", action="append", default=[], metavar="S.jpg",
                   help="style image; repeat for several styles (needs a style-mask texture)")
    r.add_argument("--style-mask-texture", metavar="M.png",
                   help="texture choosing the style per region (one flat colour per style, "
                        "darkest = first --style)")
    r.add_argument("--style-image-mask", action="append", default=[], metavar="P.png",
                   help="partial-style mask on a style image (one per --style, in order)")
    r.add_argument("--out", help="output folder")
    r.add_argument("--force", action="store_true", help="overwrite an existing output folder")
    r.add_argument("--resume", metavar="DIR", help="continue an interrupted run in DIR")
    r.add_argument("--preset", default="paper", choices=sorted(PRESETS),
                   help="named parameter overrides (default: paper)")
    r.add_argument("--config", metavar="C.toml", help="TOML file of parameters")
    r.add_argument("--cache", default=None,
                   help="cache folder (default: $SB_MITSUBA_CACHE, else the user's cache "
                        "folder, e.g. ~/.cache/sb_mitsuba)")
    r.add_argument("--no-previews", action="store_true", help="skip the path-traced previews")
    r.add_argument("--progress", choices=("bars", "json"), default="bars",
                   help="bars: tqdm bars on stderr; json: one JSON object per line on stdout "
                        "(see JsonProgress), for programs such as the Blender add-on")
    add_config_arguments(r)


def render_args(v: argparse.ArgumentParser) -> None:
    scene_args(v)
    v.add_argument("--out", required=True)
    v.add_argument("--views", type=int, default=8, help="Fibonacci views to show")
    v.add_argument("--size", type=int, default=256)
    v.add_argument("--spp", type=int, default=64)
    v.add_argument("--force", action="store_true")


def guidance_args(gd: argparse.ArgumentParser) -> None:
    gsub = gd.add_subparsers(dest="guidance_command", required=True, metavar="ACTION")
    gp = gsub.add_parser("preview", help="direction field over a few views, and angle sets")
    scene_args(gp)
    gp.add_argument("--out", required=True)
    gp.add_argument("--views", type=int, default=4)
    gp.add_argument("--size", type=int, default=384)
    gp.add_argument("--tau", type=float, default=5.0)
    gp.add_argument("--force", action="store_true")
    gg = gsub.add_parser("generate", help="write a guidance texture from a field on the surface")
    scene_args(gg)
    gg.add_argument("--kind", choices=("stripes", "rings", "spirals"), default="rings")
    gg.add_argument("--axis", type=float, nargs=3, default=(0.0, 1.0, 0.0))
    gg.add_argument("--spacing", type=float, default=None, help="line spacing (mesh units)")
    gg.add_argument("--line-width", type=float, default=3.0, help="in texels")
    gg.add_argument("--size", type=int, default=1024)
    gg.add_argument("--output", "-o", required=True, help="PNG to write")
    gg.add_argument("--force", action="store_true")


def eval_args(e: argparse.ArgumentParser) -> None:
    e.add_argument("run_dir")
    e.add_argument("--views", type=int, default=16, help="held-out views to evaluate")
    e.add_argument("--train-views", type=int, default=8,
                   help="training views also measured, for reference (0: none)")


def build_parser() -> argparse.ArgumentParser:
    """The parser: global options, then one subparser per row of :data:`COMMANDS`."""
    p = _Parser(
        prog="stylebrush",
        description="Guided neural style transfer for textured meshes (Style Brush, on Mitsuba 3).")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    p.add_argument("--variant", default="auto",
                   help="Mitsuba variant: auto (cuda_ad_rgb if a GPU is usable, else "
                        "llvm_ad_rgb), or any variant name")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (help_, add_args, _) in COMMANDS.items():
        add_args(sub.add_parser(name, help=help_))
    return p


# ------------------------------------------------------------------------------------------
# Progress bars
# ------------------------------------------------------------------------------------------


class Bars:
    """One tqdm bar per phase, created when its first event arrives."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.bars: dict[str, Any] = {}

    def __call__(self, ev: Event) -> None:
        if ev.message:
            tqdm.write(f"note: {ev.message}")
        if not self.enabled:
            return
        bar = self.bars.get(ev.phase)
        if bar is None:
            bar = tqdm(total=ev.total, desc=f"{ev.phase:>16}", leave=True, dynamic_ncols=True,
                       file=sys.stderr)
            self.bars[ev.phase] = bar
        bar.n = ev.done
        if ev.loss:
            bar.set_postfix({k: f"{v:.4g}" for k, v in ev.loss.items() if k != "tv"},
                            refresh=False)
        bar.refresh()
        if ev.done >= ev.total:
            bar.close()

    def close(self) -> None:
        for b in self.bars.values():
            b.close()


class JsonProgress:
    """``--progress json``: one JSON object per line on stdout, flushed, nothing else on stdout.

    Updates: ``{"phase": str, "step": int, "total": int, "seconds_left": float | null,
    "elapsed": float}`` (``seconds_left`` of the current phase, from its rate so far; null before
    its second step), plus ``"loss"`` on optimization steps and ``"message"`` for a notice.
    Phases come in the library's order (``fragments``, ``contours``, ``dictionary``, ``scale``
    per scale) and then ``outputs``. The last line is ``{"status": "done" | "interrupted",
    "out": DIR, "texture": PNG, "glb": GLB | null, "checkpoint": PT | null, "seconds": float}``.
    Errors keep their ``error: ...`` line on stderr and exit status 2.
    """

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stdout
        self.t0 = time.perf_counter()
        self.phase_start: dict[str, tuple[float, int]] = {}

    def emit(self, obj: dict[str, Any]) -> None:
        self.stream.write(json.dumps(obj) + "\n")
        self.stream.flush()

    def __call__(self, ev: Event) -> None:
        now = time.perf_counter()
        t_start, s_start = self.phase_start.setdefault(ev.phase, (now, ev.done))
        rate_steps = ev.done - s_start
        left = ((now - t_start) / rate_steps * (ev.total - ev.done)) if rate_steps > 0 else None
        line: dict[str, Any] = {"phase": ev.phase, "step": ev.done, "total": ev.total,
                                "seconds_left": None if left is None else round(left, 2),
                                "elapsed": round(now - self.t0, 2)}
        if ev.loss:
            line["loss"] = {k: float(v) for k, v in ev.loss.items()}
        if ev.message:
            line["message"] = ev.message
        self.emit(line)

    def close(self) -> None:
        pass


# ------------------------------------------------------------------------------------------
# Commands
# ------------------------------------------------------------------------------------------


def _out_dir(path: str | None, force: bool, what: str = "output folder") -> Path:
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


def _load_scene(args: argparse.Namespace, style_mask: str | None = None) -> SceneInput:
    src = args.scene or args.mesh
    if not src:
        raise InputError("no scene given; pass SCENE.xml or --mesh M.obj")
    if args.scene and args.mesh:
        raise InputError("give either SCENE or --mesh, not both")
    return load_scene(src, texture=args.texture, guide=args.guide, style_mask=style_mask,
                      unwrap=args.unwrap)


def cmd_run(args: argparse.Namespace) -> int:
    resume = None
    if args.resume:
        out = Path(args.resume)
        state_path = out / "checkpoint.pt"
        resume = load_checkpoint(state_path)
        saved = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else {}
        inv = saved.get("invocation", {})
        # The invocation is restored from the run folder; flags given now are ignored.
        for k, val in inv.items():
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
    scene = _load_scene(args, args.style_mask_texture)
    styles = [load_style(s, args.style_image_mask[i] if args.style_image_mask else None,
                         notices=scene.notices) for i, s in enumerate(args.style)]
    styles = [st for st, _ in preflight(scene, styles, cfg, notices=scene.notices)]
    fresh = out is None and not (args.out and Path(args.out).exists())
    if out is None:
        out = _out_dir(args.out, args.force)
    created: list[Path] = [out] if fresh else []  # made by this run: removed if input is refused
    for n in scene.notices:
        print(f"note: {n}", file=sys.stderr)

    args.cache = str(Path(args.cache or default_cache_dir()).resolve())
    invocation = {k: getattr(args, k) for k in
                  ("scene", "mesh", "texture", "guide", "unwrap", "style", "style_mask_texture",
                   "style_image_mask", "cache", "no_previews", "preset")}
    invocation["out"] = str(out)
    atomic_write_text(out / "config.toml", cfg.to_toml())

    stop = {"flag": False}

    def on_signal(signum, frame):
        if stop["flag"]:  # second Ctrl-C: give up immediately
            raise KeyboardInterrupt
        stop["flag"] = True
        print("\ninterrupt: saving the current texture and a checkpoint "
              f"(resume with: stylebrush run --resume {out})", file=sys.stderr)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    json_out = args.progress == "json"
    bars = JsonProgress() if json_out else Bars()
    t0 = time.perf_counter()
    write_run_json(out / "run.json", cfg, scene=scene, styles=args.style, timings={},
                   history=[], extra={"invocation": invocation, "status": "running"})
    try:
        result = stylize(scene, styles, cfg, callback=bars, cache_dir=args.cache,
                         should_stop=lambda: stop["flag"], checkpoint_path=out / "checkpoint.pt",
                         resume=resume)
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
    shape = scene.texture.shape[:2]
    gutter = gutter_map(scene.mesh, shape)  # texture-independent: one for both textures below
    tex = final_texture(result.texture, result.used, shape, scene, gutter)
    save_image(out / "texture.png", tex)
    status = "interrupted" if result.interrupted else "done"
    timings = dict(result.timings)
    if not result.interrupted:
        t1 = time.perf_counter()
        if json_out:
            bars(Event("outputs", 0, 1))
        export_mesh(out, "stylized", scene.mesh.to_trimesh(), tex, **scene.sampling)
        orig = final_texture(result.original, result.used, shape, scene, gutter)
        save_image(out / "texture_color_matched.png", orig)
        loss_plot(result.history, out / "loss.png")
        contact_sheet(scene, orig, tex, out / "views.png")
        closeup_sheet(scene, tex, [s.image for s in styles], result.views, cfg.style_size, out,
                      masks=[s.mask for s in styles])
        if not args.no_previews:
            lit_previews(scene, {"before": scene.texture, "after": tex}, out, cfg)
        timings["outputs"] = time.perf_counter() - t1
    timings["total"] = time.perf_counter() - t0
    write_run_json(out / "run.json", cfg, scene=scene, styles=args.style, timings=timings,
                   history=result.history, peaks=result.peak_rss_mib,
                   extra={"invocation": invocation, "status": status,
                          "notices": scene.notices + result.notices})
    for n in result.notices:
        print(f"note: {n}", file=sys.stderr)
    if json_out:
        done = not result.interrupted
        bars.emit({"status": status, "out": str(out), "texture": str(out / "texture.png"),
                   "glb": str(out / "stylized.glb") if done else None,
                   "checkpoint": None if done else str(out / "checkpoint.pt"),
                   "seconds": round(timings["total"], 2)})
        return EXIT_INTERRUPTED if result.interrupted else 0
    if result.interrupted:
        print(f"interrupted: texture so far in {out / 'texture.png'}; resume with "
              f"`stylebrush run --resume {out}`", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"done in {timings['total']:.0f} s: {out / 'texture.png'}, {out / 'stylized.glb'}, "
          f"{'views and close-ups' if args.no_previews else 'previews'} in {out}")
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    scene = _load_scene(args)
    out = _out_dir(args.out, args.force)
    paths = scene_views(scene, out, args.views, args.size, args.spp)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_guidance(args: argparse.Namespace) -> int:
    scene = _load_scene(args)
    if args.guidance_command == "generate":
        outp = Path(args.output)
        if outp.exists() and not args.force:
            raise InputError(f"{outp} exists; pass --force to overwrite it")
        g = generate_guidance(scene.mesh.to_trimesh(), args.kind, size=args.size,
                              axis=tuple(args.axis), spacing=args.spacing,
                              line_width=args.line_width)
        save_image(outp, g)
        print(f"wrote {outp} ({args.kind}, {args.size}x{args.size})")
        return 0
    if scene.guide is None:
        raise InputError("no guidance texture: pass --guide G.png or declare a bitmap with "
                         "id 'guide' in the scene")
    out = _out_dir(args.out, args.force)
    views = make_views(scene.mesh.vertices, max(args.views * 6, 12), args.size)
    views = views.subset(np.linspace(0, len(views) - 1, args.views).round().astype(int))
    save_image(out / "guidance_preview.png",
               guidance_preview(scene, render_fragments(scene.mesh, views), args.tau))
    print(f"wrote {out / 'guidance_preview.png'} (columns: rendered guide, direction field, "
          "angle sets on a hue wheel)")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    metrics = evaluate_run(args.run_dir, n_views=args.views, train_views=args.train_views)
    print("\n".join(metrics_lines(metrics)))
    print(f"metrics written to {Path(args.run_dir) / 'run.json'}")
    return 0


#: The subcommands: name → (help, function adding its arguments, handler returning the exit
#: status). A new subcommand is one row here plus its two functions.
COMMANDS: dict[str, tuple[str, Any, Any]] = {
    "run": ("stylize a texture", run_args, cmd_run),
    "render": ("render views and lit previews of a scene", render_args, cmd_render),
    "guidance": ("preview or generate guidance", guidance_args, cmd_guidance),
    "eval": ("metrics of a finished run (writes them into run.json)", eval_args, cmd_eval),
    "batch": ("many runs from a TOML manifest, on Ray (local or a cluster)", batch_args,
              cmd_batch),
}


def _after_output_error(args: argparse.Namespace) -> str:
    """What to do after an output could not be written (the message's second half)."""
    folder = getattr(args, "resume", None) or getattr(args, "out", None)
    if args.command == "run" and folder and (Path(folder) / "checkpoint.pt").is_file():
        return (f"; the last checkpoint {Path(folder) / 'checkpoint.pt'} is intact: free some "
                f"space, then continue with `stylebrush run --resume {folder}`")
    return "; files written before are intact: free some space (or choose another --out) and "\
           "run again"


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_INPUT
    try:
        choose_variant(args.variant)
        return COMMANDS[args.command][2](args)
    except (InputError, SetupError) as e:
        if args.debug:
            raise
        print(f"error: {e}", file=sys.stderr)
        return EXIT_INPUT
    except OutputError as e:
        if args.debug:
            raise
        print(f"error: {e}{_after_output_error(args)}", file=sys.stderr)
        return EXIT_OUTPUT
    except KeyboardInterrupt:
        print("\ninterrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
