"""The dtypes of the VGG features and the search (precision.py)."""

import torch

from sb_mitsuba import precision


def test_explicit_precisions_and_auto_follow_the_cpus_flags(monkeypatch):
    assert precision.vgg_dtype("fp32", "cpu") == torch.float32
    assert precision.vgg_dtype("bf16", "cpu") == torch.bfloat16
    assert precision.search_dtype("fp32", "cpu") is None
    for fast, want in ((True, torch.bfloat16), (False, torch.float32)):
        monkeypatch.setattr(precision, "bf16_is_fast", lambda fast=fast: fast)
        assert precision.vgg_dtype("auto", "cpu") == want
        assert precision.search_dtype("auto", "cpu") == (torch.bfloat16 if fast else None)


def test_bf16_is_not_fast_when_torchs_kernels_are_capped_below_avx512(monkeypatch):
    # ATEN_CPU_CAPABILITY=avx2 on an AVX-512 BF16 CPU: the flags say bf16, the kernels cannot.
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True)
    for capability, fast in (("AVX2", False), ("DEFAULT", False), ("AVX512", True)):
        monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda c=capability: c)
        assert precision.bf16_is_fast() is fast
