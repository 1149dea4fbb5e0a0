"""canopen.toml loading, its consistency with axes.toml / the URDF, and bus settings."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from app.axes.canopen.bus import BusSettings, open_bus, resolve_bus_config
from app.axes.canopen.config import MotionMode, PdoUse, load_canopen_config
from app.config import load_axes_config
from app.errors import AxisConnectionError, ConfigError

AXES = load_axes_config()


def write(tmp_path, text):
    p = tmp_path / "canopen.toml"
    p.write_text(text)
    return p


def test_shipped_config_is_consistent_with_axes_toml():
    cfg = load_canopen_config()
    assert sorted(cfg.drives) == [1, 2, 3, 4, 5, 6]
    assert cfg.mode is MotionMode.CSP and cfg.pdo is PdoUse.AUTO
    assert cfg.control_rate_hz == AXES.control_rate_hz
    for axis, drive in cfg.drives.items():
        lim = AXES[axis]
        # Limits are inherited, never duplicated: the same object as axes.toml's.
        assert drive.limits == lim
        assert lim.min_position <= drive.min_position < drive.max_position <= lim.max_position
        # Same encoder as the twin's encoder model.
        assert drive.counts_per_unit == pytest.approx(lim.encoder_counts_per_unit)
        assert drive.homing_speed <= lim.max_velocity
        assert drive.node_id == axis
    assert sorted(cfg.homing_order) == [1, 2, 3, 4, 5, 6]


def test_urdf_limits_match_the_axes_the_drives_use():
    # The URDF is generated from axes.toml; the drives read axes.toml: same numbers.
    from xml.etree import ElementTree

    from app.paths import ROBOT_MODEL

    urdf = ElementTree.parse(ROBOT_MODEL / "venibot.urdf").getroot()
    joints = {j.get("name"): j for j in urdf.iter("joint")}
    for drive in load_canopen_config().drives.values():
        joint = joints[drive.limits.joint].find("limit")
        lo, hi = float(joint.get("lower")), float(joint.get("upper"))
        assert drive.limits.to_si(drive.min_position) >= lo - 1e-9
        assert drive.limits.to_si(drive.max_position) <= hi + 1e-9


@given(
    axis=st.sampled_from([1, 4, 6]),
    frac=st.floats(0.0, 1.0, allow_nan=False),
    direction=st.sampled_from([1, -1]),
)
def test_units_to_counts_round_trip(axis, frac, direction):
    from dataclasses import replace

    drive = replace(load_canopen_config().drives[axis], direction=direction)
    x = drive.min_position + frac * (drive.max_position - drive.min_position)
    counts = drive.to_counts(x)
    assert counts * direction * x >= 0  # direction flips the sign of the counts
    assert abs(drive.from_counts(counts) - x) <= 0.5 / drive.counts_per_unit + 1e-12


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("mode = 'csp'\n[drives.5\n", "malformed TOML"),
        ("[drives.5]\nnode_id = 5\nmax_velocity = 100.0\n", r"max_velocity.*come from .*axes.toml"),
        ("[drives.5]\nnode_id = 5\nspeed = 1\n", "unknown keys"),
        ("[drives.5]\ncounts_per_unit = 1.0\n", "missing key 'node_id'"),
        ("[drives.5]\nnode_id = 200\n", "node_id must be 1–127"),
        ("[drives.5]\nnode_id = 5\n[drives.6]\nnode_id = 5\n", "node ids must be unique"),
        ("[drives.5]\nnode_id = 5\nmax_position = 80.0\n", "must lie within the travel 0.0–50.0"),
        ("[drives.5]\nnode_id = 5\ndirection = 2\n", "direction must be 1 or -1"),
        ("[drives.5]\nnode_id = 5\ncounts_per_unit = -3.0\n", "counts_per_unit must be a positive"),
        ("[drives.5]\nnode_id = 5\nhoming_speed = 500.0\n", "exceeds max_velocity"),
        ("[drives.5]\nnode_id = '5'\n", "must be a number"),
        ("[drives.9]\nnode_id = 9\n", "drive 9 has no axis"),
        ("mode = 'fast'\n[drives.5]\nnode_id = 5\n", "mode must be one of"),
        ("homing_order = [5, 6]\n[drives.5]\nnode_id = 5\n", "homing_order"),
        ("heartbeat_period_ms = 100\nheartbeat_timeout_ms = 50\n[drives.5]\nnode_id = 5\n", "must exceed"),
        ("sdo_timeout_s = 0\n[drives.5]\nnode_id = 5\n", "sdo_timeout_s must be a positive"),
        ("colour = 'red'\n[drives.5]\nnode_id = 5\n", "unknown keys"),
        ("mode = 'csp'\n", "missing \\[drives.N\\]"),
    ],
)
def test_bad_config_is_a_config_error_naming_file_and_key(tmp_path, text, match):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=match) as info:
        load_canopen_config(path, AXES)
    assert info.value.path == str(path)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_canopen_config(tmp_path / "nope.toml", AXES)


# -- bus settings -------------------------------------------------------------------------
@pytest.fixture
def clean_can_env(monkeypatch, tmp_path):
    """No python-can configuration from the machine running the tests."""
    import can

    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can, "rc", {})
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(tmp_path / "none.conf")], raising=False)
    return monkeypatch


def test_environment_configures_the_bus(clean_can_env):
    clean_can_env.setenv("CAN_INTERFACE", "virtual")
    clean_can_env.setenv("CAN_CHANNEL", "env-channel")
    clean_can_env.setenv("CAN_CONFIG", '{"receive_own_messages": true}')
    cfg = resolve_bus_config(BusSettings())
    assert cfg["interface"] == "virtual" and cfg["channel"] == "env-channel"
    assert cfg["receive_own_messages"] is True
    bus = open_bus(BusSettings())
    try:
        assert bus.channel_info.endswith("env-channel") or "env-channel" in str(bus.channel_info)
    finally:
        bus.shutdown()


def test_command_line_overrides_only_what_it_gives(clean_can_env):
    clean_can_env.setenv("CAN_INTERFACE", "socketcan")
    clean_can_env.setenv("CAN_CHANNEL", "can7")
    clean_can_env.setenv("CAN_BITRATE", "500000")
    cfg = resolve_bus_config(BusSettings(interface="virtual"))
    assert cfg["interface"] == "virtual" and cfg["channel"] == "can7" and cfg["bitrate"] == 500000
    assert BusSettings(channel="x").overrides() == {"channel": "x"}


def test_python_can_config_file(clean_can_env, tmp_path):
    conf = tmp_path / "can.ini"
    conf.write_text("[default]\ninterface = virtual\nchannel = from-file\nbitrate = 250000\n")
    cfg = resolve_bus_config(BusSettings(config_path=str(conf)))
    assert cfg["interface"] == "virtual" and cfg["channel"] == "from-file" and cfg["bitrate"] == 250000


def test_no_interface_anywhere_is_a_connection_error(clean_can_env):
    with pytest.raises(AxisConnectionError, match="no CAN interface configured: give --can-interface"):
        open_bus(BusSettings())


def test_unknown_interface_is_a_connection_error(clean_can_env):
    with pytest.raises(AxisConnectionError, match="cannot configure the CAN bus"):
        open_bus(BusSettings(interface="no-such-adapter"))


def test_bad_bitrate_and_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="bit rate"):
        BusSettings(bitrate=5)
    with pytest.raises(ConfigError, match="python-can config file not found"):
        BusSettings(config_path=str(tmp_path / "missing.ini"))
