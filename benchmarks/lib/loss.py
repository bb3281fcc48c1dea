"""``speed.py --loss``: style-dictionary build and directional-NNFM loss evaluation (CPU or CUDA).

Run: ``.venv/bin/python benchmarks/speed.py --loss [--device cuda] [--tau 5] [--reps 3]``.
Prints the dictionary build time/size for scenes/styles/starry_night.jpg (τ = 5°, ETF 10/10),
then seconds per loss evaluation (forward + backward) of the VGG extractor and of NNFM
separately at 256² and 512² renders (a great_wave crop, ~60 % foreground disc), comparing
search variants side by side (full channels or the keys' principal axes, ``search_dims``),
with the fraction of neighbours equal to the float32 exact search (the recall).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import torch

from sb_mitsuba.flow.etf import angle_sets, edge_tangent_flow
from sb_mitsuba.style.dictionary import build_dictionary, estimate_dictionary_bytes
from sb_mitsuba.style.features import feature_grid_labels, feature_grid_mask, get_extractor
from sb_mitsuba.style.loss import nnfm_loss

ROOT = Path(__file__).resolve().parents[2]


def load(path: Path, size: tuple[int, int] | None = None) -> torch.Tensor:
    from PIL import Image

    im = Image.open(path).convert("RGB")
    if size:
        im = im.resize(size, Image.BILINEAR)
    return torch.from_numpy(np.asarray(im, np.float32) / 255)  # (H, W, 3)


def sync(dev: torch.device) -> None:
    if dev.type == "cuda":
        torch.cuda.synchronize()


def timed(fn, reps: int, dev: torch.device) -> float:
    fn()  # warm-up (caches, allocator)
    sync(dev)
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    sync(dev)
    return (time.perf_counter() - t) / reps


def configure(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--tau", type=float, default=5.0)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    ap.add_argument("--bf16-build", action="store_true",
                    help="also build the dictionary with the bfloat16 VGG (time only)")


def run(args: argparse.Namespace) -> None:
    dev = torch.device(args.device)
    print(f"device {dev}, torch {torch.__version__}, threads {torch.get_num_threads()}")

    style = load(ROOT / "scenes/styles/starry_night.jpg")
    h, w = style.shape[:2]
    est = estimate_dictionary_bytes(h, w, args.tau, 4, torch.float16)
    print(f"style {w}×{h}, τ = {args.tau}°, estimate ≤ {est / 2**20:.0f} MiB")
    t = time.perf_counter()
    angle, _ = edge_tangent_flow(style.to(dev) @ torch.tensor([.299, .587, .114], device=dev),
                                 10, 10)
    print(f"  ETF 10/10 on the style: {time.perf_counter() - t:.2f} s")
    dicts = {}
    builds = [("fp32 VGG", torch.float32)]
    if args.bf16_build:
        builds.append(("bf16 VGG", torch.bfloat16))
    for name, dt in builds:
        ex = get_extractor(dev, 4, dt)
        t = time.perf_counter()
        d = build_dictionary(style, tau=args.tau, etf_radius=10, etf_iterations=10, extractor=ex)
        sync(dev)
        dt_s = time.perf_counter() - t
        c = d.counts
        print(f"  build ({name}): {dt_s:.1f} s, {d.features.shape[0]} features, "
              f"{d.nbytes / 2**20:.0f} MiB, per set min/median/max "
              f"{int(c.min())}/{int(c.median())}/{int(c.max())}")
        dicts[name] = d
    d = dicts["fp32 VGG"]

    wave = load(ROOT / "scenes/styles/great_wave.jpg")
    for size in args.sizes:
        side = min(wave.shape[0], wave.shape[1])
        crop = wave[:side, :side].permute(2, 0, 1)[None]
        img = torch.nn.functional.interpolate(crop, size=(size, size), mode="bilinear",
                                              antialias=True, align_corners=False).to(dev)
        yy, xx = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
        r = math.sqrt(0.6 / math.pi) * size
        fg = ((yy - size / 2) ** 2 + (xx - size / 2) ** 2 < r * r).to(dev)
        ang, _ = edge_tangent_flow(img[0].permute(1, 2, 0) @ torch.tensor(
            [.299, .587, .114], device=dev), 5, 5)
        sets_full = angle_sets(ang, args.tau)
        cell = feature_grid_mask(fg, 4)
        rsets = feature_grid_labels(sets_full, 4)[cell]
        print(f"\nrender {size}², {int(fg.sum()) / size**2:.0%} foreground, "
              f"{int(cell.sum())} foreground features")
        for name, dt in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
            ex = get_extractor(dev, 4, dt)
            x = img.clone().requires_grad_()

            def vgg_step(ex=ex, x=x, cell=cell):
                f = ex(x)
                f[0][:, cell].square().mean().backward()

            print(f"  VGG fwd+bwd ({name}): {timed(vgg_step, args.reps, dev):.3f} s")
        with torch.no_grad():
            feats = get_extractor(dev, 4)(img)[0][:, cell].T.contiguous()
        _, ref = nnfm_loss(feats, rsets, d, return_indices=True)
        variants = [
            ("fp32 loop chunk 2^24", dict()),
            ("fp32 loop chunk 2^22", dict(chunk=1 << 22)),
            ("fp32 loop chunk 2^26", dict(chunk=1 << 26)),
            ("fp32 batched 2^26", dict(mode="batched", chunk=1 << 26)),
            ("bf16 loop + rerank 8", dict(search_dtype=torch.bfloat16)),
            ("bf16 loop, no rerank", dict(search_dtype=torch.bfloat16, rerank=0)),
            ("fp16 loop + rerank 8", dict(search_dtype=torch.float16)),
            ("bf16 128 axes + rerank 16", dict(search_dtype=torch.bfloat16, dims=128)),
            ("bf16 64 axes + rerank 16", dict(search_dtype=torch.bfloat16, dims=64)),
            ("fp32 128 axes + rerank 16", dict(dims=128)),
        ]
        if size <= 256:  # 36× the work of the directional search
            variants.append(("fp32 undirected (τ=180)", dict(directional=False)))
        for name, kw in variants:
            f = feats.clone().requires_grad_()

            def step(kw=kw, f=f, rsets=rsets):
                loss = nnfm_loss(f, rsets, d, **kw)
                loss.backward()
                return loss

            s = timed(step, args.reps, dev)
            loss, idx = nnfm_loss(feats, rsets, d, return_indices=True, **kw)
            same = (idx == ref).float().mean().item()
            print(f"  NNFM fwd+bwd {name:<26s}: {s:.3f} s  loss {loss.item():.5f}  "
                  f"same NN as fp32 {same:.1%}")
