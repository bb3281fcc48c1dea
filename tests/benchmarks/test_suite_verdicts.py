"""The comparison suite's statistics and computed verdicts (benchmarks/suite.py), on
hand-made numbers: means and spreads, winners and margins, "not significant" where the
seed spreads overlap; and the trade-off plot."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import suite  # noqa: E402


def row(method, seed, scene="spot", style="wave", **metrics):
    return {"name": f"{scene}-{style}-{method}-s{seed}", "scene": scene, "style": style,
            "method": method, "seed": seed, "rc": 0, "seconds": 1.0, "peak_mib": 1.0,
            "metrics": {"heldout": metrics}}


@pytest.fixture()
def rows():
    # spot × wave: alignment stylebrush 10, 12, 14 (mean 12, sd 2) vs nnfm 30, 31, 32 (31, 1):
    # a clear win by 19. SWD: stylebrush 1.0, 1.2, 1.4 (1.2, 0.2) vs nnfm 1.15, 1.25, 1.35
    # (1.25, 0.1): stylebrush ahead by 0.05, inside the spreads.
    r = []
    for s, (a, b, w, x) in enumerate(zip((10, 12, 14), (30, 31, 32), (1.0, 1.2, 1.4),
                                         (1.15, 1.25, 1.35), strict=True)):
        r.append(row("stylebrush", s, align_dt_mean_deg=a, swd_relu4_1=w, content=0.3))
        r.append(row("nnfm", s, align_dt_mean_deg=b, swd_relu4_1=x, content=0.2))
    # bob × wave: nnfm wins alignment (20 ± 1 against 25 ± 1: outside the spread)
    for s, (a, b) in enumerate(zip((24, 25, 26), (19, 20, 21), strict=True)):
        r.append(row("stylebrush", s, "bob", align_dt_mean_deg=a, swd_relu4_1=2.0))
        r.append(row("nnfm", s, "bob", align_dt_mean_deg=b, swd_relu4_1=2.0 + s * 0.1))
    r.append({**row("gram", 0), "rc": 1, "metrics": {}})  # a failed run is left out
    return r


def test_the_close_up_groups_reach_the_tables():
    """The 4× close-ups' and the texel 1:1 group's SWD against the magnified painting live in
    run.json's metrics["groups"]: aggregate sees them under their prefixes, other groups'
    not at all."""
    r = [row("stylebrush", s, align_dt_mean_deg=10.0) for s in range(2)]
    for x, v in zip(r, (200.0, 240.0), strict=True):
        x["metrics"]["groups"] = [
            {"name": "close-up 4x", "metrics": {"swd_relu4_1_mag": v}},
            {"name": "texel 1:1", "metrics": {"swd_relu4_1_mag": v + 100}},
            {"name": "far", "metrics": {"swd_relu4_1_mag": 1.0, "swd_relu4_1": 5.0}}]
    st = suite.aggregate(r)[("spot", "wave")]["stylebrush"]
    assert st["closeup4_swd_relu4_1_mag"][0] == pytest.approx(220.0)
    assert st["texel_swd_relu4_1_mag"][0] == pytest.approx(320.0)
    assert "swd_relu4_1" not in st  # a group's metric is not the held-out pool's


def test_aggregate_means_and_sample_spreads(rows):
    st = suite.aggregate(rows)
    assert set(st) == {("spot", "wave"), ("bob", "wave")}
    assert set(st[("spot", "wave")]) == {"stylebrush", "nnfm"}
    m, sd, n = st[("spot", "wave")]["stylebrush"]["align_dt_mean_deg"]
    assert (m, n) == (12.0, 3) and sd == pytest.approx(2.0)
    m, sd, n = st[("spot", "wave")]["nnfm"]["swd_relu4_1"]
    assert m == pytest.approx(1.25) and sd == pytest.approx(0.1)
    assert "nnfm" not in st[("spot", "wave")]["stylebrush"]  # absent metrics stay absent


def test_the_texture_metrics_reach_the_tables():
    """The texel-noise and structure ratios live in run.json's metrics["texture"], not with
    the held-out views' metrics: aggregate must still see them (they were silently dropped)."""
    r = [row("stylebrush", s, align_dt_mean_deg=10.0) for s in range(2)]
    for x, (nr, sr) in zip(r, ((1.1, 0.9), (1.3, 0.7)), strict=True):
        x["metrics"]["texture"] = {"noise_ratio": nr, "structure_ratio": sr, "noise": 0.01}
    st = suite.aggregate(r)[("spot", "wave")]["stylebrush"]
    assert st["noise_ratio"][0] == pytest.approx(1.2) and st["noise_ratio"][2] == 2
    assert st["structure_ratio"][0] == pytest.approx(0.8)
    assert {k for k, *_ in suite.METRICS} >= {"noise_ratio", "structure_ratio"}


def test_verdicts_name_winner_margin_and_significance(rows):
    lines = suite.verdict_lines(suite.aggregate(rows))
    align = next(x for x in lines if x.startswith("* **align, DT guide"))
    # spot: stylebrush wins by 31 − 12 = 19.0, outside the spread (2 + 1 < 19)
    assert "spot × wave: **stylebrush** 12.0 ± 2.0, ahead of nnfm (31.0 ± 1.0) by 19.0." in align
    # bob: nnfm wins by 5.0, outside the spread (1 + 1 < 5)
    assert "bob × wave: **nnfm** 20.0 ± 1.0, ahead of stylebrush (25.0 ± 1.0) by 5.0;" in align
    assert "not significant" not in align
    swd = next(x for x in lines if x.startswith("* **SWD relu4_1"))
    # spot: stylebrush 1.2 ± 0.2 vs nnfm 1.25 ± 0.1: margin 0.05 < 0.3: not significant
    assert ("spot × wave: **stylebrush** 1.200 ± 0.200, ahead of nnfm (1.250 ± 0.100) by "
            "0.050 — not significant (spreads overlap)") in swd
    assert "optimized by: none" in swd
    # No verdict for metrics without a better direction (content).
    assert not any("content" in x for x in lines)
    summary = [x for x in lines if x.startswith("* stylebrush vs nnfm on align, DT guide")]
    assert summary == ["* stylebrush vs nnfm on align, DT guide °: better in 1 of 2 (scene, "
                       "style) pairs, by a margin outside the seed spread in 1."]


def test_one_seed_is_never_significant():
    rows = [row("stylebrush", 0, align_dt_mean_deg=5.0), row("nnfm", 0, align_dt_mean_deg=40.0)]
    lines = suite.verdict_lines(suite.aggregate(rows))
    assert "(1 seed)" in lines[0] and "not significant" in lines[0]
    assert lines[-1].endswith("in 0.")


def test_tradeoff_plot_draws_every_seed(rows, tmp_path):
    from PIL import Image

    p = tmp_path / "t.png"
    assert suite.tradeoff_plot(rows, p)
    img = np.asarray(Image.open(p).convert("RGB"))
    assert img.shape[0] > 300 and img.shape[1] > 800  # two panels side by side
    red = (img[..., 0] > 200) & (img[..., 1] < 80) & (img[..., 2] < 80)  # stylebrush points
    blue = (img[..., 2] > 150) & (img[..., 0] < 80)
    assert red.sum() > 50 and blue.sum() > 50
    assert not suite.tradeoff_plot([{**rows[-1]}], tmp_path / "none.png")
    assert not (tmp_path / "none.png").exists()
