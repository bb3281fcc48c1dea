"""Shared fixtures. Tests run on the CPU ``llvm_ad_rgb`` variant."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"

# Tests never write into the user's cache folder: runs without --cache (and the subprocesses
# tests start) use the checkout's own .cache/sb_mitsuba unless SB_MITSUBA_CACHE says otherwise.
os.environ.setdefault("SB_MITSUBA_CACHE", str(ROOT / ".cache" / "sb_mitsuba"))


@pytest.fixture(scope="session")
def variant() -> str:
    from sb_mitsuba.variant import choose_variant

    return choose_variant("llvm_ad_rgb")


@pytest.fixture(scope="session")
def spot(variant):
    from sb_mitsuba.scene import load_scene

    return load_scene(SCENES / "spot" / "spot.xml")


@pytest.fixture()
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
