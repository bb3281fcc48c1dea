"""benchmarks/eval_as.py: a run's copy takes another preset's views and painting references,
every other field its own."""

from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path

import pytest
import tomllib

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import eval_as  # noqa: E402

from sb_mitsuba.config import make_config  # noqa: E402


def test_a_detail_run_as_preview_keeps_all_but_the_reference_fields():
    detail = asdict(make_config("detail", seed=3))
    info, new = eval_as.as_preset({"config": dict(detail), "status": "done"},
                                  asdict(make_config("preview")))
    got = tomllib.loads(new)
    assert (got["render_size"], got["style_size"], got["style_upscale"]) == (256, 384, False)
    assert (info["config"]["render_size"], info["config"]["style_size"],
            info["config"]["style_upscale"]) == (256, 384, False)
    for k in ("seed", "step_sigma", "orient_block", "iterations"):
        assert got[k] == detail[k] and info["config"][k] == detail[k]
    assert info["status"] == "done"
    assert detail["render_size"] == 608  # the input itself is not changed


def test_another_painting_replaces_the_style_of_a_one_style_run_only():
    info = {"invocation": {"style": ["a_512.png"], "cache": "c"}, "styles": ["a_512.png"]}
    got = eval_as.with_painting(info, "/p/a_2048.png")
    assert got["invocation"] == {"style": ["/p/a_2048.png"], "cache": "c"}
    assert got["styles"] == ["/p/a_2048.png"]
    assert info["invocation"]["style"] == ["a_512.png"]  # the input itself is not changed
    with pytest.raises(SystemExit):
        eval_as.with_painting({"invocation": {"style": ["a.png", "b.png"]}}, "/p/c.png")
