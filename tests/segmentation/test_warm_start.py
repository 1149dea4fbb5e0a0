"""Warm start: a segmenter reopens its verified weights and validated engine without torch."""

import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from app.errors import WeightsError
from app.paths import ROOT
from app.segmentation import engines
from app.segmentation.inference import Segmenter, simulated_calibration_frames
from app.segmentation.model import build_model
from app.segmentation.startup import START_STAGES, StartProgress
from app.segmentation.view import resize_matrix
from app.segmentation.weights import save_weights

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def calibration():
    return simulated_calibration_frames(8, seed=21)


@pytest.fixture(scope="module")
def frames():
    return simulated_calibration_frames(6, seed=22)


@pytest.fixture(scope="module")
def built(tmp_path_factory, calibration, frames):
    """Weights, a cache filled by one cold start, and that start's probabilities on ``frames``."""
    torch.manual_seed(5)
    folder = tmp_path_factory.mktemp("warm")
    weights = save_weights(folder / "w.safetensors", {"teacher": build_model(), "student": build_model()})
    cache = folder / "cache"
    seg = Segmenter(weights, cache_dir=cache, calibration_frames=calibration, uncertainty=True)
    assert not seg.warm_start
    probs = np.stack([seg.segment(f).probability for f in frames])
    return weights, cache, seg.backend, probs


def _copy_cache(built, tmp_path) -> Path:
    cache = tmp_path / "cache"
    shutil.copytree(built[1], cache)
    return cache


def _run_fresh(script: str) -> dict:
    """Run ``script`` in a fresh Python process; the JSON object it prints last."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _tampered(weights: Path, out: Path) -> Path:
    data = bytearray(weights.read_bytes())
    data[-100] ^= 0xFF  # a byte of tensor data
    out.write_bytes(bytes(data))
    return out


def _only_engine_record(cache: Path) -> list[Path]:
    return sorted(cache.glob("segmentation-engine-*.npz"))


def test_a_second_process_opens_the_engine_without_torch(built, calibration, frames, tmp_path):
    weights, cache, backend, probs = built
    np.save(tmp_path / "calibration.npy", calibration)
    np.save(tmp_path / "frames.npy", frames)
    script = (
        "import json, sys, numpy as np\n"
        "from app.segmentation.inference import Segmenter\n"
        f"seg = Segmenter({str(weights)!r}, cache_dir={str(cache)!r}, uncertainty=True,\n"
        f"                calibration_frames=np.load({str(tmp_path / 'calibration.npy')!r}))\n"
        f"probs = np.stack([seg.segment(f).probability for f in np.load({str(tmp_path / 'frames.npy')!r})])\n"
        f"np.save({str(tmp_path / 'warm.npy')!r}, probs)\n"
        "print(json.dumps({'torch': 'torch' in sys.modules, 'warm': seg.warm_start, 'backend': seg.backend.value,\n"
        "                  'partner': seg.partner_role}))\n"
    )
    report = _run_fresh(script)
    assert report == {"torch": False, "warm": True, "backend": backend.value, "partner": "student"}
    # The same ONNX bytes on the same CPU: the same probabilities up to float rounding.
    assert np.abs(np.load(tmp_path / "warm.npy") - probs).max() < 1e-3


def test_the_first_start_builds_in_a_child_and_never_imports_torch(built, calibration, tmp_path):
    weights, _, backend, _ = built
    np.save(tmp_path / "calibration.npy", calibration)
    tampered = _tampered(weights, tmp_path / "tampered.safetensors")
    cache = tmp_path / "fresh-cache"
    script = (
        "import json, sys, numpy as np\n"
        "from app.errors import WeightsError\n"
        "from app.segmentation.inference import Segmenter\n"
        f"calibration = np.load({str(tmp_path / 'calibration.npy')!r})\n"
        "stages = []\n"
        f"seg = Segmenter({str(weights)!r}, cache_dir={str(cache)!r}, calibration_frames=calibration,\n"
        "                on_start=lambda p: stages.append(p.stage))\n"
        "report = {'torch': 'torch' in sys.modules, 'warm': seg.warm_start, 'backend': seg.backend.value,\n"
        "          'stages': stages}\n"
        "try:\n"
        f"    Segmenter({str(tampered)!r}, cache_dir={str(cache)!r}, calibration_frames=calibration)\n"
        "except WeightsError as exc:\n"
        "    report['refused'] = str(exc)\n"
        "print(json.dumps(report))\n"
    )
    report = _run_fresh(script)
    assert "tampered" in report.pop("refused", "")  # the child failed; the checks here refused the file
    assert report == {
        "torch": False, "warm": False, "backend": backend.value, "stages": ["open", "build_child", "ready"]
    }  # fmt: skip
    assert len(_only_engine_record(cache)) == 1 and len(list(cache.glob("segmentation-weights-*.json"))) == 1


def test_a_child_that_cannot_start_leaves_the_build_to_this_process(built, calibration, tmp_path):
    weights, _, backend, _ = built
    np.save(tmp_path / "calibration.npy", calibration)
    cache = tmp_path / "fresh-cache"
    script = (
        "import json, sys, numpy as np\n"
        "from app.segmentation.inference import Segmenter\n"
        "sys.executable = '/nonexistent/python'  # no child can start\n"
        f"seg = Segmenter({str(weights)!r}, cache_dir={str(cache)!r},\n"
        f"                calibration_frames=np.load({str(tmp_path / 'calibration.npy')!r}))\n"
        "print(json.dumps({'torch': 'torch' in sys.modules, 'warm': seg.warm_start, 'backend': seg.backend.value}))\n"
    )
    assert _run_fresh(script) == {"torch": True, "warm": False, "backend": backend.value}
    assert len(_only_engine_record(cache)) == 1  # built and recorded in that process


def test_the_start_up_reports_its_steps(built, calibration, tmp_path):
    weights = built[0]
    warm: list[StartProgress] = []
    Segmenter(weights, cache_dir=_copy_cache(built, tmp_path), calibration_frames=calibration, on_start=warm.append)
    assert [p.stage for p in warm] == ["open", "ready"] and "warm start" in warm[-1].message
    cold: list[StartProgress] = []
    Segmenter(weights, cache_dir=tmp_path / "fresh", calibration_frames=calibration, on_start=cold.append)
    assert [p.stage for p in cold] == ["open", "build", "ready"]  # torch is loaded here: no child
    assert {p.stage for p in warm + cold} <= set(START_STAGES)
    assert all(a.elapsed_s <= b.elapsed_s for a, b in zip(cold, cold[1:], strict=False))
    assert "w.safetensors" in cold[1].message

    def broken_view(progress: StartProgress) -> None:
        raise RuntimeError("a view that fails")

    seg = Segmenter(weights, cache_dir=tmp_path / "fresh", calibration_frames=calibration, on_start=broken_view)
    assert seg.warm_start  # a failing callback never stops the start-up


def test_a_tampered_weights_file_is_still_refused(built, calibration, tmp_path):
    weights, _, _, _ = built
    cache = _copy_cache(built, tmp_path)
    bad = _tampered(weights, tmp_path / "w.safetensors")
    with pytest.raises(WeightsError, match="tampered"):
        Segmenter(bad, cache_dir=cache, calibration_frames=calibration)


def test_a_warm_start_keeps_the_file_checks_on_roles_and_view(built, calibration):
    weights, cache, _, _ = built
    with pytest.raises(WeightsError, match="no role 'model'"):
        Segmenter(weights, cache_dir=cache, calibration_frames=calibration, role="model")
    seg = Segmenter(weights, cache_dir=cache, calibration_frames=calibration, role="teacher")
    assert seg.warm_start and seg.role == "teacher" and seg.partner_role is None


def _record_meta(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as data:
        return json.loads(str(data["meta"]))


def test_an_engine_record_names_the_cached_onnx_file_instead_of_copying_it(built):
    _, cache, _, _ = built
    records = _only_engine_record(cache)
    assert len(records) == 2  # teacher and student
    named = set()
    for path in records:
        with np.load(path, allow_pickle=False) as data:
            assert sorted(data.files) == ["meta", "probe", "reference"]
        meta = _record_meta(path)
        onnx = cache / meta["onnx_file"]
        assert engines.file_sha256(onnx) == meta["onnx_sha256"]
        assert path.stat().st_size < onnx.stat().st_size / 4
        named.add(onnx.name)
    # The build's own cached models, one per role: no second copy of either was written.
    assert named == {p.name for p in cache.glob("segmentation-onnx-*.onnx")} and len(named) == 2


@pytest.mark.parametrize("damage", ["truncate", "reference", "onnx-deleted", "onnx-altered", "onnx-name"])
def test_a_damaged_engine_record_is_rebuilt(built, calibration, frames, tmp_path, damage, caplog):
    weights, _, backend, probs = built
    cache = _copy_cache(built, tmp_path)
    for path in _only_engine_record(cache):
        onnx = cache / _record_meta(path)["onnx_file"]
        if damage == "truncate":
            path.write_bytes(path.read_bytes()[:1000])
        elif damage == "onnx-deleted":  # pruned from the cache, or removed by hand
            onnx.unlink(missing_ok=True)
        elif damage == "onnx-altered":
            data = bytearray(onnx.read_bytes())
            data[len(data) // 2] ^= 0xFF
            onnx.write_bytes(bytes(data))
        else:  # a record whose engine no longer matches its eager reference, or names a file elsewhere
            with np.load(path) as data:
                arrays = dict(data)
            if damage == "reference":
                arrays["reference"] = 1.0 - arrays["reference"]
            else:
                meta = _record_meta(path) | {"onnx_file": f"../{onnx.name}"}
                arrays["meta"] = np.array(json.dumps(meta))
            with path.open("wb") as fh:
                np.savez(fh, **arrays)
    with caplog.at_level(logging.WARNING, logger="app.segmentation"):
        seg = Segmenter(weights, cache_dir=cache, calibration_frames=calibration, uncertainty=True)
    assert not seg.warm_start and seg.backend is backend
    assert "building the engine again" in caplog.text or "building it again" in caplog.text
    assert np.abs(np.stack([seg.segment(f).probability for f in frames]) - probs).max() < 1e-3
    again = Segmenter(weights, cache_dir=cache, calibration_frames=calibration, uncertainty=True)
    assert again.warm_start  # the rebuild wrote good records


def test_other_settings_do_not_reuse_the_engine(built, calibration, tmp_path):
    weights, _, _, _ = built
    cache = _copy_cache(built, tmp_path)
    other = Segmenter(weights, cache_dir=cache, calibration_frames=calibration[:4])
    centre = Segmenter(weights, cache_dir=cache, calibration_frames=calibration, field_of_view="centre")
    assert not other.warm_start and not centre.warm_start
    assert len(_only_engine_record(cache)) == 4  # teacher + student, and one new record each


def test_the_torch_backends_always_build(built, calibration):
    weights, cache, _, _ = built
    seg = Segmenter(weights, cache_dir=cache, backend="torch-fp32")
    assert not seg.warm_start and seg.backend is engines.Backend.TORCH_FP32


def test_an_unwritable_cache_is_skipped(built, calibration, tmp_path):
    weights, _, _, _ = built
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")
    seg = Segmenter(weights, cache_dir=blocker, calibration_frames=calibration)
    assert not seg.warm_start and seg.segment(calibration[0]).probability.shape == calibration[0].shape


@pytest.mark.parametrize("n_in", [1, 2, 7, 48, 63, 64, 65, 70, 80, 128, 256, 1000, 4096])
@pytest.mark.parametrize("n_out", [1, 64, 70, 200])
def test_resize_matrix_is_torch_antialiased_bilinear(n_in, n_out):
    eye = torch.eye(n_in, dtype=torch.float64)[None, None]
    expected = torch.nn.functional.interpolate(
        eye, size=(n_out, n_in), mode="bilinear", align_corners=False, antialias=True
    )[0, 0].numpy()
    assert np.abs(resize_matrix(n_in, n_out) - expected).max() < 1e-6


def test_the_cache_keeps_the_most_recently_used_files_of_each_kind(tmp_path):
    for kind, suffix in (("engine", "npz"), ("onnx", "onnx"), ("weights", "json")):
        for i in range(engines.MAX_CACHED_FILES + 3):
            path = tmp_path / f"segmentation-{kind}-{i:03d}.{suffix}"
            path.write_bytes(b"x")
            os.utime(path, (1_000_000 + i, 1_000_000 + i))
    engines.touch(tmp_path / "segmentation-engine-000.npz")  # the oldest, just used again
    (tmp_path / "other-file.txt").write_text("not ours")
    removed = engines.prune_cache(tmp_path)
    assert len(removed) == 9
    kept = {p.name for p in tmp_path.iterdir()}
    assert "segmentation-engine-000.npz" in kept and "segmentation-engine-001.npz" not in kept
    assert "segmentation-onnx-000.onnx" not in kept and "segmentation-onnx-018.onnx" in kept
    assert "other-file.txt" in kept
    for pattern in engines.CACHE_PATTERNS:
        assert len(list(tmp_path.glob(pattern))) == engines.MAX_CACHED_FILES


def test_a_warm_start_marks_its_records_as_used(built, calibration, tmp_path):
    weights, _, _, _ = built
    cache = _copy_cache(built, tmp_path)
    for path in cache.iterdir():
        os.utime(path, (1_000_000, 1_000_000))
    seg = Segmenter(weights, cache_dir=cache, calibration_frames=calibration, uncertainty=True)
    assert seg.warm_start
    used = [p for p in cache.iterdir() if p.stat().st_mtime > 1_000_000]
    assert sorted(p.name.split("-")[1] for p in used) == ["engine", "engine", "onnx", "onnx", "weights"]
