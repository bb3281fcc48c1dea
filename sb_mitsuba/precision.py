"""Numeric precision of the two heavy kernels: the VGG features and the nearest-neighbour
search. bfloat16 where the hardware multiplies it natively (CPUs with AMX/AVX512-BF16, CUDA
GPUs of compute capability ≥ 8), float32 elsewhere; docs/PERFORMANCE.md measures speed and
the effect on the chosen neighbours and the result.

Owns the choice of dtypes from the config's precision fields; it must not compute features or
losses.
"""

from __future__ import annotations

import torch


def bf16_is_fast() -> bool:
    """Whether this CPU has native bfloat16 matrix units (AMX tiles or AVX512-BF16), as torch
    reports them; CPUs without emulate bf16 and are slower than float32 with it. A flag, not a
    timing, so the choice (and with it the result) does not depend on the machine's load.

    False too when torch's kernels are capped below AVX-512 (``ATEN_CPU_CAPABILITY=avx2``, as
    benchmarks do to time the AVX2 path on an AVX-512 CPU): oneDNN then emulates bf16."""
    if torch.backends.cpu.get_cpu_capability() != "AVX512":
        return False
    cpu = torch.cpu
    probes = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(cpu, p, lambda: False)()) for p in probes)


def search_dtype(precision: str, device: torch.device | str) -> torch.dtype | None:
    """Dtype of the nearest-neighbour search: ``auto`` = bfloat16 on CPU, float16 on CUDA.

    Low-precision search keeps 8 candidates per feature and re-scores them in float32
    (loss.nnfm_loss ``rerank``): on real VGG features it picks the same neighbours as a float32
    search (tests/test_loss.py, benchmarks/bench_loss.py) at about half the cost on CPU.
    """
    if precision == "auto":
        if torch.device(device).type == "cuda":
            return torch.float16
        return torch.bfloat16 if bf16_is_fast() else None
    return {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}[precision]


def vgg_dtype(precision: str, device: torch.device | str) -> torch.dtype:
    """Compute dtype of the VGG backbone: ``auto`` = bfloat16 where it is native (CPU:
    :func:`bf16_is_fast`; CUDA: compute capability ≥ 8), else float32."""
    if precision == "auto":
        dev = torch.device(device)
        if dev.type == "cuda":
            fast = torch.cuda.is_bf16_supported()
        else:
            fast = dev.type == "cpu" and bf16_is_fast()
        return torch.bfloat16 if fast else torch.float32
    return {"fp32": torch.float32, "bf16": torch.bfloat16}[precision]
