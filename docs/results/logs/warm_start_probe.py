"""Peak RSS and start time of fresh segmenting processes, first start and warm start (session 26).

    .venv/bin/python docs/results/logs/warm_start_probe.py [--uncertainty] > warm_start_probe_s26.log

Each run is a fresh Python process that builds a Segmenter with the shipped default weights
(backend auto) on a cache folder made empty for this probe, segments 20 simulated frames and
reports whether torch was imported, whether the engine came from the warm-start records, the
time to a ready segmenter and the process's peak RSS (VmHWM). Runs 1 (empty cache) and 2, 3.
"""

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from app.segmentation.inference import Segmenter, simulated_calibration_frames
frames = simulated_calibration_frames(20, seed=7)
t1 = time.perf_counter()
seg = Segmenter(None, backend="auto", cache_dir=sys.argv[1], uncertainty=sys.argv[2] == "1")
t2 = time.perf_counter()
results = [seg.segment(f) for f in frames]
hwm = [int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM")][0]
print(json.dumps({"torch_imported": "torch" in sys.modules, "warm_start": seg.warm_start,
                  "backend": seg.backend.value, "partner": seg.partner_role,
                  "segmenter_ready_s": round(t2 - t1, 2), "peak_rss_mb": round(hwm / 1024, 1),
                  "veins_found": sum(r.centroid_px is not None for r in results)}))
"""


def main() -> None:
    uncertainty = "--uncertainty" in sys.argv[1:]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONWARNINGS": "ignore"}
    with tempfile.TemporaryDirectory(prefix="venibot-warm-probe-") as cache:
        for run in (1, 2, 3):
            proc = subprocess.run(
                [sys.executable, "-c", CHILD, cache, "1" if uncertainty else "0"],
                capture_output=True,
                text=True,
                timeout=900,
                env=env,
                cwd=ROOT,
            )
            if proc.returncode != 0:
                raise SystemExit(f"run {run} failed: {proc.stderr[-2000:]}")
            report = json.loads(proc.stdout.strip().splitlines()[-1])
            print(json.dumps({"run": run, "uncertainty": uncertainty, **report}), flush=True)


if __name__ == "__main__":
    main()
