"""The stylebrush objective's orientation term (objectives.py, ``orient_weight``): it
adds exactly ``orient_weight`` × the wu2019 direction loss of the same render, only to
stylebrush, and its gradient turns stripes towards the guide."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from sb_mitsuba.scene.synthetic import sine_stripes

SCENES = Path(__file__).resolve().parents[2] / "scenes"


@pytest.fixture(scope="module")
def prepared(spot, tmp_path_factory):
    from sb_mitsuba.config import make_config
    from sb_mitsuba.optim.precompute import prepare
    from sb_mitsuba.scene.imageio import load_image
    from sb_mitsuba.style.style import Style

    cfg = make_config("tiny", scales=1)
    style = Style(load_image(SCENES / "styles" / "starry_night.jpg"), None, "starry_night")
    scales, _, _ = prepare(spot, [style], cfg, cache_dir=tmp_path_factory.mktemp("cache"))
    data = scales[0]
    m = data.fragments.masks() & (data.sets >= 0)
    return cfg, data, int(m.flatten(1).sum(1).argmax())


def _stripes(theta: float, size: int) -> torch.Tensor:
    return torch.from_numpy(sine_stripes(size, theta))


def test_the_orientation_term_is_the_direction_loss_times_its_weight(prepared):
    from sb_mitsuba.flow.etf import set_angles
    from sb_mitsuba.optim.objectives import direction_term, objective_for

    cfg, data, view = prepared
    r = data.fragments.resolution
    img = _stripes(0.3, r)
    base, t0 = objective_for(cfg.replace(orient_weight=0.0), data)(img, view)
    loss, t1 = objective_for(cfg.replace(orient_weight=0.5), data)(img, view)
    assert "orient" not in t0
    want = direction_term(img, data.fragments.mask(view), data.sets[view].long(),
                          set_angles(cfg.tau), float(cfg.feature_downsample))
    assert 0.05 < float(want) < 2
    assert t1["orient"] == pytest.approx(float(want), rel=1e-6)
    assert float(loss) == pytest.approx(float(base) + 0.5 * float(want), rel=1e-5)
    nnfm = cfg.replace(method="nnfm", orient_weight=0.5)
    _, tn = objective_for(nnfm, data)(img, view)
    assert "orient" not in tn  # undirected nnfm has no guide to follow


def test_the_orientation_terms_gradient_turns_stripes_towards_the_guide(prepared):
    """A constant guide (one angle set on the whole mesh): stripes 30° off it, stepped down the
    orientation term's gradient alone, turn towards it, as an independent estimate (the
    structure tensor of ``texture_metrics``, the image's own) measures."""
    from sb_mitsuba.evaluate.texture_metrics import alignment_report
    from sb_mitsuba.flow.etf import set_angles
    from sb_mitsuba.optim.objectives import direction_term

    cfg, data, view = prepared
    r = data.fragments.resolution
    k = 6
    mask = data.fragments.mask(view)
    sets = torch.where(mask, k, -1).long()
    centres = set_angles(cfg.tau)
    theta = float(centres[k])
    img = _stripes(theta + math.radians(30), r).clone().requires_grad_(True)
    with torch.no_grad():
        before = float(direction_term(img, mask, sets, centres, 4.0))
    opt = torch.optim.Adam([img], lr=0.02)
    for _ in range(40):
        loss = direction_term(img, mask, sets, centres, 4.0)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(direction_term(img, mask, sets, centres, 4.0))
    assert before > 0.4  # 1 − cos 60° = 0.5 for a perfect 30° offset
    assert after < 0.5 * before
    m = mask.numpy()
    start = alignment_report(_stripes(theta + math.radians(30), r).numpy(), m, theta, 4.0)
    end = alignment_report(img.detach().clamp(0, 1).numpy(), m, theta, 4.0)
    assert start["error_deg"] == pytest.approx(30, abs=3)
    assert end["error_deg"] < 15

