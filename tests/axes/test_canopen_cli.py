"""``venibot axes ... --axes canopen --real`` against emulated drives in this process."""

from __future__ import annotations

import json
import time
import uuid

import pytest

from app.axes.canopen.emulator import DriveBank, write_canopen_toml
from app.cli import main

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def drives(tmp_path):
    channel = f"venibot-cli-{uuid.uuid4().hex[:10]}"
    toml = write_canopen_toml(tmp_path / "canopen.toml", (5, 6))
    bank = DriveBank(channel, [5, 6]).start()
    yield bank, ["--axes", "canopen", "--can-interface", "virtual", "--can-channel", channel, "--canopen-config",
                 str(toml)]  # fmt: skip
    bank.close()


def test_cli_move_on_emulated_drives(drives, capsys):
    bank, opts = drives
    rc = main(["axes", "move", "5=10", "6=20", *opts, "--real"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    report = json.loads(out.out)
    assert report["backend"] == "canopen" and report["reached"] is True
    assert abs(report["positions"]["5"] - 10.0) <= 0.01 and abs(report["positions"]["6"] - 20.0) <= 0.01
    # The CLI closes the backend: drives are left disabled, at the target.
    assert bank[6].state.value == "switch_on_disabled"
    assert abs(bank[6].position - 20.0 * 1024) <= 10


def test_cli_status_home_enable_disable_reset(drives, capsys):
    bank, opts = drives
    for verb in ("status", "home", "enable", "disable", "reset"):
        rc = main(["axes", verb, *opts, "--real"])
        out = capsys.readouterr()
        assert rc == 0, f"{verb}: {out.err}"
        assert json.loads(out.out)["command"] == verb


def test_cli_refuses_canopen_without_real(drives, capsys, monkeypatch):
    monkeypatch.delenv("VENIBOT_ALLOW_REAL_AXES", raising=False)
    bank, opts = drives
    rc = main(["axes", "move", "5=2", *opts])
    assert rc == 2 and "--real" in capsys.readouterr().err
    assert all(d.received_rpdo == 0 for d in bank.drives.values())


def test_cli_fault_exits_2_naming_axis_and_cause(drives, capsys):
    bank, opts = drives
    bank[6].stalled = True
    rc = main(["axes", "move", "5=2", "6=3", *opts, "--real"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "axis 6" in err and "following error" in err


def test_cli_wrong_node_id_exits_2(drives, capsys, tmp_path):
    bank, opts = drives
    bad = write_canopen_toml(tmp_path / "bad.toml", (5, 6), node_ids={6: 26})
    opts = [*opts[:-1], str(bad)]
    rc = main(["axes", "status", *opts, "--real"])
    err = capsys.readouterr().err
    assert rc == 2 and "axis 6 (node 26)" in err and "no answer" in err


def test_cli_estop_goes_out_even_when_connect_fails(drives, capsys, tmp_path):
    bank, opts = drives
    from app.axes.canopen import CanopenAxes

    holder = CanopenAxes(real=True, canopen_config=opts[-1], can_interface="virtual", can_channel=opts[5])
    holder.connect()
    holder.enable()
    holder._teardown()  # leave the drives enabled, as a crashed session would
    bad = write_canopen_toml(tmp_path / "bad.toml", (5, 6), node_ids={6: 26})
    # Node 26 does not answer, so connect fails; the E-stop still reaches node 5 (and 26).
    rc = main(["axes", "estop", *opts[:-1], str(bad), "--real"])
    assert rc == 2 and "node 26" in capsys.readouterr().err
    deadline = time.monotonic() + 1.0
    while bank[5].state.value != "quick_stop_active" and time.monotonic() < deadline:
        time.sleep(0.01)
    assert bank[5].state.value == "quick_stop_active"
