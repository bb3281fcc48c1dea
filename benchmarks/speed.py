"""How many seconds does an optimization step take, and what does each part of it cost?

Answers it for docs/PERFORMANCE.md ("Per-step speed", the per-step tables and the step's
breakdown by part; ``make bench``'s first line). Default mode: per-step speed of the default path
against the fp32 exact-search reference, side by side. One command, one machine, one process:
prepares a preset's scales for real (cached in the default cache dir, so a rerun skips it), then
times optimization steps of every variant, interleaved (A, B, C, A, B, C, …) so a change of
machine load hits all of them alike, and prints seconds per step, the ratio to the reference, and
(``--profile``) a torch.profiler breakdown of one default step by kind of work.

    .venv/bin/python benchmarks/speed.py [--preset paper] [--steps 8] [--profile]

Variants (on the fragment renderer but the last; the same views, the same texture):
  reference   fp32 VGG, fp32 exact search, the whole view rendered (no window)
  window      the reference cropped to the object's window (window.py)
  all axes    the fragment path with the search in all 1152 channels (search_dims = 0)
  fragments   the preset's config with the fragment renderer (precision auto, window)
  mitsuba     the preset's config as it is: Mitsuba's antialiased render in the loop (spp from
              the texel density, the film cropped to the same window)
  no orient   mitsuba without the orientation term (orient_weight = 0): the term's cost
  σ blur      mitsuba with the one-σ step blur only (no footprint blur, no confidence)
  no jitter   mitsuba without the scale jitter (scale_jitter = 0): the jitter's cost

Other modes (one at a time; each takes its own options, listed by ``speed.py MODE --help``;
their bodies are in ``benchmarks/lib/``), all printing to stdout for docs/PERFORMANCE.md:

    speed.py --renderers [--preset preview] [--iterations 100] [--timing-only]
        fragment lookup vs Mitsuba's render in the loop: ms per render + backward, s per step
        and held-out quality of one run each (PERFORMANCE.md "Renderer in the loop")
    speed.py --step-blur [SCENE ...]
        ms of the step blurs after Adam at each preview scale (plain σ vs the defaults' blur)
    speed.py --phases [--presets preview paper] [--steps 12]
        per-phase seconds of each preset, the optimization extrapolated from a few steps
        (PERFORMANCE.md's per-preset table)
    speed.py --loss [--device cuda] [--tau 5] [--reps 2] [--sizes 256 512] [--bf16-build]
        dictionary build and NNFM loss fwd+bwd per search variant, with the recall against
        the fp32 exact search (PERFORMANCE.md "Style dictionary and loss")

Run time: the default mode at ``--preset paper`` takes ~10-20 min on the 2-core CPU (a cold
prepare included); ``--preset tiny --steps 2`` is a smoke run of about a minute.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent
sys.path[:0] = [str(BENCH.parent), str(BENCH)]

from lib import pop_flag, run_mode  # noqa: E402

#: The other modes: flag → (module in benchmarks/lib, help).
MODES = {
    "--renderers": ("renderers", "fragment lookup vs Mitsuba's render in the loop "
                    "(was bench_renderers.py)"),
    "--step-blur": ("step_blur", "seconds of the step blurs after Adam (was "
                    "bench_step_blur.py)"),
    "--phases": ("phases", "per-phase seconds of the presets (was bench_presets.py)"),
    "--loss": ("loss", "dictionary build and NNFM loss per search variant (was "
               "bench_loss.py)"),
}


def breakdown(cfg, data, views: list[int]) -> dict[str, float]:
    """CPU seconds of each part of a default step, timed separately (median over ``views``)."""
    import torch

    from sb_mitsuba.optim.adam import Adam
    from sb_mitsuba.precision import search_dtype, vgg_dtype
    from sb_mitsuba.render.render import BACKGROUND, render_from_fragments
    from sb_mitsuba.render.window import foreground_window
    from sb_mitsuba.style.features import feature_grid_labels, feature_grid_mask, get_extractor
    from sb_mitsuba.style.loss import _search_in_sets, nonempty_set_map

    ex = get_extractor("cpu", cfg.feature_downsample, vgg_dtype(cfg.vgg_precision, "cpu"))
    d = data.dictionaries[0]
    sd = search_dtype(cfg.search_precision, "cpu")
    out: dict[str, list[float]] = {}

    def clock(name, fn):
        t = time.process_time()
        r = fn()
        out.setdefault(name, []).append(time.process_time() - t)
        return r

    for v in views:
        mask = data.fragments.mask(v)
        win = foreground_window(mask, cfg.feature_downsample)
        tex = torch.tensor(np.asarray(data.original, np.float32), requires_grad=True)
        uv, m = data.fragments.uv(v)[win], mask[win]

        def render(tex=tex, uv=uv, m=m):
            img = render_from_fragments(tex, uv, m, BACKGROUND)
            img.sum().backward()
            return img.detach()

        img = clock("render (covered pixels)", render)
        x = img.permute(2, 0, 1)[None].requires_grad_(True)
        keep = feature_grid_mask(m, cfg.feature_downsample)
        sets = feature_grid_labels(data.sets[v][win].long(), cfg.feature_downsample)
        keep = keep & (sets >= 0)
        layers = clock("VGG conv layers forward", lambda x=x: ex.backbone.forward_layers(x))
        cut = [t.detach().requires_grad_(True) for t in layers]
        size = tuple(keep.shape)

        def hyper(cut=cut, keep=keep, size=size):
            from sb_mitsuba.style.features import hypercolumns

            f = hypercolumns(cut, size, keep)
            f.sum().backward()
            return f.detach()

        feats = clock("hypercolumns (fwd+bwd)", hyper)
        grads = [t.grad for t in cut]
        clock("VGG conv layers backward",
              lambda layers=layers, grads=grads: torch.autograd.backward(layers, grads))
        q = torch.nn.functional.normalize(feats - feats.mean(0), dim=1)
        eff = nonempty_set_map(d.counts)[sets[keep]]
        clock("directional NN search", lambda q=q, eff=eff: _search_in_sets(
            q, eff, d, sd or torch.float32, 1 << 24, 8, "loop", cfg.search_dims))
        opt = Adam([tex], lr=cfg.lr)
        clock("Adam step", opt.step)
    return {k: float(np.median(v)) for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    mode, rest = pop_flag(argv, MODES)
    if mode is not None:
        module = importlib.import_module(f"lib.{MODES[mode][0]}")
        return run_mode(module, rest, prog=f"speed.py {mode}")
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for flag, (_, text) in MODES.items():
        ap.add_argument(flag, action="store_true",
                        help=text + f"; its options: speed.py {flag} --help")
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--steps", type=int, default=8, help="timed steps per variant and scale")
    ap.add_argument("--scene", default="scenes/spot/spot.xml")
    ap.add_argument("--style", default="scenes/styles/starry_night.jpg")
    ap.add_argument("--profile", action="store_true", help="profile one default step")
    ap.add_argument("--threads", type=int, default=0,
                    help="torch threads (0 = torch's default); on a shared machine 1 thread "
                         "and the CPU-time column are the stable figures")
    a = ap.parse_args(rest)

    from sb_mitsuba.render.variant import choose_variant

    variant = choose_variant()
    import torch

    if a.threads:
        torch.set_num_threads(a.threads)

    from sb_mitsuba import Style
    from sb_mitsuba.cache import default_cache_dir
    from sb_mitsuba.config import make_config
    from sb_mitsuba.optim.adam import Adam
    from sb_mitsuba.optim.objectives import objective_for
    from sb_mitsuba.optim.optimize import view_loss
    from sb_mitsuba.optim.precompute import prepare, rare_texel_blurs
    from sb_mitsuba.optim.pyramid import StepBlur, blur_step
    from sb_mitsuba.render.footprint import loop_spp, texels_per_pixel
    from sb_mitsuba.render.fragments import texel_counts
    from sb_mitsuba.render.render import TextureRenderer
    from sb_mitsuba.render.window import foreground_window, full_window
    from sb_mitsuba.scene.imageio import load_image
    from sb_mitsuba.scene.scene import load_scene

    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__} "
          f"({torch.get_num_threads()} threads), {variant}; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    scene = load_scene(a.scene)
    style = Style(load_image(a.style))
    base = make_config(a.preset)
    t0 = time.perf_counter()
    scales, timings, _ = prepare(scene, [style], base, cache_dir=default_cache_dir())
    print(f"prepare ({a.preset}, cached after the first run): {time.perf_counter() - t0:.1f} s")

    frag = base.replace(renderer="fragments")
    variants = {
        "reference": (frag.replace(vgg_precision="fp32", search_precision="fp32"), False),
        "window": (frag.replace(vgg_precision="fp32", search_precision="fp32"), True),
        "all axes": (frag.replace(search_dims=0), True),
        "fragments": (frag, True),
        # the default render in the loop: Mitsuba through dr.wrap, antialiased, the film
        # cropped to the same window, spp from the texel density (Config.spp = 0)
        "mitsuba": (base.replace(renderer="mitsuba"), True),
        # the same without the orientation term (orient_weight = 0, the paper's loss)
        "no orient": (base.replace(renderer="mitsuba", orient_weight=0.0), True),
        # the default with the one-σ step blur only (no footprint blur, no confidence)
        "σ blur": (base.replace(renderer="mitsuba", footprint_blur=0.0, confident_views=0.0),
                   True),
        # the default without the scale jitter (each draw's VGG at the render's own scale)
        "no jitter": (base.replace(renderer="mitsuba", scale_jitter=0.0), True),
    }
    for s, data in enumerate(scales):
        r = data.fragments.resolution
        tex0 = torch.tensor(np.asarray(data.original, np.float32))
        used = torch.from_numpy(np.asarray(data.used, np.float32)[..., None])
        rng = np.random.default_rng(s)
        order = rng.choice(len(data.views), size=a.steps + 1, replace=len(data.views) <= a.steps)
        state = {}
        for name, (cfg, crop) in variants.items():
            tex = tex0.clone().requires_grad_(True)
            # each view's crop, as optimize makes them (the reference's: the whole view)
            wins = {int(v): foreground_window(data.fragments.mask(int(v)), cfg.feature_downsample)
                    if crop else full_window((r, r)) for v in order}
            # the dictionaries of this variant's precision (prepare builds or loads them)
            d = scales[s] if cfg.vgg_precision == base.vgg_precision else \
                prepare(scene, [style], cfg, cache_dir=default_cache_dir())[0][s]
            rend = None
            if cfg.renderer == "mitsuba":
                d = dataclasses.replace(d, spp=loop_spp(cfg.spp, d.fragments, d.tex_shape))
                rend = TextureRenderer(scene.mesh, d.views, d.original, **d.sampling)
            # the step blur after Adam (optimize.py), its maps made as prepare makes them
            keys = ("footprint_blur", "confident_views", "footprint_gain")
            if any(getattr(cfg, k) != getattr(base, k) for k in keys):
                counts = texel_counts(d.fragments, d.subpixel, d.tex_shape, d.sampling)
                conf, mask, smap, gain = rare_texel_blurs(cfg, scene.mesh, d.fragments, counts,
                                                          d.tex_shape, d.step_sigma)
                d = dataclasses.replace(d, confidence=conf, step_mask=mask, sigma_map=smap,
                                        step_gain=gain)
            blur = StepBlur.plan(d.step_sigma, d.used, "cpu", step_mask=d.step_mask,
                                 sigma_map=d.sigma_map, confidence=d.confidence,
                                 gain=d.step_gain)
            state[name] = (cfg, d, tex, Adam([tex], lr=cfg.lr),
                           objective_for(cfg, d), wins, {}, rend, blur)
        times: dict[str, list[tuple[float, float]]] = {k: [] for k in variants}

        def step(name: str, i: int, v: int, state=state, used=used) -> tuple[float, float]:
            cfg, d, tex, opt, obj, wins, weights, rend, blur = state[name]
            t, c = time.perf_counter(), time.process_time()
            opt.zero_grad(set_to_none=True)
            loss, _ = view_loss(cfg, d, tex, v, i, rend, obj, wins, weights)
            loss.backward()
            before = tex.detach().clone() if blur is not None else None
            opt.step()
            if before is not None:  # the default's blurred step (optimize.py)
                blur(tex, before)
            return time.perf_counter() - t, time.process_time() - c

        for i, v in enumerate(map(int, order)):
            for name in variants:
                dt = step(name, i, v)
                if i:  # the first step of each variant warms caches (weights, windows)
                    times[name].append(dt)
        ref = np.median(np.array(times["reference"]), 0)
        print(f"\nscale {s + 1}/{len(scales)}: render {r}², texture {data.tex_shape}, "
              f"{a.steps} steps per variant (median wall and CPU seconds per step)")
        spp = state["mitsuba"][1].spp
        if data.step_sigma > 0:  # the blurred step's own share, timed alone
            tex, before = tex0.clone(), tex0.clone()
            t = time.perf_counter()
            for _ in range(20):
                blur_step(tex, before, data.step_sigma, used)
            print(f"  (step blur σ = {data.step_sigma:.2f} texels, in every variant: "
                  f"{(time.perf_counter() - t) / 20 * 1000:.1f} ms per step)")
        print(f"  (mitsuba: {spp} spp from {texels_per_pixel(data.fragments, data.tex_shape):.2f}"
              " texels per pixel side)")
        for name, ts in times.items():
            wall, cpu = np.median(np.array(ts), 0)
            print(f"  {name:>10}: {wall:6.3f} s/step wall ({ref[0] / wall:4.2f}× the reference)"
                  f", {cpu:6.3f} s CPU ({ref[1] / cpu:4.2f}×)")
        if s == len(scales) - 1:
            parts = breakdown(variants["fragments"][0], scales[s], [int(v) for v in order[1:]])
            total = sum(parts.values())
            print("  fragment step by part (each timed on its own, fwd+bwd, median over the "
                  "views; CPU s):")
            for k, v in parts.items():
                print(f"    {k:>32}: {v:6.3f} s  {100 * v / total:4.1f} %")
        if a.profile and s == len(scales) - 1:
            from torch.profiler import ProfilerActivity, profile

            with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
                for v in map(int, order[:3]):
                    step("fragments", 0, v)
            print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))
            print(prof.key_averages(group_by_input_shape=True).table(
                sort_by="self_cpu_time_total", row_limit=30, max_name_column_width=28,
                max_shapes_column_width=70))
    print(f"\npeak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.2f} GiB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
