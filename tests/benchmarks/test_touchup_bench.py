"""benchmarks/touchup.py: a share's row over several seeds is their mean, with the alignments'
spread beside it."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import touchup  # noqa: E402


def test_a_row_over_seeds_is_their_mean_and_the_alignments_spread():
    runs = [{"share": 0.04, "seed": s, "region": 0.21, "seconds": t, "align_touchup": a,
             "full_seconds": 60.0 + s, "align_full": b}
            for s, t, a, b in [(0, 20.0, 24.0, 19.0), (1, 22.0, 20.0, 21.0), (2, 27.0, 22.0, 20.0)]]
    row = touchup.seed_means(runs)
    assert "seed" not in row
    assert row["seconds"] == pytest.approx(23.0) and row["full_seconds"] == pytest.approx(61.0)
    assert row["align_touchup"] == pytest.approx(22.0) and row["align_full"] == pytest.approx(20.0)
    assert row["align_touchup_sd"] == pytest.approx(2.0)  # the sample standard deviation
    assert row["align_full_sd"] == pytest.approx(1.0)
    one = touchup.seed_means(runs[:1])
    assert one["align_touchup"] == 24.0 and one["align_touchup_sd"] == 0.0
