"""`venibot axes` on the simulator, through app.cli.main, with a persisted state file."""

from __future__ import annotations

import json
import os

import pytest

from app.cli import EXIT_ERROR, main


@pytest.fixture(autouse=True)
def state_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("VENIBOT_STATE_DIR", str(tmp_path))
    monkeypatch.delenv("VENIBOT_ALLOW_REAL_AXES", raising=False)
    return tmp_path


def run(capsys, *argv: str) -> tuple[int, dict | None, str]:
    rc = main(["axes", *argv])
    captured = capsys.readouterr()
    out = json.loads(captured.out) if captured.out.strip() else None
    return rc, out, captured.err


def test_move_5_10_6_20_ends_within_10_um_and_says_so(capsys, state_dir):
    rc, out, err = run(capsys, "move", "5=10", "6=20")
    assert rc == 0, err
    assert out["command"] == "move" and out["backend"] == "sim"
    assert out["reached"] is True and out["outcome"] == "succeeded" and out["state"] == "idle"
    assert out["tolerance"] == {"5": 0.01, "6": 0.01}
    assert abs(out["positions"]["5"] - 10.0) <= 0.01 and abs(out["positions"]["6"] - 20.0) <= 0.01
    assert all(abs(e) <= 0.01 for e in out["error_to_target"].values())
    assert out["targets"] == {"5": 10.0, "6": 20.0} and out["plan_duration_s"] > 0
    assert (state_dir / "sim_axes.json").is_file()


def test_home_move_status_behave_like_one_machine(capsys):
    rc, out, _ = run(capsys, "move", "1=30", "4=-15", "--rate", "1000")
    assert rc == 0 and out["reached"]
    rc, out, _ = run(capsys, "status")
    assert rc == 0 and out["positions"]["1"] == pytest.approx(30.0, abs=0.01)
    # axis 4 reads 22.76 counts/deg: -15 deg is -341.33 counts, read as -341
    assert out["positions"]["4"] == pytest.approx(-15.0, abs=0.5 / 22.7555555556)
    rc, out, _ = run(capsys, "home")
    assert rc == 0 and out["outcome"] == "succeeded"
    assert all(abs(p) <= 0.01 for p in out["positions"].values())
    rc, out, _ = run(capsys, "move", "6=5.5", "--velocity-scale", "0.5")
    assert rc == 0 and out["reached"]
    rc, out, _ = run(capsys, "status")
    assert out["positions"]["6"] == pytest.approx(5.5, abs=0.01) and out["positions"]["1"] == pytest.approx(
        0.0, abs=0.01
    )


def test_target_outside_travel_exits_2_naming_the_axis_and_nothing_moves(capsys):
    run(capsys, "move", "6=10")
    rc, out, err = run(capsys, "move", "5=5", "6=99")
    assert rc == EXIT_ERROR and out is None
    assert "axis 6 target 99 mm is outside travel 0–60 mm" in err
    _, status, _ = run(capsys, "status")
    assert status["positions"]["5"] == 0.0 and status["positions"]["6"] == pytest.approx(10.0, abs=0.01)


def test_estop_then_move_is_refused_until_reset(capsys):
    rc, out, _ = run(capsys, "estop")
    assert rc == 0 and out["state"] == "quick_stop"
    rc, _, err = run(capsys, "move", "5=1")
    assert rc == EXIT_ERROR and "quick_stop" in err and "venibot axes reset" in err
    rc, out, _ = run(capsys, "reset")
    assert rc == 0 and out["state"] == "disabled"
    rc, out, _ = run(capsys, "enable", "5", "6")
    assert rc == 0 and out["state"] == "idle" and out["axes"]["5"]["enabled"] and not out["axes"]["1"]["enabled"]
    rc, out, _ = run(capsys, "move", "5=1")
    assert rc == 0 and out["reached"]
    rc, out, _ = run(capsys, "disable")
    assert rc == 0 and out["state"] == "disabled"


def test_fault_during_a_move_exits_2_with_axis_and_cause(capsys, monkeypatch):
    from app.axes.sim import SimFault, SimulatedAxes

    original = SimulatedAxes.follow

    def follow_then_stall(self, trajectory):
        original(self, trajectory)
        self.inject_fault(6, SimFault.STALL, after_s=0.2)

    monkeypatch.setattr(SimulatedAxes, "follow", follow_then_stall)
    rc, out, err = run(capsys, "move", "6=30")
    assert rc == EXIT_ERROR
    assert out["reached"] is False and out["state"] == "fault" and out["outcome"] == "faulted"
    assert "axis 6: following error" in err
    rc, out, _ = run(capsys, "status")
    assert out["state"] == "fault" and out["axes"]["6"]["fault"] == "following error"


def test_corrupt_state_file_is_reported_and_reset_to_home(capsys, state_dir):
    (state_dir / "sim_axes.json").write_text("{ half a file")
    rc, out, _ = run(capsys, "status")
    assert rc == 0 and "was unreadable or corrupt" in out["note"]
    assert all(p == 0.0 for p in out["positions"].values())
    rc, out, _ = run(capsys, "move", "5=2")
    assert rc == 0 and out["reached"] and "note" not in out


def test_canopen_without_real_is_refused_before_any_bus_is_opened(capsys, monkeypatch):
    import app.axes

    def must_not_be_called(*args, **kwargs):
        raise AssertionError("a backend was created")

    monkeypatch.setattr(app.axes, "create_backend", must_not_be_called)
    rc, out, err = run(capsys, "move", "5=10", "--axes", "canopen", "--can-interface", "virtual")
    assert rc == EXIT_ERROR and out is None
    assert "refusing to drive real axes" in err and "--real" in err


def test_canopen_options_reach_the_factory_with_real(capsys, monkeypatch):
    import app.axes

    seen = {}

    def fake(kind, **options):
        seen.update(options, kind=kind)
        raise app.axes.ConfigError("stop here")

    monkeypatch.setattr(app.axes, "create_backend", fake)
    argv = ["status", "--axes", "canopen", "--real", "--can-interface", "virtual", "--can-channel", "vcan7"]
    argv += ["--can-bitrate", "500000", "--canopen-config", "x.toml"]
    rc, _, err = run(capsys, *argv)
    assert rc == EXIT_ERROR and "stop here" in err
    assert seen["kind"] == "canopen" and seen["real"] is True
    assert seen["can_interface"] == "virtual" and seen["can_channel"] == "vcan7" and seen["can_bitrate"] == 500000
    assert seen["canopen_config"] == "x.toml" and seen["config"].control_rate_hz == 250.0


@pytest.mark.parametrize(
    "argv",
    [["move", "5"], ["move", "9=1"], ["move", "5=abc"], ["move", "5=nan"], ["home", "7"], ["bogus"]],
)
def test_malformed_arguments_exit_2(capsys, argv):
    with pytest.raises(SystemExit) as info:
        main(["axes", *argv])
    assert info.value.code == 2


def test_duplicate_axis_is_refused(capsys):
    rc, _, err = run(capsys, "move", "5=1", "5=2")
    assert rc == EXIT_ERROR and "axis 5 is given twice" in err


def test_bad_axes_config_is_reported(capsys, tmp_path):
    bad = tmp_path / "axes.toml"
    bad.write_text("control_rate_hz = -1\n")
    rc, _, err = run(capsys, "status", "--config", str(bad))
    assert rc == EXIT_ERROR and str(bad) in err and "control_rate_hz" in err


def test_python_m_app_axes_move_runs_as_a_process(state_dir):
    import subprocess
    import sys

    env = {**os.environ, "VENIBOT_STATE_DIR": str(state_dir)}
    proc = subprocess.run(
        [sys.executable, "-m", "app", "axes", "move", "5=10", "6=20", "--axes", "sim"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["reached"] is True and out["positions"]["5"] == pytest.approx(10.0, abs=0.01)
