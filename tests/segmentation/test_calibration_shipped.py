"""The shipped int8 calibration frames: what the engine quantises from by default.

Regenerate them only when the simulator or the calibration recipe changes::

    .venv/bin/python tests/segmentation/test_calibration_shipped.py --write
"""

import logging
import sys

import numpy as np
import pytest

from app.segmentation import inference
from app.segmentation.inference import (
    CALIBRATION_FILE,
    CALIBRATION_FRAMES,
    default_calibration_frames,
    simulated_calibration_frames,
)


def test_the_shipped_frames_are_the_simulators_calibration_set():
    shipped = default_calibration_frames()
    assert shipped.shape == (CALIBRATION_FRAMES, 70, 70) and shipped.dtype == np.uint8
    # The simulator's floats differ a little between CPUs (AVX2 / AVX-512): grey levels may
    # differ by a level or two here and there, and a float near a threshold may change a
    # frame or two outright; a changed simulator differs in every frame.
    fresh = simulated_calibration_frames()
    close = (np.abs(shipped.astype(int) - fresh.astype(int)) <= 2).mean(axis=(1, 2))
    alike = float((close > 0.99).mean())
    assert alike >= 0.9, f"only {alike:.0%} of the frames match a fresh simulation: regenerate (--write)"


def test_a_segmenter_quantises_from_the_shipped_frames_without_simulating(monkeypatch, tmp_path):
    pytest.importorskip("onnxruntime")

    def refuse(*args, **kwargs):
        raise AssertionError("the default calibration simulated frames")

    monkeypatch.setattr(inference, "simulated_calibration_frames", refuse)
    seg = inference.Segmenter(backend="onnx-int8", cache_dir=tmp_path)
    assert seg.backend.value == "onnx-int8"


def test_a_missing_file_is_logged_and_simulated_instead(monkeypatch, tmp_path, caplog):
    monkeypatch.setattr(inference, "CALIBRATION_FILE", tmp_path / "gone.npz")
    monkeypatch.setattr(inference, "simulated_calibration_frames", lambda: np.zeros((2, 70, 70), np.uint8))
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with caplog.at_level(logging.WARNING, logger="app.segmentation.inference"):
        assert default_calibration_frames().shape == (2, 70, 70)
        monkeypatch.setattr(inference, "CALIBRATION_FILE", tmp_path / "bad.npz")
        assert default_calibration_frames().shape == (2, 70, 70)
    assert caplog.text.count("simulating them") == 2


if __name__ == "__main__" and "--write" in sys.argv:
    frames = simulated_calibration_frames()
    np.savez_compressed(CALIBRATION_FILE, frames=frames)
    print(f"wrote {CALIBRATION_FILE}: {frames.shape} {frames.dtype}")
