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
