"""Segmentation: single-frame latency vs eager fp32, DSC cost of the fast back-end, memory.

Figures (issue 4, "Must show"):

* ``single_frame_p50_ms`` / ``p99`` - one frame through :meth:`Segmenter.segment`
  (preprocess + network + post-process) on the back-end ``auto`` picks; target p50 <= 6 ms.
* ``single_frame_process_cpu_p50_ms`` - CPU time the process spends per frame, all
  threads together: a load-insensitive view of the same work (report only).
* ``eager_fp32_single_frame_p50_ms`` - the same pipeline with plain eager fp32 PyTorch,
  timed in the same run, interleaved frame by frame with the fast one so both see the same
  machine load, with torch's default threads and with one thread;
  ``speedup_vs_eager_fp32`` is the ratio of the faster eager p50 to the fast p50
  (target >= 3).
* ``dsc_change_fast_vs_eager`` - |mean DSC (fast) - mean DSC (eager)| on simulated
  frames with ground truth from volunteers never used for training or calibration
  (target <= 0.005).
* ``network_gmac_per_s``, ``int8_conv_probe_gmac_per_s``, ``network_ms_at_probe_rate`` -
  the network's multiply-accumulates over its time, against what OpenVINO's int8 kernels
  reach on a dense layer of the network's own shape on this CPU (report only): on a CPU
  without AVX-512 VNNI the p50 target is beyond that rate.
* ``inference_rss_mb`` / ``inference_rss_cold_cache_mb`` - peak resident memory (VmHWM)
  of a fresh process that loads the segmenter and segments 50 frames, with the quantised
  model in the cache and with an empty cache (the first launch; the model is then built in
  a child process, ``engine_build_child_rss_mb``) (target <= 600 MB each).
* ``train_step_rss_mb_batch8`` - peak resident memory of a fresh process running
  mean-teacher training steps at batch 8 (target <= 4096 MB).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from app.bench import Measurement

SUITE = "segmentation"

#: Seed of the simulated evaluation volunteers (not a training, test or calibration seed).
EVAL_SEED = 424_242

_RSS_SCRIPT = r"""
import json, sys, time
import numpy as np
from app.segmentation.inference import Segmenter, simulated_calibration_frames
frames = simulated_calibration_frames(50, seed=7)
seg = Segmenter(sys.argv[1] or None, backend="auto", cache_dir=sys.argv[2])
for f in frames:
    seg.segment(f)
import resource
status = {k: int(v.split()[0]) for k, v in (l.split(":", 1) for l in open("/proc/self/status")) if k in ("VmRSS", "VmHWM")}
child_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(json.dumps({"rss_kb": status["VmRSS"], "hwm_kb": status["VmHWM"], "child_kb": child_kb, "backend": seg.backend.value,
                  "warm_start": seg.warm_start, "torch": "torch" in sys.modules}))
"""

_TRAIN_SCRIPT = r"""
import json, sys, tempfile
import numpy as np
from app.segmentation.inference import simulated_calibration_frames
from app.segmentation.training import Method, TrainConfig, TrainData, Trainer
from app.imaging.anatomy import Volunteer
from app.imaging.simulator import ForearmSimulator, ProbePose, ScanState
sim = ForearmSimulator(Volunteer.sample(seed=5, index=0))
lab = [sim.render(ScanState(pose=ProbePose(indentation_mm=0.3 * k, lateral_mm=sim.volunteer.vein_x_mm))) for k in range(8)]
frames = np.stack([f.image for f in lab]); masks = np.stack([f.mask for f in lab]).astype(np.uint8)
data = TrainData(frames, masks, simulated_calibration_frames(16, seed=6))
steps = int(sys.argv[1])
with tempfile.TemporaryDirectory() as out:
    cfg = TrainConfig(method=Method.MEAN_TEACHER, budget_iters=steps, batch_size=8, unlabeled_batch_size=8,
                      eval_every=0, checkpoint_every=10**6)
    trainer = Trainer(cfg, data, out, progress=False)
    for _ in range(steps):
        trainer.step()
status = {k: int(v.split()[0]) for k, v in (l.split(":", 1) for l in open("/proc/self/status")) if k in ("VmRSS", "VmHWM")}
print(json.dumps({"hwm_kb": status["VmHWM"], "bf16": trainer.autocast}))
"""


def _weights() -> tuple[Path, bool, tempfile.TemporaryDirectory | None]:
    """Shipped weights when present, else an untrained model written to a temporary file."""
    from app.segmentation.weights import DEFAULT_WEIGHTS

    if DEFAULT_WEIGHTS.is_file():
        return DEFAULT_WEIGHTS, True, None
    import torch

    from app.segmentation.model import build_model
    from app.segmentation.weights import save_weights

    tmp = tempfile.TemporaryDirectory(prefix="venibot-bench-")
    torch.manual_seed(0)
    path = save_weights(Path(tmp.name) / "untrained.safetensors", build_model().eval(), info={"note": "untrained"})
    return path, False, tmp


def _eval_set(n_volunteers: int, per_volunteer: int) -> tuple[np.ndarray, np.ndarray]:
    """A fresh simulated test set (the project's dataset generator, seed :data:`EVAL_SEED`)."""
    from app.imaging.dataset import load_dataset, simulate_dataset

    with tempfile.TemporaryDirectory(prefix="venibot-bench-data-") as tmp:
        path = simulate_dataset(
            Path(tmp) / "eval.npz",
            volunteers=n_volunteers,
            frames=per_volunteer,
            labeled=n_volunteers,
            seed=EVAL_SEED,
            progress=False,
        )
        data = load_dataset(path)
        return data.frames.copy(), data.masks.copy()


def _subprocess_json(script: str, args: list[str], timeout_s: float) -> dict:
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run(
        [sys.executable, "-c", script, *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
        cwd=str(Path(__file__).resolve().parents[2]),
    )
    if proc.returncode != 0:
        raise RuntimeError(f"subprocess failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _compute_bound(network_p50_ms: float, p50_ms: float, threads: int, quick: bool) -> list[Measurement]:
    """How the network's time compares with what this CPU's int8 kernels reach (report only).

    The latency target is a compute bound on a slow CPU: the network's multiply-accumulates
    over the rate OpenVINO's int8 kernels reach on a dense layer of its own shape is about
    the least time any of these back-ends can take here.
    """
    from app.segmentation.model import SemiResNeXtUnet, multiply_accumulates
    from app.segmentation.runtime import int8_conv_throughput_gmac_s

    gmac = multiply_accumulates(SemiResNeXtUnet().eval()) / 1e9
    budget_ms = 6.0 - (p50_ms - network_p50_ms)  # the p50 target less the pre/post-processing
    needed = gmac / (budget_ms / 1e3) if budget_ms > 0 else float("inf")
    out = [
        Measurement(SUITE, "network_gmac_per_frame", gmac, "GMAC", note="multiply-accumulates of one 64x64 frame"),
        Measurement(SUITE, "network_p50_ms", network_p50_ms, "ms", note="the network alone, same frames"),
        Measurement(
            SUITE,
            "network_gmac_per_s",
            gmac / (network_p50_ms / 1e3),
            "GMAC/s",
            note=f"reached; p50 <= 6 ms needs >= {needed:.0f} GMAC/s here (6 ms less pre/post-processing)",
        ),
    ]
    try:
        probe = int8_conv_throughput_gmac_s(threads=threads, repeats=50 if quick else 200)
    except (ImportError, OSError, RuntimeError, ValueError) as exc:
        return out + [Measurement(SUITE, "int8_conv_probe_gmac_per_s", float("nan"), "GMAC/s", note=f"failed: {exc}")]
    return out + [
        Measurement(
            SUITE,
            "int8_conv_probe_gmac_per_s",
            probe,
            "GMAC/s",
            note=f"OpenVINO int8, two dense 3x3 256->256 convs at 16x16 (conv5/conv6), {threads} threads",
        ),
        Measurement(
            SUITE,
            "network_ms_at_probe_rate",
            gmac / probe * 1e3,
            "ms",
            note="the network's MACs at the probe's rate: about the least these back-ends take on this CPU",
        ),
    ]


def _inference_rss(weights: Path, warm_cache: str) -> list[Measurement]:
    """Peak RSS of fresh processes that load the segmenter and segment 50 frames.

    Warm: the validated engine is in the bench's cache (every launch after the first): the
    process opens it without importing torch (:mod:`app.segmentation.engines`).
    Cold: an empty cache (the first launch), where the model is exported and quantised in a
    child process whose own peak is reported beside it.
    """
    out = []
    with tempfile.TemporaryDirectory(prefix="venibot-bench-cold-") as cold:
        for name, cache_dir, when in (
            ("inference_rss_mb", warm_cache, "quantised model cached"),
            ("inference_rss_cold_cache_mb", cold, "empty cache: the first launch"),
        ):
            try:
                rss = _subprocess_json(_RSS_SCRIPT, [str(weights), cache_dir], timeout_s=600)
            except (RuntimeError, subprocess.TimeoutExpired, ValueError, KeyError) as exc:
                out.append(Measurement(SUITE, name, float("nan"), "MB", 600.0, note=f"failed: {exc}"))
                continue
            start = "warm start, torch not imported" if rss.get("warm_start") and not rss.get("torch") else "built"
            note = (
                f"peak RSS of a fresh process, {rss['backend']}, 50 frames, {when}, engine {start} "
                f"(steady {rss['rss_kb'] / 1024:.0f} MB)"
            )
            out.append(Measurement(SUITE, name, rss["hwm_kb"] / 1024, "MB", 600.0, note=note))
            if cache_dir == cold:
                out.append(
                    Measurement(
                        SUITE,
                        "engine_build_child_rss_mb",
                        rss["child_kb"] / 1024,
                        "MB",
                        note="peak RSS of the child process that exported and quantised the model (report only)",
                    )
                )
    return out


def _tiled(seg, reps: int) -> list[Measurement]:
    """A frame of a 40 x 28.8 mm view (128 x 96 px, this simulator): segmented in windows of the trained field."""
    from app.imaging.anatomy import Volunteer
    from app.imaging.simulator import ForearmSimulator, ProbeGeometry, ScanState

    wide = ProbeGeometry(rows=128, cols=96, width_mm=28.8, depth_mm=40.0, elements=96)
    frame = ForearmSimulator(Volunteer.sample(918_274, 0), wide).render(ScanState()).image
    spacing = (wide.dz_mm, wide.dx_mm)
    result = seg.segment(frame, pixel_spacing_mm=spacing)
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        seg.segment(frame, pixel_spacing_mm=spacing)
        times.append(time.perf_counter() - t)
    windows = next((n for n in result.notes if "windows" in n), "no windows")
    return [
        Measurement(
            SUITE,
            "wide_field_frame_p50_ms",
            float(np.percentile(times, 50) * 1e3),
            "ms",
            note=f"128 x 96 px, 40 x 28.8 mm: {windows.split(': ')[-1]}; {reps} frames (report only)",
        )
    ]


def run(quick: bool) -> list[Measurement]:
    from app.segmentation.inference import Segmenter
    from app.segmentation.metrics import evaluate

    weights, trained, tmp = _weights()
    weights_note = (
        f"shipped weights {weights.name}" if trained else "UNTRAINED random weights (shipped weights not present)"
    )
    load = os.getloadavg()[0]
    cache = tempfile.TemporaryDirectory(prefix="venibot-bench-cache-")
    try:
        t0 = time.perf_counter()
        fast = Segmenter(weights, backend="auto", cache_dir=cache.name)
        build_s = time.perf_counter() - t0
        eager = Segmenter(weights, backend="torch-fp32")
        frames, _ = _eval_set(4 if quick else 10, 6 if quick else 10)

        # Interleave fast and eager, frame by frame, so both see the same machine load.
        reps = 30 if quick else 200
        eager_every = 2 if quick else 4  # eager is slow; time it on every k-th round
        for f in frames[:5]:
            fast.segment(f)
            eager.segment(f)
        import torch

        threads = torch.get_num_threads()
        t_fast, t_eager, t_eager1, cpu_fast, cpu_eager, t_net = [], [], [], [], [], []
        clock = time.perf_counter
        for i in range(reps):
            f = frames[i % len(frames)]
            c = time.process_time()
            t = clock()
            result = fast.segment(f)
            t_fast.append(clock() - t)
            t_net.append(result.timings_ms["network"])
            cpu_fast.append(time.process_time() - c)
            if i % eager_every == 0:
                c = time.process_time()
                t = clock()
                eager.segment(f)
                t_eager.append(clock() - t)
                cpu_eager.append(time.process_time() - c)
                # Eager with one thread too: on a loaded machine torch's OpenMP threads can
                # be many times slower than one thread, which would flatter the ratio.
                torch.set_num_threads(1)
                try:
                    t = clock()
                    eager.segment(f)
                    t_eager1.append(clock() - t)
                finally:
                    torch.set_num_threads(threads)
        p50_fast = float(np.percentile(t_fast, 50) * 1e3)
        p99_fast = float(np.percentile(t_fast, 99) * 1e3)
        p50_eager = float(np.percentile(t_eager, 50) * 1e3)
        p50_eager1 = float(np.percentile(t_eager1, 50) * 1e3)
        p50_eager_best = min(p50_eager, p50_eager1)

        dsc_frames, dsc_masks = _eval_set(6 if quick else 20, 10 if quick else 15)
        res_fast = [fast.segment(f) for f in dsc_frames]
        torch.set_num_threads(1)  # same results, and eager runs far faster on a loaded machine
        try:
            res_eager = [eager.segment(f) for f in dsc_frames]
        finally:
            torch.set_num_threads(threads)
        ev_fast = evaluate(np.stack([r.mask for r in res_fast]), dsc_masks)
        ev_eager = evaluate(np.stack([r.mask for r in res_eager]), dsc_masks)
        dsc_fast, dsc_eager = ev_fast.overall.dice.mean, ev_eager.overall.dice.mean
        dsc_change = abs(dsc_fast - dsc_eager) if np.isfinite(dsc_fast) and np.isfinite(dsc_eager) else float("nan")
        backend = fast.backend.value
        ctx = f"{backend}; {weights_note}; load avg {load:.1f} on {os.cpu_count()} CPUs; {len(t_fast)} frames"
        out = [
            Measurement(SUITE, "single_frame_p50_ms", p50_fast, "ms", 6.0, note=ctx),
            Measurement(SUITE, "single_frame_p99_ms", p99_fast, "ms", note=backend),
            Measurement(
                SUITE,
                "single_frame_process_cpu_p50_ms",
                float(np.percentile(cpu_fast, 50) * 1e3),
                "ms",
                note="CPU time of all threads per frame (less sensitive to other processes' load)",
            ),
            Measurement(
                SUITE,
                "eager_fp32_single_frame_p50_ms",
                p50_eager,
                "ms",
                note=f"{threads} torch threads, {len(t_eager)} frames",
            ),
            Measurement(SUITE, "eager_fp32_1thread_single_frame_p50_ms", p50_eager1, "ms", note="1 torch thread"),
            Measurement(
                SUITE,
                "speedup_vs_eager_fp32",
                p50_eager_best / p50_fast,
                "x",
                3.0,
                lower_is_better=False,
                note=f"{backend} vs the faster of eager fp32 with {threads} threads / 1 thread, p50, interleaved",
            ),
            Measurement(
                SUITE,
                "speedup_vs_eager_fp32_cpu_time",
                float(np.median(cpu_eager) / np.median(cpu_fast)),
                "x",
                note="ratio of per-frame process CPU time (report only; spinning threads count too)",
            ),
            Measurement(
                SUITE,
                "dsc_change_fast_vs_eager",
                dsc_change,
                "DSC",
                0.005,
                note=f"DSC fast {dsc_fast:.4f} vs eager {dsc_eager:.4f} on {len(dsc_frames)} simulated frames; {weights_note}",
            ),
            Measurement(
                SUITE, "backend_build_s", build_s, "s", note="calibration + export + quantisation (cold cache)"
            ),
        ]
        out += _tiled(fast, 10 if quick else 60)
        out += _compute_bound(float(np.percentile(t_net, 50)), p50_fast, threads, quick)
        out += _inference_rss(weights, cache.name)
        try:
            steps = 2 if quick else 3
            tr = _subprocess_json(_TRAIN_SCRIPT, [str(steps)], timeout_s=600)
            out.append(
                Measurement(
                    SUITE,
                    "train_step_rss_mb_batch8",
                    tr["hwm_kb"] / 1024,
                    "MB",
                    4096.0,
                    note=f"peak RSS, mean teacher, batch 8 + 8 unlabeled, {steps} steps, bf16={tr['bf16']}",
                )
            )
        except (RuntimeError, subprocess.TimeoutExpired, ValueError, KeyError) as exc:
            out.append(
                Measurement(SUITE, "train_step_rss_mb_batch8", float("nan"), "MB", 4096.0, note=f"failed: {exc}")
            )
        return out
    finally:
        cache.cleanup()
        if tmp is not None:
            tmp.cleanup()
