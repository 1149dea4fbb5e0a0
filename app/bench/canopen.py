"""CANopen axes: SYNC/RPDO streaming jitter at the control rate and E-stop latency.

Runs the real :class:`~app.axes.canopen.CanopenAxes` against six emulated CiA 402 drives
(:mod:`app.axes.canopen.emulator`, shipped in the package) on a python-can ``virtual``
bus, with a second listener on the bus recording every frame and its send timestamp. Jitter is ``|interval - period|`` between consecutive SYNC frames (and
between consecutive RPDO1 frames to one drive) while a planned move streams; E-stop
latency is from the ``quick_stop()`` call to the last of the first quick-stop frames of
every drive.
"""

from __future__ import annotations

import time
import uuid

import numpy as np

from app.bench import Measurement
from app.errors import ConfigError

SUITE = "canopen"

#: Issue 5: E-stop latency from the call to the quick-stop frames on the bus, in ms.
ESTOP_TARGET_MS = 10.0
_QUICK_STOP_FRAME = bytes([0x02, 0x00])  # RPDO1: controlword 0x0002, little endian


def _emulator():
    from app.axes.canopen import emulator

    return emulator


def _deviation_us(stamps: list[float], period_s: float) -> np.ndarray:
    t = np.sort(np.asarray(stamps, dtype=float))
    return np.abs(np.diff(t) - period_s) * 1e6


def _timer_baseline_us(period_s: float, spin_s: float, count: int) -> np.ndarray:
    """The same sleep-then-spin loop with no CAN at all: what the machine allows."""
    import threading

    stamps: list[float] = []

    def loop() -> None:
        clock, event = time.perf_counter, threading.Event()
        deadline = clock()
        for _ in range(count):
            deadline += period_s
            wait = deadline - clock() - spin_s
            if wait > 0:
                event.wait(wait)
            while clock() < deadline:
                pass
            stamps.append(time.time())

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    thread.join(timeout=count * period_s + 5.0)
    return _deviation_us(stamps, period_s)


def run(quick: bool) -> list[Measurement]:
    import tempfile
    from pathlib import Path

    from app.axes.base import MotionOutcome
    from app.axes.canopen import CanopenAxes
    from app.planning import plan_move

    emu = _emulator()
    channel = f"venibot-bench-{uuid.uuid4().hex[:8]}"
    axes = (1, 2, 3, 4, 5, 6)
    out: list[Measurement] = []
    with tempfile.TemporaryDirectory() as tmp:
        toml = emu.write_canopen_toml(Path(tmp) / "canopen.toml", axes)
        bank = emu.DriveBank(channel, axes).start()
        recorder = emu.FrameRecorder(channel)
        backend = CanopenAxes(real=True, canopen_config=toml, can_interface="virtual", can_channel=channel)
        try:
            backend.connect()
            backend.enable()
            period_s = backend.config.period_s
            # -- streaming jitter during a planned two-axis move ---------------------------
            distance = 4.0 if quick else 15.0
            traj = plan_move(backend.status().positions(), {5: distance, 6: distance}, backend.axes_config)
            recorder.clear()
            backend.follow(traj)
            outcome = backend.wait(traj.duration_s + 5.0)
            if outcome is not MotionOutcome.SUCCEEDED:
                raise ConfigError(f"bench move ended {outcome.value}: {backend.status().message}")
            frames = recorder.snapshot()
            syncs = [m.timestamp for m in frames if m.arbitration_id == 0x80]
            rpdo6 = [m.timestamp for m in frames if m.arbitration_id == 0x306]  # RPDO2: target of axis 6
            sync_dev = _deviation_us(syncs, period_s)
            rpdo_dev = _deviation_us(rpdo6, period_s)
            rate = backend.config.control_rate_hz
            note = f"{len(syncs)} SYNC frames at {rate:g} Hz, 6 drives, virtual bus"
            out += [
                Measurement(SUITE, "sync interval deviation p50", float(np.percentile(sync_dev, 50)), "us", note=note),
                Measurement(SUITE, "sync interval deviation p99", float(np.percentile(sync_dev, 99)), "us", note=note),
                Measurement(SUITE, "sync interval deviation max", float(sync_dev.max()), "us", note=note),
                Measurement(SUITE, "setpoint (RPDO2) interval deviation p99", float(np.percentile(rpdo_dev, 99)), "us"),
                Measurement(SUITE, "streamed setpoints", float(len(rpdo6)), "frames", note=f"plan {len(traj)} samples"),
            ]
            base = _timer_baseline_us(period_s, backend.spin_s, len(syncs))
            out.append(
                Measurement(
                    SUITE,
                    "timer-only loop deviation p99 (baseline)",
                    float(np.percentile(base, 99)),
                    "us",
                    note="same loop, no CAN: the machine's scheduling floor",
                )
            )
            # -- E-stop latency -------------------------------------------------------------
            latencies = []
            for _ in range(3 if quick else 10):
                backend.reset()
                backend.enable()
                start = backend.status().positions()
                target = {6: 1.0 if start[6] > 30 else start[6] + 20.0}
                backend.follow(plan_move(start, target, backend.axes_config))
                time.sleep(0.1)
                recorder.clear()
                called = time.time()
                backend.quick_stop("bench")
                deadline = time.monotonic() + 1.0
                firsts: dict[int, float] = {}
                while time.monotonic() < deadline and len(firsts) < len(axes):
                    for m in recorder.snapshot():
                        nid = m.arbitration_id - 0x200
                        if nid in axes and nid not in firsts and bytes(m.data[:2]) == _QUICK_STOP_FRAME:
                            firsts[nid] = m.timestamp
                    time.sleep(0.002)
                if len(firsts) < len(axes):
                    raise ConfigError(f"quick stop frames seen for nodes {sorted(firsts)} only")
                latencies.append((max(firsts.values()) - called) * 1e3)
                backend.wait(1.0)
            lat = np.asarray(latencies)
            out += [
                Measurement(SUITE, "e-stop latency p50 (call -> frames)", float(np.median(lat)), "ms"),
                Measurement(
                    SUITE,
                    "e-stop latency max (call -> frames)",
                    float(lat.max()),
                    "ms",
                    target=ESTOP_TARGET_MS,
                    note=f"{len(lat)} stops, quick-stop RPDO to all 6 drives",
                ),
            ]
        finally:
            backend.close()
            bank.close()
            recorder.close()
    return out
