import pytest

from sb_mitsuba.config import PRESETS, Config, make_config
from sb_mitsuba.errors import InputError


def test_defaults_are_the_papers():
    c = Config()
    assert (c.tau, c.style_etf_radius, c.style_etf_iterations) == (5.0, 10, 10)
    assert (c.contour_etf_radius, c.contour_etf_iterations, c.feature_downsample) == (5, 5, 4)
    assert (c.scales, c.beta, c.tv_weight) == (2, 0.25, 2e-5)
    assert (c.n_views, c.texture_size, c.n_sets) == (250, 2048, 36)
    assert c.supersample == 1  # one fragment per pixel, the paper's
    # departures, each documented (docs/DESIGN.md): the automatic step blur; tiny pins none
    assert (c.step_sigma, c.grad_sigma, make_config("tiny").step_sigma) == (-1, 0, 0)
    # 150 of the paper's 1000 steps at 4× its rate 0.01 (the golden hashes' tiny keeps 0.01)
    assert (c.lr, c.iterations, make_config("tiny").lr) == (0.04, 150, 0.01)
    # every other rotation of the style (the paper: every one; tiny keeps every one)
    assert (c.style_rotation_step, make_config("tiny").style_rotation_step) == (2, 1)


@pytest.mark.parametrize("kw", [{"tau": 7}, {"iterations": -1}, {"lr": 0}, {"beta": 2},
                                {"method": "magic"}, {"n_views": 0}, {"supersample": 0},
                                {"supersample": 9}, {"grad_sigma": -1},
                                {"step_sigma": -0.5}, {"scale_jitter": -0.1},
                                {"scale_jitter": 0.9}, {"touchup_crop": 32}, {"view_crop": 32},
                                {"supersample": 2, "renderer": "mitsuba"}])
def test_out_of_range_is_refused_with_the_field_name(kw):
    with pytest.raises(InputError, match=next(iter(kw))):
        make_config("paper", **kw)


def test_presets_validate_and_toml_roundtrip(tmp_path):
    for name in PRESETS:
        make_config(name)
    c = make_config("preview", seed=3)
    p = tmp_path / "c.toml"
    p.write_text(c.to_toml())
    assert make_config("paper", **Config.from_toml(p)) == c
    p.write_text("nonsense = 1\n")
    with pytest.raises(InputError, match="unknown keys"):
        Config.from_toml(p)


def test_toml_escapes_quotes_and_backslashes(tmp_path):
    """A string with a quote and a backslash (a Windows path, say) survives to_toml → tomllib."""
    import tomllib

    tricky = 'C:\\styles\\"night".jpg'
    c = Config(method=tricky)  # not validated: any string field, e.g. a future path option
    back = tomllib.loads(c.to_toml())
    assert back["method"] == tricky
    assert back == c.to_dict()
