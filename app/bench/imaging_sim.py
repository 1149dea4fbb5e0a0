"""Forearm simulator speed on one core and ``dataset simulate`` peak memory (issue 3)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from app.bench import Measurement

SUITE = "imaging_sim"

#: Issue 3 targets.
MIN_SIM_FPS = 300.0
MAX_DATASET_RSS_MB = 1024.0
#: Frames the memory target is stated for.
DATASET_FRAMES_FULL = 100_000

_RSS_SCRIPT = """
import json, resource, sys, time
import cv2
cv2.setNumThreads(1)
from app.imaging.dataset import simulate_dataset
out, volunteers, frames = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
t0 = time.perf_counter()
simulate_dataset(out, volunteers=volunteers, frames=frames, labeled=min(10, volunteers), seed=0, progress=False)
dt = time.perf_counter() - t0
print(json.dumps({"maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "seconds": dt}))
"""


def _one_core() -> None:
    import cv2

    cv2.setNumThreads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency, but the bench must not need it
        pass


def _sim_fps(quick: bool) -> list[Measurement]:
    from app.imaging.anatomy import Volunteer
    from app.imaging.simulator import ForearmSimulator, Needle, ProbePose, ScanState

    _one_core()
    n = 300 if quick else 2000
    volunteers = 2 if quick else 5
    rates, rates_needle, cpu_rates = [], [], []
    for vi in range(volunteers):
        sim = ForearmSimulator(Volunteer.sample(0, vi))
        x_v = sim.vein_course(0.0)[0]
        for k in range(5):  # warm-up
            sim.render(ScanState(pose=ProbePose(1.0, x_v), frame_index=k))
        per = n // volunteers
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(per):
            # Per frame only what changes: pose (pressure, lateral drift), speckle, pulse.
            pose = ProbePose(indentation_mm=0.8 + 0.4 * (k % 10) / 10, lateral_mm=x_v + 0.01 * (k % 50))
            sim.render(ScanState(pose=pose, frame_index=k, time_s=k / 30))
        rates.append(per / (time.perf_counter() - t0))
        cpu_rates.append(per / max(time.process_time() - c0, 1e-9))
        needle = Needle.crossing(x_v - 0.0, 6.0, advance_mm=3.0)
        t0 = time.perf_counter()
        for k in range(per // 2):
            sim.render(ScanState(pose=ProbePose(1.0, x_v), frame_index=k, needle=needle))
        rates_needle.append((per // 2) / (time.perf_counter() - t0))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    note = (
        f"wall clock, probe moving every frame; {n} frames over {volunteers} volunteers, cv2/torch threads = 1; "
        f"1-min load average {load:.1f}"
    )
    return [
        Measurement(SUITE, "simulator frames/s (one core)", min(rates), "1/s", MIN_SIM_FPS, False, note),
        Measurement(
            SUITE,
            "simulator frames/s per CPU-second (moving probe)",
            min(cpu_rates),
            "1/s",
            None,
            False,
            "process CPU time: the rate of a dedicated core, unaffected by other jobs",
        ),
        Measurement(
            SUITE,
            "simulator frames/s with needle (one core)",
            min(rates_needle),
            "1/s",
            None,
            False,
            "wall clock, probe still (pose cache hit), needle crossing the slice",
        ),
    ]


def _coupled_fps(quick: bool) -> list[Measurement]:
    from app.imaging.sim_source import SimSource

    _one_core()
    pos = {1: 50.0, 2: 41.0, 3: 50.0, 4: 0.0, 5: 10.0, 6: 25.0}
    try:
        src = SimSource("sim:?realtime=0", positions=lambda: pos)
        src.open()
    except Exception as exc:  # the kinematics may be unavailable: report, do not fail the suite
        return [Measurement(SUITE, "sim: source frames/s coupled to FK", 0.0, "1/s", None, False, f"not run: {exc}")]
    n = 100 if quick else 600
    for _ in range(5):
        src.read()
    t0 = time.perf_counter()
    for k in range(n):
        pos[6] = 20.0 + (k % 20) * 0.5
        src.read()
    rate = n / (time.perf_counter() - t0)
    src.close()
    return [
        Measurement(SUITE, "sim: source frames/s coupled to FK", rate, "1/s", None, False, f"{n} frames, needle moving")
    ]


def _dataset_rss(quick: bool) -> list[Measurement]:
    volunteers, frames = (20, 100) if quick else (1000, 100)
    n = volunteers * frames
    root = Path(__file__).resolve().parents[2]
    with tempfile.TemporaryDirectory(prefix="venibot-bench-") as tmp:
        out = Path(tmp) / "bench.npz"
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(root)}
        proc = subprocess.run(
            [sys.executable, "-c", _RSS_SCRIPT, str(out), str(volunteers), str(frames)],
            capture_output=True,
            text=True,
            timeout=3600,
            env=env,
            cwd=root,
            check=False,
        )
        if proc.returncode != 0:
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ["no output"]
            return [
                Measurement(
                    SUITE,
                    "dataset simulate peak RSS",
                    float("inf"),
                    "MB",
                    MAX_DATASET_RSS_MB,
                    True,
                    f"subprocess failed: {tail[0]}",
                )
            ]
        result = json.loads(proc.stdout.strip().splitlines()[-1])
        size_mb = out.stat().st_size / 1e6
    rss_mb = result["maxrss_kb"] / 1024.0
    scope = (
        f"{n} frames (--quick; the target is stated for {DATASET_FRAMES_FULL})"
        if n < DATASET_FRAMES_FULL
        else f"{n} frames"
    )
    note = f"{scope}, {volunteers} volunteers x {frames}; file {size_mb:.0f} MB; peak RSS of the whole process"
    return [
        Measurement(SUITE, f"dataset simulate peak RSS ({n} frames)", rss_mb, "MB", MAX_DATASET_RSS_MB, True, note),
        Measurement(SUITE, "dataset simulate frames/s", n / result["seconds"], "1/s", None, False, scope),
    ]


def run(quick: bool) -> list[Measurement]:
    """Simulator frames/s on one core (>= 300), coupled source rate, dataset peak RSS (<= 1 GB)."""
    return [*_sim_fps(quick), *_coupled_fps(quick), *_dataset_rss(quick)]
