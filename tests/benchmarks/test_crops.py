"""benchmarks/lib/crops.py: the same box of several images side by side."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
from lib.crops import crops  # noqa: E402


def test_crops_resize_to_the_first_image_or_cut_each_in_its_own_pixels():
    yy, xx = np.mgrid[0:8, 0:8].astype(np.float32)
    a = np.repeat((xx / 8)[..., None], 3, 2)           # 8 x 8
    b = np.repeat((yy[:4, :6] / 4)[..., None], 3, 2)   # 4 x 6: another size
    box = (1, 1, 3, 3)
    same = crops([a, b], box)
    assert same.shape == (2, 2 + 4 + 2, 3)
    assert np.array_equal(same[:, :2], a[1:3, 1:3])
    assert not np.array_equal(same[:, 6:], b[1:3, 1:3])  # b was resized to 8 x 8 first
    own = crops([a, b], box, own_pixels=True)
    assert np.array_equal(own[:, 6:], b[1:3, 1:3])
    assert np.all(own[:, 2:6] == 1.0)                   # the white gap
    with pytest.raises(SystemExit, match="not inside"):
        crops([a, b], (1, 1, 7, 7), own_pixels=True)  # fits a, not b
