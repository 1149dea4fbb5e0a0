"""The real backend against drives in another process, over python-can's ``udp_multicast`` bus.

Every other CANopen test shares one process and the ``virtual`` interface. Here the drives are
``venibot axes emulate`` in a child process, as a lab would run another drive implementation,
so nothing is shared but the bus.
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys

import pytest

from app.axes.base import MotionOutcome
from app.axes.canopen import CanopenAxes
from app.axes.canopen.emulator import write_canopen_toml
from app.planning import plan_move

pytestmark = pytest.mark.timeout(90)

can = pytest.importorskip("can")
pytest.importorskip("msgpack", reason="python-can's udp_multicast interface needs msgpack")


def _bus_config(tmp_path) -> str:
    """A python-can config file for a multicast group and port of our own.

    On Linux a multicast socket hears every group joined on its port, so the port, not the
    group, keeps parallel runs apart. Skips where loopback multicast does not work here (a
    precondition of this host, not of the code under test).
    """
    group = f"239.{random.randrange(64, 250)}.{random.randrange(1, 250)}.{random.randrange(1, 250)}"
    path = tmp_path / "can.ini"
    path.write_text(
        f"[default]\ninterface = udp_multicast\nchannel = {group}\nport = {random.randrange(43200, 60000)}\n"
    )
    cfg = can.util.load_config(path=str(path))
    try:
        tx, rx = can.Bus(ignore_config=True, **cfg), can.Bus(ignore_config=True, **cfg)
    except Exception as exc:  # noqa: BLE001 - any failure to open means no multicast here
        pytest.skip(f"udp_multicast bus cannot open on this host: {exc}")
    try:
        tx.send(can.Message(arbitration_id=0x7AA, data=b"\x01", is_extended_id=False))
        heard = rx.recv(1.0)
    finally:
        tx.shutdown()
        rx.shutdown()
    if heard is None:
        pytest.skip("loopback multicast delivers nothing on this host")
    return str(path)


@pytest.fixture
def drives_elsewhere(tmp_path):
    can_config = _bus_config(tmp_path)
    toml = write_canopen_toml(tmp_path / "canopen.toml", (5, 6))
    opts = ["--can-config", can_config, "--canopen-config", str(toml)]
    child = subprocess.Popen(
        [sys.executable, "-m", "app", "axes", "emulate", "5", "6", *opts, "--seconds", "60"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = child.stderr.readline()  # "emulating nodes [5, 6] on ..." once the drives listen
        assert "emulating nodes [5, 6]" in line, line + child.stderr.read()
        yield can_config, toml, child
    finally:
        if child.poll() is None:
            child.send_signal(signal.SIGTERM)
        try:
            child.wait(10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()


def test_move_drives_in_another_process_over_udp_multicast(drives_elsewhere):
    can_config, toml, child = drives_elsewhere
    # The bus from python-can's own config file, as a lab would give it (--can-config).
    backend = CanopenAxes(real=True, canopen_config=toml, can_config=can_config)
    with backend:
        backend.connect()
        backend.enable()
        status = backend.status()
        counts_6 = backend.config[6].to_counts(20.0)
        traj = plan_move(status.positions(), {5: 10.0, 6: 20.0}, backend.axes_config)
        backend.follow(traj)
        outcome = backend.wait(traj.duration_s + 5.0)
        assert outcome is MotionOutcome.SUCCEEDED, backend.status().message
        positions = backend.status().positions()
        assert abs(positions[5] - 10.0) <= 0.01 and abs(positions[6] - 20.0) <= 0.01
    # The child's own account: it was commanded over the bus and stands where the host says.
    # SIGTERM, not SIGINT: a job started in the background (as CI may run the tests) inherits
    # SIGINT ignored, and the child would then run to --seconds.
    child.send_signal(signal.SIGTERM)
    out, _ = child.communicate(timeout=10)
    report = json.loads(out)
    assert report["interrupted"] is True
    drive6 = report["drives"]["6"]
    assert drive6["received_rpdo"] > 0
    assert abs(drive6["position_counts"] - counts_6) <= 10
    # Closing the backend disabled the drives: nothing is left enabled in the other process.
    assert {d["state"] for d in report["drives"].values()} == {"switch_on_disabled"}
