"""What a run leaves in its output folder: texture, meshes, previews, plots, run.json.

Every file is written atomically (temporary file + rename), so an interrupted run never
leaves a half-written output behind.

Owns the files a run writes, the ``render`` command's pictures and the text of ``eval``'s
figures (:func:`metrics_lines`); it must not optimize or print.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .. import __version__
from ..cache import atomic_path, atomic_write_text
from ..config import Config
from ..memory import take_peak
from ..render.fragments import render_fragments
from ..render.render import render_lit
from ..render.seams import GutterMap, continue_across
from ..scene.imageio import resize_image, save_image, save_texture
from ..scene.scene import SceneInput
from ..scene.shapes import split
from ..scene.views import Views, heldout_view_groups, make_views, turntable_views
from .export import pad_texture


def final_texture(result_texture: np.ndarray, used: np.ndarray, shape: tuple[int, int],
                  scene: SceneInput | None = None, gutter: GutterMap | None = None
                  ) -> np.ndarray:
    """Pad the gutters outside the UV islands with each one's nearest island colour
    (:func:`~.export.pad_texture`), resize to the input texture's resolution, then,
    given the ``scene``, fill the gutter beyond each UV seam with the surface continued from
    the other island (:func:`~sb_mitsuba.render.seams.continue_across`, with the scene's bitmap
    lookup; ``gutter``: its :func:`~sb_mitsuba.render.seams.gutter_map` at ``shape``, to share
    between the textures of one run). ``(H, W, 3)`` float32 in [0, 1]."""
    tex = np.clip(result_texture, 0, 1).astype(np.float32)
    if used.any():
        tex = pad_texture(tex, used)
    if tex.shape[:2] != tuple(shape):
        tex = resize_image(tex, shape)
    if scene is not None:
        tex = continue_across(tex, scene.mesh, gutter=gutter, **scene.sampling)
    return np.clip(tex, 0, 1).astype(np.float32)


def save_parts(out: Path, scene: SceneInput, texture: np.ndarray) -> list[Path]:
    """A multi-shape scene's stylized textures, each cut out of the atlas ``texture`` (at
    the input atlas's size) at its own size and format: ``texture_<name>.png`` (and the
    input's EXR/HDR suffix for a linear one, :func:`save_texture`). None for one texture."""
    if len(scene.parts) < 2:
        return []
    return [save_texture(out / f"texture_{part.name}.png", img, part.fmt)
            for part, img in zip(scene.parts, split(texture, scene.parts, texture.shape[:2]),
                                 strict=True)]


def package_versions() -> dict[str, str]:
    # Local: importing Mitsuba/Dr.Jit costs a second, and only run.json needs their versions.
    import drjit
    import mitsuba

    return {"sb_mitsuba": __version__, "mitsuba": mitsuba.__version__,
            "drjit": drjit.__version__, "torch": torch.__version__,
            "numpy": np.__version__, "python": platform.python_version()}


def machine() -> dict[str, Any]:
    info = {"platform": platform.platform(), "processor": platform.processor(),
            "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads()}
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    return info


#: The loss plot's colour per scale (matplotlib's first four of "tab10").
SCALE_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40))


def axis_ticks(lo: float, hi: float, most: int = 6) -> np.ndarray:
    """Round tick values in [lo, hi]: multiples of 1, 2 or 5 × 10^k, at most ``most`` of them."""
    span = max(hi - lo, 1e-12)
    for k in range(int(math.floor(math.log10(span / most))), int(math.ceil(math.log10(span))) + 2):
        for m in (1, 2, 5):
            step = m * 10.0 ** k
            ticks = np.arange(math.ceil(lo / step), math.floor(hi / step) + 1) * step
            if len(ticks) <= most:
                return ticks
    return np.array([lo, hi])


def loss_plot(history: list[dict[str, Any]], path: Path, size: tuple[int, int] = (600, 320)
              ) -> None:
    """``loss.png``: the style loss (else the total) per step, one colour per scale, each
    scale's raw values faint and their moving average over 1/25 of its steps bold; ``size``
    (width, height) in pixels. Drawn with Pillow, not matplotlib, whose import alone costs
    ~0.5 s a process."""
    from PIL import Image, ImageDraw, ImageFont

    width, height = size
    left, right, top, bottom = 60, 14, 12, 40
    img = Image.new("RGB", size, "white")
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default(size=12)
    curves, step = [], 0
    for s in sorted({h["scale"] for h in history}):
        y = np.array([h.get("style", h.get("total", np.nan)) for h in history if h["scale"] == s],
                     np.float64)
        curves.append((s, np.arange(step, step + len(y)), y))
        step += len(y)
    values = np.concatenate([c[2] for c in curves]) if curves else np.zeros(0)
    values = values[np.isfinite(values)]
    y0, y1 = (float(values.min()), float(values.max())) if values.size else (0.0, 1.0)
    pad = 0.05 * (y1 - y0) if y1 > y0 else max(abs(y0), 1.0) * 0.05
    y0, y1, x1 = y0 - pad, y1 + pad, max(step - 1, 1)

    def xy(x: np.ndarray, y: np.ndarray) -> list[tuple[float, float]]:
        px = left + 4 + x / x1 * (width - left - right - 8)
        py = top + (y1 - y) / (y1 - y0) * (height - top - bottom)
        return list(zip(px.tolist(), py.tolist(), strict=True))

    grid, ink = (225, 225, 225), (40, 40, 40)
    for t in axis_ticks(y0, y1):
        (_, ty), = xy(np.zeros(1), np.array([t]))
        draw.line([(left, ty), (width - right, ty)], fill=grid)
        draw.text((left - 5, ty), f"{t:.6g}", fill=ink, font=font, anchor="rm")
    for t in axis_ticks(0, x1):
        (tx, _), = xy(np.array([t]), np.zeros(1))
        draw.line([(tx, top), (tx, height - bottom)], fill=grid)
        draw.text((tx, height - bottom + 4), f"{t:.0f}", fill=ink, font=font, anchor="mt")
    draw.text(((left + width - right) / 2, height - 4), "step", fill=ink, font=font, anchor="md")
    label = Image.new("RGB", (90, 16), "white")
    ImageDraw.Draw(label).text((45, 8), "style loss", fill=ink, font=font, anchor="mm")
    img.paste(label.rotate(90, expand=True), (2, (top + height - bottom) // 2 - 45))
    for s, x, y in curves:
        colour = SCALE_COLOURS[s % len(SCALE_COLOURS)]
        faint = tuple(int(255 - 0.35 * (255 - c)) for c in colour)
        k = max(1, len(y) // 25)
        smooth = np.convolve(y, np.ones(k) / k, mode="valid") if len(y) >= k else y[:0]
        for xs, ys, fill, w in ((x, y, faint, 1), (x[k - 1:], smooth, colour, 2)):
            ok = np.isfinite(ys)  # a non-finite value breaks the line
            for run in np.split(np.arange(len(ys)), np.flatnonzero(np.diff(ok)) + 1):
                if len(run) > 1 and ok[run[0]]:
                    draw.line(xy(xs[run], ys[run]), fill=fill, width=w)
    draw.rectangle([left, top, width - right, height - bottom], outline=ink)  # over the lines
    for i, (s, _, _) in enumerate(curves):  # the legend, top right
        ly = top + 10 + 16 * i
        draw.line([(width - right - 86, ly), (width - right - 66, ly)],
                  fill=SCALE_COLOURS[s % len(SCALE_COLOURS)], width=2)
        draw.text((width - right - 60, ly), f"scale {s + 1}", fill=ink, font=font, anchor="lm")
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")


def contact_sheet(scene: SceneInput, before: np.ndarray, after: np.ndarray, path: Path,
                  n: int = 4, size: int = 256) -> None:
    """A few Fibonacci views, unlit: top row before (colour-matched original), bottom after."""
    views = make_views(scene.mesh.vertices, max(n * 5, 20), size)
    pick = np.linspace(0, len(views) - 1, n).round().astype(int)
    frags = render_fragments(scene.mesh, views.subset(pick))
    rows = [np.concatenate(list(frags.render(tex, 1.0, **scene.sampling).numpy()), axis=1)
            for tex in (before, after)]
    save_image(path, np.concatenate(rows, axis=0))


#: The close-up sheet's held-out group (views.HELDOUT_GROUPS) and its film, in training films.
CLOSEUP_GROUP, CLOSEUP_FILM = "close-up 3x", 2


def closeup_views(vertices: np.ndarray, train: Views) -> tuple[Views, float]:
    """The close-up sheet's cameras (the held-out CLOSEUP_GROUP at CLOSEUP_FILM × the training
    resolution) and their magnification over a training camera's pixels."""
    group = {g.name: g for g in heldout_view_groups(vertices, train)}[CLOSEUP_GROUP]
    return (group.views.with_resolution(CLOSEUP_FILM * train.resolution),
            group.magnification * CLOSEUP_FILM)


def closeup_sheet(scene: SceneInput, texture: np.ndarray, styles: list[np.ndarray],
                  train: Views, style_size: int, out: Path, n: int = 2,
                  masks: list[np.ndarray | None] | None = None, upscale: bool = False) -> Path:
    """``out/closeup.png``: what an artist sees close to the surface, beside the painting at the
    same scale (issue 11, item 6). Left: the ``n`` best-covered cameras of the held-out
    ``close-up 3x`` group (3× the training magnification, rolled up vectors, none a training
    camera), unlit, at CLOSEUP_FILM × the training resolution; right: the centre of each style
    image (H, W, 3) as the loss sees it (``style_size``; enlarged to it with ``upscale``,
    Config.style_upscale), magnified by the same 3 × 2 = 6 and
    resampled as the render resamples the texture (bilinear), since the loss matches one style
    pixel to one training pixel; for a partial style (``masks``,
    (H, W) bool or None per style) a crop inside its mask, the part the loss imitates."""
    # the metrics' own reference and crop, not copies
    from ..evaluate.texture_metrics import crop_origin, style_as_seen

    views, mag = closeup_views(scene.mesh.vertices, train)
    res = views.resolution
    frags = render_fragments(scene.mesh, views)
    best = np.argsort([-int(frags.mask(i).sum()) for i in range(len(frags))])[:n]
    tiles = list(frags.render(texture, 1.0, best, **scene.sampling).numpy())
    side = max(1, math.ceil(res / mag))
    for style, smask in zip(styles, masks or [None] * len(styles), strict=True):
        img = style_as_seen(style, style_size, upscale)
        h, w = img.shape[:2]
        seen = None if smask is None else resize_image(smask.astype(np.float32), (h, w)) > 0.5
        y, x = crop_origin((h, w), side, seen)
        crop = img[y:y + side, x:x + side]
        # bilinear, as the render magnifies the texture (its texels through the bitmap's
        # bilinear lookup): nearest would show the painting as sharp-edged blocks
        tiles.append(resize_image(crop, (round(crop.shape[0] * mag),
                                         round(crop.shape[1] * mag)))[:res, :res])
    sheet = np.ones((res, sum(t.shape[1] for t in tiles) + 8 * (len(tiles) - 1), 3), np.float32)
    x = 0
    for t in tiles:
        sheet[: t.shape[0], x:x + t.shape[1]] = t
        x += t.shape[1] + 8
    save_image(out / "closeup.png", sheet)
    return out / "closeup.png"


def scene_views(scene: SceneInput, out: Path, n_views: int = 8, size: int = 256,
                spp: int = 64) -> list[Path]:
    """``stylebrush render``: unlit Fibonacci views of the scene's texture, their fragment UVs
    (red = u, green = v, black off the mesh) and a lit turntable, as PNGs in ``out``."""
    views = make_views(scene.mesh.vertices, n_views, size)
    frags = render_fragments(scene.mesh, views)
    save_image(out / "views.png", np.concatenate(
        list(frags.render(scene.texture, 1.0, **scene.sampling).numpy()), axis=1))
    uvs = [np.concatenate([frags.uv(i).numpy(), np.zeros((size, size, 1))], -1)
           * frags.mask(i).numpy()[..., None] for i in range(len(views))]
    save_image(out / "fragments_uv.png", np.clip(np.concatenate(uvs, axis=1), 0, 1))
    lit = lit_previews(scene, {"lit": scene.texture}, out,
                       Config(preview_spp=spp, preview_size=size))
    return [out / "views.png", out / "fragments_uv.png", *lit]


def lit_previews(scene: SceneInput, textures: dict[str, np.ndarray], out: Path, cfg: Config,
                 n: int = 4) -> list[Path]:
    """Path-traced turntables (``n`` views side by side), one PNG per texture."""
    views = turntable_views(scene.mesh.vertices, n=n, size=cfg.preview_size)
    paths = []
    for name, tex in textures.items():
        imgs = render_lit(scene.mesh, tex, views, spp=cfg.preview_spp, **scene.sampling)
        p = out / f"preview_{name}.png"
        save_image(p, np.concatenate(imgs, axis=1))
        paths.append(p)
    return paths


def write_run_json(path: Path, cfg: Config, *, scene: SceneInput, styles: list[str],
                   timings: dict[str, float], history: list[dict[str, Any]],
                   extra: dict[str, Any] | None = None,
                   peaks: dict[str, float] | None = None) -> None:
    """run.json (and loss_history.json) of a run. ``peaks``: the run's peak RSS (MiB) per
    phase (memory.py); the phase since the last reading is added as "outputs", and "total"."""
    last = history[-1] if history else {}
    tail = [h for h in history[-20:]]
    final = {k: float(np.mean([h[k] for h in tail])) for k in last if k not in
             ("scale", "iteration")} if tail else {}
    data = {
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "scene": str(scene.source), "texture": str(scene.texture_path),
        "styles": styles, "input_hashes": scene.hashes,
        "config": cfg.to_dict(), "versions": package_versions(), "machine": machine(),
        "seconds": {k: round(v, 3) for k, v in timings.items()},
        "final_losses": final, "steps": len(history),
        "notices": scene.notices,
    }
    if len(scene.parts) > 1:  # a multi-shape scene's textures (save_parts)
        data["textures"] = [{"file": f"texture_{p.name}.png", "shapes": list(p.shapes),
                             "input": str(p.path), "atlas_box": list(p.box)}
                            for p in scene.parts]
    if path.exists():
        try:
            old = json.loads(path.read_text())
            if "metrics" in old:
                data["metrics"] = old["metrics"]
        except (OSError, ValueError):
            pass
    if peaks is not None:
        data["peak_rss_mib"] = {**peaks, "outputs": take_peak()}
        data["peak_rss_mib"]["total"] = max(data["peak_rss_mib"].values())
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        data["peak_gpu_mib"] = round(torch.cuda.max_memory_allocated() / 2**20, 1)
    if extra:
        data.update(extra)
    atomic_write_text(path, json.dumps(data, indent=2, default=str) + "\n")
    atomic_write_text(path.with_name("loss_history.json"), json.dumps(history) + "\n")


def metrics_lines(d: dict, indent: str = "") -> list[str]:
    """:func:`~sb_mitsuba.evaluate.metrics.evaluate_run`'s
    metrics as the text lines ``stylebrush eval``
    prints: one ``name: value`` per figure, nested groups indented, the held-out camera groups
    in words (``texel 1:1`` with the group whose cameras it repeats and its ``note``, if any;
    ``optimized_by``, the labels of docs/RESULTS.md, left out)."""
    lines = []
    for k, v in d.items():
        if k == "optimized_by":
            continue
        if isinstance(v, dict):
            lines += [f"{indent}{k}:", *metrics_lines(v, indent + "  ")]
        elif k == "groups":
            lines.append(f"{indent}held-out groups:")
            for g in v:
                near = g["nearest_train_deg"]
                lines.append(f"{indent}  {g['name']}: {g['n']} views at {g['distance']:.1f} "
                             f"radii, fov {g['fov_deg']:.1f}°, magnification "
                             f"{g['magnification']:.2f}, {min(near):.1f}–{max(near):.1f}° from "
                             "the nearest training camera"
                             + (f" (the {g['repeats']} cameras)" if g.get("repeats") else ""))
                if g.get("note"):
                    lines.append(f"{indent}    {g['note']}")
                gm = g.get("metrics", {})
                if "swd_relu4_1_mag" in gm:
                    lines.append(f"{indent}    swd_relu4_1 / relu5_1 against the painting "
                                 f"magnified as much: {gm['swd_relu4_1_mag']:.1f} / "
                                 f"{gm.get('swd_relu5_1_mag', float('nan')):.1f} (at its own "
                                 f"scale: {gm['swd_relu4_1']:.1f} / "
                                 f"{gm.get('swd_relu5_1', float('nan')):.1f})")
        else:
            lines.append(f"{indent}{k:>24}: " + (f"{v:.4f}" if isinstance(v, float) else f"{v}"))
    return lines
