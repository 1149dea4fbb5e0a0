"""``venibot axes emulate`` and ``--emulate``: the real-axes path against emulated CiA 402 drives."""

from __future__ import annotations

import json
import threading
import uuid

import pytest

from app.axes.base import MotionOutcome
from app.axes.canopen.bus import BusSettings
from app.axes.canopen.emulator import DriveBank, occupied_nodes, serve, write_canopen_toml
from app.cli import main
from app.planning import plan_move

pytestmark = pytest.mark.timeout(90)


@pytest.fixture
def toml(tmp_path):
    return write_canopen_toml(tmp_path / "canopen.toml", (5, 6))


def _channel() -> str:
    return f"venibot-emu-{uuid.uuid4().hex[:10]}"


def test_emulate_flag_moves_on_a_private_virtual_bus_without_real(toml, capsys, monkeypatch):
    monkeypatch.delenv("VENIBOT_ALLOW_REAL_AXES", raising=False)
    rc = main(["axes", "move", "5=10", "6=20", "--emulate", "--canopen-config", str(toml)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    report = json.loads(out.out)
    assert report["backend"] == "canopen" and report["reached"] is True
    assert abs(report["positions"]["6"] - 20.0) <= 0.01


def test_emulate_flag_on_another_interface_still_needs_real(toml, capsys, monkeypatch):
    monkeypatch.delenv("VENIBOT_ALLOW_REAL_AXES", raising=False)
    rc = main(["axes", "status", "--emulate", "--can-interface", "socketcan", "--can-channel", "can0",
               "--canopen-config", str(toml)])  # fmt: skip
    assert rc == 2 and "refusing --emulate on socketcan" in capsys.readouterr().err


def test_emulate_refuses_node_ids_that_already_answer(toml, capsys):
    channel = _channel()
    with DriveBank(channel, [5, 6]):
        assert occupied_nodes(BusSettings(interface="virtual", channel=channel), [4, 5, 6]) == [5, 6]
        rc = main(["axes", "emulate", "--can-interface", "virtual", "--can-channel", channel, "--seconds", "1",
                   "--canopen-config", str(toml)])  # fmt: skip
        err = capsys.readouterr().err
    assert rc == 2 and "node ids [5, 6] already answer" in err and "nothing was started" in err


def test_emulate_rejects_axes_without_a_drive(toml, capsys):
    rc = main(["axes", "emulate", "3", "--can-interface", "virtual", "--can-channel", _channel(), "--seconds", "1",
               "--canopen-config", str(toml)])  # fmt: skip
    assert rc == 2 and "axes [3] have no drive" in capsys.readouterr().err


def test_serve_runs_until_stopped_and_reports_what_the_drives_did(toml):
    from app.axes.canopen import CanopenAxes

    channel = _channel()
    settings = BusSettings(interface="virtual", channel=channel)
    stop, ready = threading.Event(), threading.Event()
    result: dict = {}

    def run() -> None:
        report = serve([5, 6], settings, duration_s=30.0, stop=stop, on_ready=lambda bank: ready.set())
        result.update(report.drives)
        result["interrupted"] = report.interrupted

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        assert ready.wait(10.0)
        backend = CanopenAxes(real=True, canopen_config=toml, can_interface="virtual", can_channel=channel)
        try:
            backend.connect()
            backend.enable()
            backend.follow(plan_move(backend.status().positions(), {6: 5.0}, backend.axes_config))
            assert backend.wait(10.0) is MotionOutcome.SUCCEEDED, backend.status().message
        finally:
            backend.close()
    finally:
        stop.set()
        thread.join(10.0)
    assert not thread.is_alive() and result["interrupted"] is False
    assert result[6]["received_rpdo"] > 0 and abs(result[6]["position_counts"] - 5 * 1024) <= 10
    assert result[6]["state"] == "switch_on_disabled"  # the backend disabled it on close
