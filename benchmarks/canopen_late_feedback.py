"""Emulated CANopen moves on a busy machine: does the host trip a false following error?

Runs ``venibot axes move 5=10 6=20 --emulate`` (emulated CiA 402 drives in the same process,
python-can ``virtual`` bus) RUNS times and prints, per run, the outcome, the largest
|commanded - actual| the host's following-error check saw on axis 6 (its limit: 1 mm) and how
late the emulated drives handled their SYNCs. Meant to run beside a CPU-bound job at lower
priority, e.g. ``nice python benchmarks/canopen_late_feedback.py 5`` during a training run:
an idle machine answers every SYNC in time and shows nothing. A diagnostic, not a suite of
``venibot bench``: it wraps two private methods to see inside the check.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.axes.canopen import emulator  # noqa: E402
from app.axes.supervision import Supervisor  # noqa: E402
from app.cli import main  # noqa: E402


def one_run() -> dict:
    errors: list[float] = []
    lateness_s: list[float] = []
    check, on_sync = Supervisor.check_following_error, emulator.DriveBank._on_sync

    def recording_check(self, axis, commanded, actual):
        if axis == 6:
            errors.append(abs(commanded - actual))
        return check(self, axis, commanded, actual)

    def timed_sync(self, can_id, data, timestamp):
        lateness_s.append(time.time() - timestamp)
        return on_sync(self, can_id, data, timestamp)

    Supervisor.check_following_error, emulator.DriveBank._on_sync = recording_check, timed_sync
    err = io.StringIO()
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            rc = main(["axes", "move", "5=10", "6=20", "--emulate"])
    finally:
        Supervisor.check_following_error, emulator.DriveBank._on_sync = check, on_sync
    late_ms = np.array(lateness_s) * 1e3
    return {
        "rc": rc,
        "checks": len(errors),
        "max_error_mm": max(errors, default=float("nan")),
        "sync_lateness_ms_p50": float(np.percentile(late_ms, 50)),
        "sync_lateness_ms_max": float(late_ms.max()),
        "error": next((line for line in err.getvalue().splitlines() if line.startswith("venibot")), ""),
    }


def run(runs: int) -> None:
    # The simulated axes' state file must not be the user's.
    os.environ.setdefault("VENIBOT_STATE_DIR", tempfile.mkdtemp(prefix="venibot-late-feedback-"))
    results = []
    for i in range(runs):
        r = one_run()
        results.append(r)
        print(
            f"run {i + 1}: rc {r['rc']}, {r['checks']} checks on axis 6, max |error| {r['max_error_mm']:.3f} mm, "
            f"SYNC handled late by p50 {r['sync_lateness_ms_p50']:.1f} ms, max {r['sync_lateness_ms_max']:.1f} ms",
            flush=True,
        )
        if r["rc"]:
            print(f"  {r['error']}", flush=True)
    faulted = sum(r["rc"] != 0 for r in results)
    print(f"{faulted} of {runs} moves faulted; max |error| over all runs "
          f"{max(r['max_error_mm'] for r in results):.3f} mm")  # fmt: skip


if __name__ == "__main__":
    run(int(sys.argv[1]) if len(sys.argv) > 1 else 5)
