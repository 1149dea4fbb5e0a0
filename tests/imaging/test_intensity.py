"""Grey levels of any pixel type onto 0–255, stable over a stream."""

import numpy as np
import pytest

from app.imaging.intensity import IntensityMap


def test_uint8_and_float_0_255_pass_unchanged():
    m = IntensityMap()
    a = np.arange(256, dtype=np.uint8).reshape(16, 16)
    out, notes = m(a)
    assert out is a and notes == []
    f = a.astype(np.float32)
    out, notes = m(f)
    np.testing.assert_array_equal(out, f)
    assert notes == []


def test_float_envelope_in_0_1_is_scaled_by_255():
    out, notes = IntensityMap()(np.array([[0.0, 0.5, 1.0]]))
    np.testing.assert_allclose(out, [[0.0, 127.5, 255.0]])
    assert [n.key for n in notes] == ["float(0.0, 1.0)"]


def test_decibel_frames_keep_the_first_range_and_widen_only():
    m = IntensityMap()
    first, _ = m(np.array([[-60.0, -30.0, 0.0]]))
    np.testing.assert_allclose(first, [[0.0, 127.5, 255.0]])
    same, _ = m(np.array([[-45.0, -15.0]]))  # inside the range: mapped the same way, no flicker
    np.testing.assert_allclose(same, [[63.75, 191.25]])
    wider, notes = m(np.array([[-80.0, 0.0]]))
    assert m.float_range == (-80.0, 0.0) and "[-80, 0]" in notes[0].message
    np.testing.assert_allclose(wider, [[0.0, 255.0]])


@pytest.mark.parametrize("bits", [10, 12, 16])
def test_wide_integers_scale_by_their_bit_depth(bits):
    full = 2**bits - 1
    out, notes = IntensityMap()(np.array([[0, full // 2, full]], np.uint16))
    np.testing.assert_allclose(out, [[0.0, 255.0 * (full // 2) / full, 255.0]], rtol=1e-6)
    assert notes[-1].message.endswith(f"full scale {full}")


def test_nan_pixels_stay_nan_and_do_not_set_the_range():
    m = IntensityMap()
    out, _ = m(np.array([[np.nan, 0.2, 1.0]]))
    assert np.isnan(out[0, 0]) and out[0, 2] == pytest.approx(255.0)
    assert m.float_range == (0.0, 1.0)
    out, _ = m(np.full((2, 2), np.nan))  # nothing finite: passed through for the caller to refuse
    assert np.isnan(out).all()


def test_calibrate_fixes_the_range_from_a_whole_file():
    m = IntensityMap()
    m.calibrate(np.array([[[0.0, 0.1]], [[0.3, 0.9]]]))
    out, _ = m(np.array([[0.1]]))  # one dark frame alone would have set its own range
    assert out[0, 0] == pytest.approx(25.5)


def test_non_numeric_pixels_raise_type_error():
    with pytest.raises(TypeError, match="unsupported pixel type"):
        IntensityMap()(np.array([["a"]]))


def _sim_frames(n: int = 3) -> np.ndarray:
    from app.imaging.anatomy import Volunteer
    from app.imaging.simulator import ForearmSimulator, ProbeGeometry, ScanState

    sim = ForearmSimulator(Volunteer.sample(0, 1), ProbeGeometry())
    return np.stack([sim.render(ScanState(time_s=0.1 * k)).image for k in range(n)])


def _linear(grey: np.ndarray, db: float) -> np.ndarray:
    """Log-compressed grey levels (``db`` dB onto 0-255) back to a linear envelope, peak 1."""
    return (10.0 ** ((grey.astype(np.float64) / 255.0 - 1.0) * db / 20.0)).astype(np.float32)


def test_a_linear_envelope_is_log_compressed_back_to_its_grey_levels(tmp_path, caplog):
    from app.errors import SourceError
    from app.imaging.sources import open_source

    grey = _sim_frames()
    grey[0, 0, 0] = 255  # the peak is 0 dB
    np.save(tmp_path / "envelope.npy", _linear(grey, 55.0) * 3e-4)  # any units: the peak sets 0 dB
    with open_source(f"{tmp_path / 'envelope.npy'}?envelope_db=55", fps=0) as src:
        got = np.stack([f.image for f in src])
    assert np.abs(got.astype(int) - grey).max() <= 1
    with caplog.at_level("WARNING"), open_source(tmp_path / "envelope.npy", fps=0) as src:
        plain = np.stack([f.image for f in src])  # unchanged without the option: only a hint
    assert "linear envelope" in caplog.text and "?envelope_db=60" in caplog.text
    assert plain.mean() < 0.5 * grey.mean()
    caplog.clear()
    np.save(tmp_path / "bmode.npy", grey.astype(np.float32) / 255.0)  # log-compressed, stored as floats
    with caplog.at_level("WARNING"), open_source(tmp_path / "bmode.npy", fps=0) as src:
        np.testing.assert_array_equal(np.stack([f.image for f in src]), grey)
    assert "linear envelope" not in caplog.text
    for bad in ("0", "abc", "500"):
        with pytest.raises(SourceError, match="envelope_db"):
            open_source(f"{tmp_path / 'envelope.npy'}?envelope_db={bad}", fps=0)


def test_envelope_compression_clips_below_its_range_and_notes_negative_values():
    m = IntensityMap(envelope_db=40.0)
    out, notes = m(np.array([[1.0, 0.1, 0.01, 1e-4, -0.5]]))
    np.testing.assert_allclose(out, [[255.0, 127.5, 0.0, 0.0, 0.0]], atol=1e-3)
    assert {n.key for n in notes} == {"envelope", "envelope-negative"}
    later, _ = m(np.array([[2.0, 1.0]]))  # a brighter frame widens the peak, as the other maps widen
    np.testing.assert_allclose(later, [[255.0, 255.0 * (1 - 20 * np.log10(2) / 40)]], atol=1e-3)


def test_dataset_import_log_compresses_envelope_stacks_and_images(tmp_path):
    import cv2

    from app.cli import main
    from app.imaging.dataset import load_dataset

    grey = _sim_frames(2)
    grey[:, 0, 0] = 255
    root = tmp_path / "lab"
    (root / "v1").mkdir(parents=True)
    envelope = _linear(grey, 60.0)
    assert cv2.imwritemulti(str(root / "v1" / "a_sweep.tif"), list(envelope))  # 32-bit float pages
    assert cv2.imwrite(str(root / "v1" / "b_still.tif"), envelope[0])
    assert main(["dataset", "import", str(root), "--out", str(tmp_path / "d.npz"), "--envelope-db", "60"]) == 0
    d = load_dataset(tmp_path / "d.npz")
    assert len(d) == 3  # in file-name order: the sweep's two pages, then the still
    assert np.abs(d.frames.astype(int) - grey[[0, 1, 0]]).max() <= 1


def _smooth_envelope(grey: np.ndarray, db: float, samples_per_row: int = 8) -> np.ndarray:
    """A band-limited envelope, ``samples_per_row`` samples down each image row, peak 1000."""
    from scipy.ndimage import gaussian_filter1d

    fine = np.repeat(_linear(grey, db).astype(np.float64), samples_per_row, axis=-2)
    return gaussian_filter1d(fine, 1.5, axis=-2) * 1000.0


def test_rf_samples_give_their_envelope_log_compressed(tmp_path, caplog):
    from app.errors import SourceError
    from app.imaging.sources import open_source

    grey = _sim_frames(2)
    envelope = _smooth_envelope(grey, 60.0)  # (2, 560, 70): 560 samples down each of 70 scan lines
    carrier = np.cos(2 * np.pi * 0.25 * np.arange(envelope.shape[1]))[None, :, None]
    np.save(tmp_path / "rf.npy", (envelope * carrier).astype(np.float32))
    np.save(tmp_path / "envelope.npy", envelope.astype(np.float32))
    with caplog.at_level("WARNING"), open_source(tmp_path / "rf.npy", fps=0) as src:
        next(iter(src))
    assert "as RF samples are" in caplog.text and "?rf=1" in caplog.text
    with open_source(f"{tmp_path / 'rf.npy'}?rf=1", fps=0) as src:  # 60 dB by default
        got = np.stack([f.image for f in src]).astype(float)
    with open_source(f"{tmp_path / 'envelope.npy'}?envelope_db=60", fps=0) as src:
        truth = np.stack([f.image for f in src]).astype(float)
    assert got.shape == grey.shape
    error = np.abs(got - truth)  # the envelope recovered from the RF, through the same compression
    assert error.mean() < 0.5 and np.percentile(error, 99) <= 3
    assert np.corrcoef(truth.ravel(), grey.ravel())[0, 1] > 0.9  # and that is the frame, blurred by the band limit
    with open_source(f"{tmp_path / 'rf.npy'}?rf=1&envelope_db=40", fps=0) as src:  # a narrower range: darker
        assert np.stack([f.image for f in src]).mean() < got.mean() - 20
    for bad in ("rf=maybe", "rf=1&envelope_db=0"):
        with pytest.raises(SourceError):
            open_source(f"{tmp_path / 'rf.npy'}?{bad}", fps=0)
    caplog.clear()
    with caplog.at_level("WARNING"), open_source(f"{tmp_path / 'rf.npy'}", fps=0, envelope_db=60) as src:
        next(iter(src))  # an envelope is non-negative: RF given as an envelope is said
    assert "RF data needs its envelope" in caplog.text


def test_decibel_frames_are_not_taken_for_rf_or_an_envelope(caplog):
    m = IntensityMap()
    frame = -60.0 * np.random.default_rng(0).random((70, 70))  # dB under the peak
    with caplog.at_level("WARNING"):
        _, notes = m(frame)
    assert [n.key[:5] for n in notes] == ["float"]  # mapped from its range, with no hint
