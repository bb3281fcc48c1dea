"""How close is the VGG loss to what the CPU can do? (docs/PERFORMANCE.md "What the hardware
allows")

    .venv/bin/python benchmarks/vgg_flops.py [--sizes 256 540] [--reps 4] [--dtype fp32|bf16]

Times the seven VGG layers the method uses (``features.VGGBackbone`` in fp32 or bf16,
channels-last, torch's threads) on a random image of each size, forward alone and forward +
hypercolumns + backward to the image (what a step runs), best of ``--reps``; prints seconds
and GFLOP/s, counting 2 · 9 · C_in · C_out · H · W per 3×3 convolution (the backward to the
input as much again). ``ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2`` times the AVX2 path
on an AVX-512 CPU.
"""

from __future__ import annotations

import argparse
import time

import torch

from sb_mitsuba.style.features import get_backbone, hypercolumns

#: (C_in, C_out, stride) of the seven convolutions.
LAYERS = ((3, 64, 1), (64, 64, 1), (64, 128, 2), (128, 128, 2), (128, 256, 4), (256, 256, 4),
          (256, 256, 4))


def gflop(n: int) -> float:
    """Forward GFLOP of the seven layers on an n × n image."""
    return sum(2 * 9 * ci * co * (n // s) ** 2 for ci, co, s in LAYERS) / 1e9


def best(fn, reps: int) -> float:
    fn()  # warm-up: oneDNN picks and caches its kernels
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[256, 540])
    p.add_argument("--reps", type=int, default=4)
    p.add_argument("--dtype", choices=("fp32", "bf16"), default="fp32",
                   help="the backbone's compute dtype (vgg_precision)")
    args = p.parse_args()
    bb = get_backbone("cpu", {"fp32": torch.float32, "bf16": torch.bfloat16}[args.dtype])
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.dtype}, "
          f"CPU capability {torch.backends.cpu.get_cpu_capability()}")
    print("| size | GFLOP forward | forward s | GFLOP/s | forward + backward s | GFLOP/s |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: |")
    for n in args.sizes:
        img = torch.rand(1, 3, n, n)

        def fwd(img=img):
            with torch.inference_mode():
                bb.forward_layers(img)

        def fwd_bwd(img=img, n=n):
            x = img.clone().requires_grad_(True)
            hypercolumns(bb.forward_layers(x), (n // 4, n // 4)).sum().backward()

        tf, tb = best(fwd, args.reps), best(fwd_bwd, args.reps)
        g = gflop(n)
        print(f"| {n} | {g:.1f} | {tf:.3f} | {g / tf:.0f} | {tb:.3f} | {2 * g / tb:.0f} |")


if __name__ == "__main__":
    main()
