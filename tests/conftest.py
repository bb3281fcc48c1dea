"""Shared fixtures. Tests run on the CPU ``llvm_ad_rgb`` variant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"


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
