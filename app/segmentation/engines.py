"""The segmentation network's inference engines, and their cache, without torch.

:mod:`app.segmentation.runtime` builds an engine from a trained model: it rewrites the
graph, exports ONNX and quantises it, which needs torch. Once built, an engine is only ONNX
bytes run by OpenVINO or ONNX Runtime, and this module runs it.

**Warm start.** After a :class:`~app.segmentation.inference.Segmenter` has verified a
weights file and built and validated an engine, both are recorded in the cache
(:func:`default_cache_dir`):

* ``segmentation-weights-<sha256>.json``: the verified header of the weights file whose
  bytes hash to ``<sha256>`` (:class:`~app.segmentation.weights.WeightsInfo`);
* ``segmentation-engine-<key>.npz``: the engine's validation, the probe frames with the
  eager fp32 probabilities they gave (:class:`EngineRecord`), and the name and SHA-256 of
  the cached ONNX file it runs (``segmentation-onnx-*.onnx``, the file the build cached,
  not a second copy of its bytes). The key
  covers the weights' bytes, the role, the requested back-end, the field of view, the
  calibration frames, the thread setting, :data:`RECIPE_VERSION`, this program's version and
  the runtimes' versions.

A later segmenter with the same file (same bytes), settings and runtimes opens the
recorded engine and checks it on the recorded probe against the recorded reference with
the same tolerance as a fresh build (:data:`MAX_PROBE_DIFF`), so it never imports torch:
the process stays ~200 MB smaller and starts faster. A file whose bytes changed has another
hash, finds no record, and goes through the full check again (a tampered file is still
refused). A record that is missing, unreadable or fails its probe is logged and the engine
rebuilt. The cache is trusted like the program's own files: it lives in the user's home.
"""

from __future__ import annotations

import contextlib
import enum
import hashlib
import importlib.metadata
import json
import logging
import os
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.errors import SegmentationError

log = logging.getLogger(__name__)

#: Version of the graph rewrite and quantisation recipe; part of every cache key.
RECIPE_VERSION = "8"
#: Version of the engine records' layout ("2": the ONNX bytes live in their own file).
RECORD_VERSION = "2"
#: Version of the weights records' layout.
WEIGHTS_RECORD_VERSION = "1"
#: Seconds a child process may take to build an engine (~10-20 s idle).
BUILD_TIMEOUT_S = 600.0
#: Files of each kind the cache keeps (engine records ~0.3 MB, ONNX models ~6 MB, weights
#: records): the least recently used beyond this are deleted.
MAX_CACHED_FILES = 16
#: The cache's file kinds, as glob patterns.
CACHE_PATTERNS = ("segmentation-engine-*.npz", "segmentation-onnx-*.onnx", "segmentation-weights-*.json")


class Backend(enum.Enum):
    """Ways to run the network on the CPU."""

    OPENVINO_INT8 = "openvino-int8"  # OpenVINO, the same static int8 model (VNNI, bf16)
    ONNX_INT8 = "onnx-int8"  # ONNX Runtime, static int8 (VNNI)
    ONNX_FP32 = "onnx-fp32"  # ONNX Runtime, fp32, folded graph
    TORCH_BF16 = "torch-bf16"  # folded graph, bf16 autocast, channels_last (oneDNN)
    TORCH_FP32 = "torch-fp32"  # plain eager fp32 PyTorch: the reference


#: Order tried by ``backend="auto"``.
FALLBACK_CHAIN = (Backend.OPENVINO_INT8, Backend.ONNX_INT8, Backend.ONNX_FP32, Backend.TORCH_BF16, Backend.TORCH_FP32)
#: Back-ends that run the statically quantised model (they need calibration frames).
INT8_BACKENDS = (Backend.OPENVINO_INT8, Backend.ONNX_INT8)
#: Back-ends that run ONNX bytes, without torch: the ones a warm start can open.
ONNX_BACKENDS = (Backend.OPENVINO_INT8, Backend.ONNX_INT8, Backend.ONNX_FP32)
#: Frames of the probe batch a candidate back-end is checked on.
PROBE_FRAMES = 8
#: Mean |Δp| (vein probability, over all probe pixels) tolerated against eager fp32 when a
#: back-end is validated; a broken export or calibration is far above these.
MAX_PROBE_DIFF = {
    Backend.OPENVINO_INT8: 0.02,
    Backend.ONNX_INT8: 0.02,
    Backend.ONNX_FP32: 1e-4,
    Backend.TORCH_BF16: 0.01,
    Backend.TORCH_FP32: 0.0,
}

Runner = Callable[[np.ndarray], np.ndarray]
"""A batch ``(N, 1, 64, 64)`` float32 in [0, 1] -> ``(N, 64, 64)`` float32 vein probability."""
FrameRunner = Callable[[np.ndarray], np.ndarray]
"""One frame: ``(1, 1, 64, 64)`` float32 -> ``(64, 64)`` float32 vein probability."""


def touch(path: Path) -> None:
    """Mark a cache file as just used (its modification time orders :func:`prune_cache`)."""
    with contextlib.suppress(OSError):
        os.utime(path)


def prune_cache(cache_dir: Path, keep: int = MAX_CACHED_FILES) -> list[Path]:
    """Delete all but the ``keep`` most recently used files of each kind; the files deleted."""
    removed = []
    for pattern in CACHE_PATTERNS:
        files = []
        for path in Path(cache_dir).glob(pattern):
            try:
                files.append((path.stat().st_mtime, path))
            except OSError:
                continue
        for _, path in sorted(files, reverse=True)[keep:]:
            try:
                path.unlink()
                removed.append(path)
            except OSError as exc:
                log.info("cannot delete the old cache file %s (%s)", path, exc)
    if removed:
        log.info("segmentation cache %s: deleted %d least recently used files", cache_dir, len(removed))
    return removed


def default_cache_dir() -> Path:
    """``$VENIBOT_CACHE_DIR``, else ``$XDG_CACHE_HOME/venibot``, else ``~/.cache/venibot``."""
    env = os.environ.get("VENIBOT_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "venibot"


def needs_calibration(backend: Backend | str) -> bool:
    """Whether ``backend`` (a :class:`Backend`, its value or ``"auto"``) may quantise to int8."""
    if backend == "auto":
        return True
    return any(backend is b or backend == b.value for b in INT8_BACKENDS)


# --------------------------------------------------------------------------------------
# Running ONNX bytes
# --------------------------------------------------------------------------------------


class AdaptiveThreads:
    """Run each frame on whichever of several compiled models is currently fastest.

    The models differ only in their thread count. On an idle two-core machine two
    threads are fastest; when other processes load the cores, worker threads wait on each
    other and one thread wins (measured with ONNX Runtime at load ~5: p50 11.9 ms with one
    thread, 14.8 ms with two non-spinning, 18.3 ms with two spinning). Every
    ``explore_every``-th frame starts a probe of another model: two frames in a row on it,
    of which only the second is timed, because the first run after a rest pays for waking
    that model's threads and caches (measured on two AVX-512 cores: two threads 7.1 ms
    steady, 7.3-9.5 ms on the first frame after 15 one-thread frames; timed cold, the
    two-thread model could lose to one thread, 10.4-12.5 ms, and never win back).
    Outputs do not depend on the thread count beyond float rounding in the float layers.

    Parameters
    ----------
    runners : dict of int to FrameRunner
        Thread count -> a one-frame runner.
    explore_every : int
        Frames between the starts of two probes (>= 3).
    window : int
        Timings per model whose median decides.
    onnx : bytes, optional
        The ONNX model the runners run (kept for the warm-start record).
    """

    def __init__(
        self, runners: dict[int, FrameRunner], explore_every: int = 16, window: int = 8, onnx: bytes | None = None
    ):
        if not runners:
            raise SegmentationError("AdaptiveThreads needs at least one runner")
        if explore_every < 3:
            raise SegmentationError(f"AdaptiveThreads explore_every must be >= 3, got {explore_every}")
        self.runners = dict(runners)
        self.threads = max(self.runners)  # start with the most threads
        self.explore_every = explore_every
        self.onnx = onnx
        self._times: dict[int, list[float]] = {k: [] for k in self.runners}
        self._window = window
        self._count = 0
        self._last: int | None = None  # the model of the previous frame

    @property
    def thread_counts(self) -> tuple[int, ...]:
        return tuple(sorted(self.runners))

    def _median(self, k: int) -> float:
        t = self._times[k]
        return float(np.median(t)) if t else float("inf")

    def _pick(self, keys: list[int]) -> int:
        phase = self._count % self.explore_every  # frames are counted from 1
        if len(keys) > 1 and phase in (self.explore_every - 1, 0):  # a probe: warm-up frame, timed frame
            return keys[(keys.index(self.threads) + 1) % len(keys)]
        return self.threads

    def __call__(self, batch: np.ndarray) -> np.ndarray:
        # The exported graph has a fixed batch of 1: run frame by frame (the live path is
        # one frame at a time anyway).
        out = np.empty((batch.shape[0], batch.shape[2], batch.shape[3]), np.float32)
        keys = sorted(self.runners)
        for i in range(batch.shape[0]):
            self._count += 1
            use = self._pick(keys)
            t0 = time.perf_counter()
            out[i] = self.runners[use](batch[i : i + 1])
            elapsed = time.perf_counter() - t0
            warm, self._last = self._last == use, use
            if not warm:
                continue  # the first frame after a switch: not a fair timing
            times = self._times[use]
            times.append(elapsed)
            del times[: -self._window]
            best = min(keys, key=self._median)
            if best != self.threads and self._median(best) < 0.9 * self._median(self.threads):
                log.debug("segmentation: switching to %d thread(s)", best)
                self.threads = best
        return out


def openvino_config(core, threads: int) -> dict:
    """OpenVINO CPU settings of the live path: one stream, latency, ``threads`` threads."""
    bf16 = "BF16" in core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")
    return {
        "INFERENCE_NUM_THREADS": threads,
        "INFERENCE_PRECISION_HINT": "bf16" if bf16 else "f32",
        "PERFORMANCE_HINT": "LATENCY",
        "NUM_STREAMS": 1,
    }


def _openvino_frame_runner(request) -> FrameRunner:
    # Write into the request's own input tensor: no per-call dispatch or copies of dicts.
    image = request.get_input_tensor().data

    def run(x: np.ndarray) -> np.ndarray:
        image[...] = x
        request.infer()
        return request.get_output_tensor().data[0, 0].copy()

    return run


def openvino_engine(onnx: bytes, thread_counts: tuple[int, ...]) -> AdaptiveThreads:
    """OpenVINO's CPU plugin on ONNX bytes, one compiled model per thread count.

    Float layers run in bf16 where the CPU has AVX-512 BF16 (``INFERENCE_PRECISION_HINT``),
    else fp32.
    """
    import openvino as ov

    core = ov.Core()
    model = core.read_model(onnx)
    runners: dict[int, FrameRunner] = {}
    for n in sorted(thread_counts):
        compiled = core.compile_model(model, "CPU", openvino_config(core, n))
        runners[n] = _openvino_frame_runner(compiled.create_infer_request())
    return AdaptiveThreads(runners, onnx=onnx)


def onnx_engine(onnx: bytes, thread_counts: tuple[int, ...]) -> AdaptiveThreads:
    """ONNX Runtime's CPU provider on ONNX bytes, one session per thread count."""
    import onnxruntime as ort

    runners: dict[int, FrameRunner] = {}
    for n in sorted(thread_counts):
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = n
        opts.inter_op_num_threads = 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        # No busy-waiting between frames: spinning workers steal the core from the rest of
        # the process (GUI, torch) and, on a loaded machine, were slower (18.3 vs 14.8 ms).
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        session = ort.InferenceSession(onnx, opts, providers=["CPUExecutionProvider"])
        name = session.get_inputs()[0].name
        runners[n] = lambda x, s=session, k=name: s.run(None, {k: x})[0][0, 0]
    return AdaptiveThreads(runners, onnx=onnx)


def open_engine(backend: Backend, onnx: bytes, thread_counts: tuple[int, ...]) -> AdaptiveThreads:
    """The runner of an ONNX back-end on ``onnx``."""
    if backend is Backend.OPENVINO_INT8:
        return openvino_engine(onnx, thread_counts)
    if backend in (Backend.ONNX_INT8, Backend.ONNX_FP32):
        return onnx_engine(onnx, thread_counts)
    raise SegmentationError(f"back-end {backend.value} does not run ONNX bytes")


def probe_difference(runner: Runner, probe: np.ndarray, reference: np.ndarray) -> float:
    """Mean |Δp| of ``runner`` on ``probe`` against the eager fp32 ``reference``."""
    return float(np.abs(runner(probe) - reference).mean())


# --------------------------------------------------------------------------------------
# Warm start: records of verified weights and validated engines
# --------------------------------------------------------------------------------------


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, hex."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def array_sha256(a: np.ndarray) -> str:
    """SHA-256 of an array's dtype, shape and bytes, hex."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _runtime_versions() -> str:
    from app import __version__

    out = [f"venibot={__version__}"]
    for dist in ("openvino", "onnxruntime"):
        try:
            out.append(f"{dist}={importlib.metadata.version(dist)}")
        except importlib.metadata.PackageNotFoundError:
            out.append(f"{dist}=none")
    return ",".join(out)


def thread_setting(threads: int | None) -> str:
    """What decides the engines' thread counts: the argument, OpenMP's variable, the CPUs."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cpus = os.cpu_count() or 1
    return f"threads={threads}|omp={os.environ.get('OMP_NUM_THREADS', '')}|cpus={cpus}"


def engine_key(
    weights_sha256: str, role: str, backend: str, field_of_view: str, calibration_sha256: str, threads: str
) -> str:
    """Cache key of the engine a segmenter with these settings builds (hex, 24 characters)."""
    text = "|".join(
        [RECORD_VERSION, RECIPE_VERSION, weights_sha256, role, backend, field_of_view, calibration_sha256, threads]
    )
    return hashlib.sha256(f"{text}|{_runtime_versions()}".encode()).hexdigest()[:24]


@dataclass(frozen=True)
class EngineRecord:
    """A validated engine: the back-end, its threads, its ONNX bytes and its probe check."""

    backend: Backend
    thread_counts: tuple[int, ...]
    onnx: bytes
    probe: np.ndarray  # (N, 1, 64, 64) float32, the network's input
    reference: np.ndarray  # (N, 64, 64) float32, eager fp32 probabilities on it

    def __post_init__(self) -> None:
        if self.backend not in ONNX_BACKENDS:
            raise SegmentationError(f"no engine record for back-end {self.backend.value}")
        if self.probe.ndim != 4 or self.reference.shape != (self.probe.shape[0], *self.probe.shape[2:]):
            raise SegmentationError(f"probe {self.probe.shape} and reference {self.reference.shape} do not match")


def _engine_path(cache_dir: Path, key: str) -> Path:
    return Path(cache_dir) / f"segmentation-engine-{key}.npz"


def _weights_path(cache_dir: Path, sha256: str) -> Path:
    return Path(cache_dir) / f"segmentation-weights-{sha256}.json"


def _write_atomic(path: Path, write: Callable[[Path], None]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    try:
        write(tmp)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def _onnx_file(cache_dir: Path, onnx: bytes) -> str:
    """Name of a cached ONNX file holding ``onnx``: the build's own, else one written now."""
    sha256 = hashlib.sha256(onnx).hexdigest()
    for path in sorted(Path(cache_dir).glob(CACHE_PATTERNS[1])):
        try:
            if path.stat().st_size == len(onnx) and file_sha256(path) == sha256:
                touch(path)
                return path.name
        except OSError:
            continue
    path = Path(cache_dir) / f"segmentation-onnx-engine-{sha256[:24]}.onnx"
    _write_atomic(path, lambda tmp: tmp.write_bytes(onnx))
    return path.name


def save_engine(cache_dir: Path, key: str, record: EngineRecord) -> None:
    """Write ``record`` under ``key``; an unwritable cache is logged and skipped.

    The ONNX bytes are not copied into the record: it names the cached ONNX file that holds
    them (the one the build wrote, else a new one) and their SHA-256.
    """
    try:
        meta = {
            "record_version": RECORD_VERSION,
            "backend": record.backend.value,
            "thread_counts": list(record.thread_counts),
            "onnx_file": _onnx_file(cache_dir, record.onnx),
            "onnx_sha256": hashlib.sha256(record.onnx).hexdigest(),
        }

        def write(tmp: Path) -> None:
            with tmp.open("wb") as fh:
                np.savez(
                    fh,
                    meta=np.array(json.dumps(meta)),
                    probe=np.ascontiguousarray(record.probe, np.float32),
                    reference=np.ascontiguousarray(record.reference, np.float32),
                )

        _write_atomic(_engine_path(cache_dir, key), write)
    except OSError as exc:
        log.info("cannot write the engine record in %s (%s); the next start builds again", cache_dir, exc)
        return
    prune_cache(cache_dir)


def _read_onnx(cache_dir: Path, meta: dict) -> bytes:
    name = str(meta.get("onnx_file", ""))
    if Path(name).name != name or not Path(name).match(CACHE_PATTERNS[1]):
        raise ValueError(f"ONNX file name {name!r} is not a cache file's")
    path = Path(cache_dir) / name
    try:
        onnx = path.read_bytes()
    except FileNotFoundError:
        raise ValueError(f"its ONNX file {name} is no longer in the cache") from None
    if hashlib.sha256(onnx).hexdigest() != meta.get("onnx_sha256"):
        # Damaged: delete it, or the rebuild would find it in the model cache and run it.
        with contextlib.suppress(OSError):
            path.unlink()
        raise ValueError(f"the bytes of {name} do not match their recorded hash (file deleted)")
    touch(path)
    return onnx


def load_engine(cache_dir: Path, key: str) -> EngineRecord | None:
    """The record under ``key`` with its ONNX bytes, or None (absent, unreadable, inconsistent: logged)."""
    path = _engine_path(cache_dir, key)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            probe, reference = np.asarray(data["probe"], np.float32), np.asarray(data["reference"], np.float32)
        if meta.get("record_version") != RECORD_VERSION:
            raise ValueError(f"record version {meta.get('record_version')!r}")
        onnx = _read_onnx(cache_dir, meta)
        touch(path)
        return EngineRecord(
            backend=Backend(meta["backend"]),
            thread_counts=tuple(int(n) for n in meta["thread_counts"]),
            onnx=onnx,
            probe=probe,
            reference=reference,
        )
    except (OSError, EOFError, zipfile.BadZipFile, ValueError, KeyError, TypeError, SegmentationError) as exc:
        log.warning("engine record %s unusable (%s); building the engine again", path, exc)
        return None


def save_weights_info(cache_dir: Path, sha256: str, info) -> None:
    """Record that the file hashing to ``sha256`` was verified and says ``info`` (a WeightsInfo)."""
    doc = {
        "record_version": WEIGHTS_RECORD_VERSION,
        "architecture": info.architecture,
        "architecture_version": info.architecture_version,
        "dtype": info.dtype,
        "roles": list(info.roles),
        "primary": info.primary,
        "info": info.info,
    }
    try:
        _write_atomic(_weights_path(cache_dir, sha256), lambda tmp: tmp.write_text(json.dumps(doc, sort_keys=True)))
    except (OSError, TypeError, ValueError) as exc:
        log.info("cannot write the weights record in %s (%s)", cache_dir, exc)


def load_weights_info(cache_dir: Path, sha256: str, path: str | Path):
    """The WeightsInfo recorded for the bytes ``sha256`` (read from ``path``), or None."""
    from app.segmentation.architecture import ARCHITECTURE, ARCHITECTURE_VERSION
    from app.segmentation.weights import WeightsInfo

    record = _weights_path(cache_dir, sha256)
    if not record.is_file():
        return None
    try:
        doc = json.loads(record.read_text())
        touch(record)
        if doc.get("record_version") != WEIGHTS_RECORD_VERSION:
            raise ValueError(f"record version {doc.get('record_version')!r}")
        if doc["architecture"] != ARCHITECTURE or doc["architecture_version"] != str(ARCHITECTURE_VERSION):
            return None  # verified for another version of this program: verify again
        if not isinstance(doc["info"], dict):
            raise ValueError("info is not a mapping")
        return WeightsInfo(
            path=str(path),
            architecture=doc["architecture"],
            architecture_version=doc["architecture_version"],
            dtype=doc["dtype"],
            roles=tuple(doc["roles"]),
            primary=doc["primary"],
            info=doc["info"],
        )
    except (OSError, ValueError, KeyError, TypeError) as exc:
        log.warning("weights record %s unusable (%s); verifying the file again", record, exc)
        return None
