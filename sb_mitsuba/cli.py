"""``stylebrush``: the command line: the parser (flags generated from
:class:`~sb_mitsuba.config.Config`), the small commands and the error reporting.

Commands:
  run        stylize a scene's texture (runs.py)
  touchup    re-stylize only what a guidance edit changed, from a finished run (runs.py)
  render     fragments, unlit views and lit previews of a scene (no stylization)
  guidance   ``preview``: what the guidance says, per view; ``generate``: a guidance texture
  eval       metrics of a finished run (direction alignment, style and content distance)
  batch      many runs from a TOML manifest, on Ray (sb_mitsuba/batch/)

Errors on bad input print one line (``error: ...``) and exit with status 2; ``--debug``
shows the traceback. The library reports progress through callbacks; display.py shows it.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from . import __version__
from .batch.batch import add_arguments as batch_args
from .batch.batch import cmd_batch
from .config import PRESETS, Config
from .errors import InputError, OutputError, SetupError
from .evaluate.metrics import evaluate_run
from .guidance.guidance import generate_guidance, guidance_preview
from .outputs.outputs import (
    metrics_lines,
    scene_views,
)
from .render.fragments import render_fragments
from .render.variant import choose_variant, setup_line
from .runs import EXIT_INTERRUPTED, cmd_run, cmd_touchup, load_scene_args, output_dir
from .scene.imageio import (
    save_image,
)
from .scene.views import make_views

EXIT_OUTPUT = 1  # an output could not be written (disk full, read-only): nothing else is lost
EXIT_INPUT = 2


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
    q.add_argument("--shape", action="append", default=[], metavar="ID",
                   help="stylize only this textured shape of the scene (repeatable); the "
                        "other shapes stay as they are and still occlude")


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
    r.add_argument("--live-every", type=int, default=0, metavar="N",
                   help="write the texture so far to OUT/live.png every N steps (0: never)")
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
        formatter_class=argparse.RawDescriptionHelpFormatter,  # --version on one line
        description="Guided neural style transfer for textured meshes (Style Brush, on Mitsuba 3).")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    p.add_argument("--version", action="version",
                   version=f"stylebrush {__version__} ({setup_line()})")
    p.add_argument("--variant", default="auto",
                   help="Mitsuba variant: auto (cuda_ad_rgb if a GPU is usable, else "
                        "llvm_ad_rgb), or any variant name")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (help_, add_args, _) in COMMANDS.items():
        add_args(sub.add_parser(name, help=help_))
    return p


# ------------------------------------------------------------------------------------------
# Commands
# ------------------------------------------------------------------------------------------


def touchup_args(t: argparse.ArgumentParser) -> None:
    t.add_argument("run_dir", nargs="?", metavar="RUN_DIR",
                   help="a finished run's output folder (of `run` or `touchup`)")
    t.add_argument("--guide", help="the edited guidance texture (same size as the run's)")
    t.add_argument("--region", metavar="MASK.png",
                   help="texture-space mask of the texels to redo (white); with --guide, "
                        "restricts the guide's change to it")
    t.add_argument("--style", action="append", default=[], metavar="S.jpg",
                   help="style image(s) for the region (default: the run's)")
    t.add_argument("--style-mask-texture", metavar="M.png",
                   help="style-mask texture (default: the run's)")
    t.add_argument("--out", help="output folder (a new run folder)")
    t.add_argument("--force", action="store_true", help="overwrite an existing output folder")
    t.add_argument("--resume", metavar="DIR", help="continue an interrupted touch-up in DIR")
    t.add_argument("--no-previews", action="store_true", help="skip the path-traced previews")
    t.add_argument("--progress", choices=("bars", "json"), default="bars",
                   help="as for run")
    t.add_argument("--live-every", type=int, default=0, metavar="N",
                   help="write the texture so far to OUT/live.png every N steps (0: never)")
    add_config_arguments(t)


def cmd_render(args: argparse.Namespace) -> int:
    scene = load_scene_args(args)
    out = output_dir(args.out, args.force)
    paths = scene_views(scene, out, args.views, args.size, args.spp)
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0


def cmd_guidance(args: argparse.Namespace) -> int:
    scene = load_scene_args(args)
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
    out = output_dir(args.out, args.force)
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
    "touchup": ("re-stylize only what a guidance edit changed, from a finished run",
                touchup_args, cmd_touchup),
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


def console() -> NoReturn:
    """The ``stylebrush`` command: :func:`main`, then the process ends without tearing the
    interpreter down. That teardown (torch's modules, mostly) cost 0.5–1 s after every command,
    and every file is written, closed and renamed into place before :func:`main` returns. With
    Ray loaded (``batch``) the exit is the normal one: Ray's exit handlers stop its local
    cluster."""
    rc = main()
    if "ray" in sys.modules:
        sys.exit(rc)
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":
    console()
