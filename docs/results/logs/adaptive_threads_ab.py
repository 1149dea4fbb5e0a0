"""AdaptiveThreads before and after session 21's warm probes, one fresh process per run.

    .venv/bin/python docs/results/logs/adaptive_threads_ab.py old|new

``old`` wraps the same compiled models in the class as of commit d9ea0cc (probes timed
cold); ``new`` is the current one. 400 frames through ``Segmenter.segment``; prints the p50
(ms) and the thread count the engine ended on.
"""

import importlib.util
import subprocess
import sys
import tempfile
import time

import numpy as np

from app.segmentation.inference import Segmenter, simulated_calibration_frames

variant = sys.argv[1]
frames = simulated_calibration_frames(40, seed=9)
seg = Segmenter()
if variant == "old":
    source = subprocess.run(["git", "show", "d9ea0cc:app/segmentation/runtime.py"], capture_output=True, text=True, check=True)
    with tempfile.NamedTemporaryFile("w", suffix=".py") as f:
        f.write(source.stdout)
        f.flush()
        spec = importlib.util.spec_from_file_location("runtime_d9ea0cc", f.name)
        old = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(old)
    seg._runner = old.AdaptiveThreads(seg._runner.runners)
for f in frames[:10]:
    seg.segment(f)
times = []
for i in range(400):
    t = time.perf_counter()
    seg.segment(frames[i % len(frames)])
    times.append(time.perf_counter() - t)
print(variant, f"p50 {np.median(times) * 1e3:.2f} ms", f"ended on {seg._runner.threads} thread(s)")
