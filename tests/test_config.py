import math

import pytest

from app.config import load_axes_config
from app.errors import ConfigError


def test_shipped_axes_config_loads():
    cfg = load_axes_config()
    assert sorted(cfg.axes) == [1, 2, 3, 4, 5, 6]
    assert cfg[4].unit == "deg" and cfg[6].unit == "mm"
    assert cfg.by_joint("axis6_needle").axis == 6
    assert cfg[6].to_si(10.0) == pytest.approx(0.01)
    assert cfg[4].to_si(180.0) == pytest.approx(math.pi)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("[axes.1\n", "malformed TOML"),
        ("control_rate_hz = -1\n", "control_rate_hz"),
        ("x = 1\n", r"missing \[axes\.N\]"),
    ],
)
def test_malformed_axes_config_names_the_file(tmp_path, text, fragment):
    path = tmp_path / "axes.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=fragment) as info:
        load_axes_config(path)
    assert info.value.path == str(path)


def _shipped_text():
    from app.paths import resource

    return resource("axes.toml").read_text()


@pytest.mark.parametrize(
    ("old", "new", "fragment"),
    [
        ("max_position = 60.0", "max_position = nan", "axis 6: max_position must be finite"),
        (
            "max_velocity = 20.0\nmax_acceleration = 100.0\nmax_jerk = 1000.0\nmax_effort = 80.0\nencoder_counts_per_unit = 1024.0",
            "max_velocity = 0.0\nmax_acceleration = 100.0\nmax_jerk = 1000.0\nmax_effort = 80.0\nencoder_counts_per_unit = 1024.0",
            "axis 6: max_velocity must be a positive",
        ),
        ('joint = "axis6_needle"', "joint = 6", "axis 6: joint must be a str"),
        ("[axes.6]", "[axes.7]", "axis 7 is not one of"),
    ],
)
def test_bad_axis_values_are_rejected_with_axis_and_key(tmp_path, old, new, fragment):
    text = _shipped_text()
    assert old in text
    path = tmp_path / "axes.toml"
    path.write_text(text.replace(old, new))
    with pytest.raises(ConfigError, match=fragment):
        load_axes_config(path)
