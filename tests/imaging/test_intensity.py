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
