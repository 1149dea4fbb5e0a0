"""Probe calibration: pixel <-> mm in us_image, probe_face and the base frame."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.errors import ConfigError, KinematicsError, UnreachableError
from app.kinematics import Kinematics, ProbeCalibration, load_probe_calibration

pixel = st.floats(0.0, 69.0, allow_nan=False)
pose = st.fixed_dictionaries(
    {
        1: st.floats(0.0, 100.0),
        2: st.floats(0.0, 100.0),
        3: st.floats(0.0, 100.0),
        4: st.floats(-90.0, 90.0),
    }
)


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics.load()


def test_shipped_calibration_is_the_st1c_transducer():
    cal = load_probe_calibration()
    assert (cal.width_px, cal.height_px) == (70, 70)
    assert cal.mm_per_px_x == pytest.approx(48 * 0.3 / 70)
    assert cal.mm_per_px_y == pytest.approx(80 * 0.3 / 70)
    centred = ProbeCalibration.centred()
    np.testing.assert_allclose(cal.probe_face_T_us_image, centred.probe_face_T_us_image, atol=1e-12)


def test_pixel_geometry_of_the_default_calibration():
    cal = load_probe_calibration()
    # the top-left pixel centre is half a pixel inside the image's corner; the beam is probe z
    np.testing.assert_allclose(cal.pixel_to_probe_mm(0, 0), [-7.2 + 0.5 * 14.4 / 70, 0.0, 0.5 * 24 / 70], atol=1e-12)
    np.testing.assert_allclose(
        cal.pixel_to_probe_mm(69, 69), [7.2 - 0.5 * 14.4 / 70, 0.0, 24 - 0.5 * 24 / 70], atol=1e-12
    )
    # 10 rows deeper = 10 * 0.343 mm along the beam; 10 columns = 10 * 0.206 mm along the array
    delta = cal.pixel_to_probe_mm(30, 40) - cal.pixel_to_probe_mm(20, 30)
    np.testing.assert_allclose(delta, [10 * 14.4 / 70, 0.0, 10 * 24 / 70], atol=1e-12)


@given(col=pixel, row=pixel)
def test_pixel_probe_round_trip(col, row):
    cal = load_probe_calibration()
    back_col, back_row, elevation = cal.probe_mm_to_pixel(cal.pixel_to_probe_mm(col, row))
    assert (back_col, back_row) == pytest.approx((col, row), abs=1e-9)
    assert elevation == pytest.approx(0.0, abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(col=pixel, row=pixel, pose=pose)
def test_pixel_base_round_trip(kin, col, row, pose):
    point = kin.pixel_to_base_mm(col, row, pose)
    back_col, back_row, elevation = kin.base_mm_to_pixel(point, pose)
    assert (back_col, back_row) == pytest.approx((col, row), abs=1e-9)
    assert elevation == pytest.approx(0.0, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(col=pixel, row=pixel, pose=pose)
def test_pixel_to_base_agrees_with_pinocchio_us_image_frame(kin, col, row, pose):
    """The closed-form chain equals Pinocchio's base_T_us_image applied to the pixel in mm."""
    base_T_img = kin.fk({**pose, 5: 0.0, 6: 0.0})["base_T_us_image"]
    x_mm, y_mm = kin.probe.pixel_to_image_mm(col, row)
    expected = (base_T_img @ np.array([x_mm * 1e-3, y_mm * 1e-3, 0.0, 1.0]))[:3] * 1e3
    np.testing.assert_allclose(kin.pixel_to_base_mm(col, row, pose), expected, atol=1e-9)


def test_a_custom_frame_size_changes_the_pitch(tmp_path):
    path = tmp_path / "probe.toml"
    path.write_text("[image]\nwidth_px = 128\nheight_px = 256\nwidth_mm = 38.4\nheight_mm = 40.0\n")
    cal = load_probe_calibration(path)
    assert cal.mm_per_px_x == pytest.approx(0.3)
    assert cal.mm_per_px_y == pytest.approx(40.0 / 256)
    np.testing.assert_allclose(cal.pixel_to_probe_mm(63.5, 0)[:2], [0.0, 0.0], atol=1e-12)  # centred default
    kin = Kinematics.load(probe_path=path)
    assert kin.needle_column_px() == pytest.approx(63.5)
    sol = kin.solve_puncture((63.5, 80.0), {1: 50, 2: 50, 3: 50, 4: 0})
    assert sol.depth_mm == pytest.approx(80.5 * 40.0 / 256)
    assert sol.tip_error_mm <= 0.01


def test_a_rotated_calibration_is_honoured(tmp_path):
    path = tmp_path / "probe.toml"
    path.write_text(
        "[image]\nwidth_px = 70\nheight_px = 70\nwidth_mm = 14.4\nheight_mm = 24.0\n"
        "[probe_face_T_us_image]\ntranslation_mm = [-7.0, 0.5, 0.2]\nrpy_deg = [90.0, 0.0, 2.0]\n"
    )
    kin = Kinematics.load(probe_path=path)
    pose = {1: 50.0, 2: 60.0, 3: 50.0, 4: 10.0}
    base_T_img = kin.fk({**pose, 5: 0.0, 6: 0.0})["base_T_us_image"]
    expected = (base_T_img @ np.array([20 * 14.4 / 70 * 1e-3, 30 * 24 / 70 * 1e-3, 0.0, 1.0]))[:3] * 1e3
    np.testing.assert_allclose(kin.pixel_to_base_mm(20, 30, pose), expected, atol=1e-9)
    # independently of the modified model: base_T_probe_face (from the URDF) @ the calibration
    face_T_img = kin.probe.probe_face_T_us_image.copy()
    face_T_img[:3, 3] *= 1e-3
    base_T_face = kin.fk({**pose, 5: 0.0, 6: 0.0})["base_T_probe_face"]
    np.testing.assert_allclose(base_T_face @ face_T_img, base_T_img, atol=1e-12)
    assert not np.allclose(base_T_img, Kinematics.load().fk({**pose, 5: 0.0, 6: 0.0})["base_T_us_image"])


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("[image\n", "malformed TOML"),
        ("x = 1\n", r"missing \[image\]"),
        ("[image]\nwidth_px = 70\nheight_px = 70\nwidth_mm = 14.4\n", "missing"),
        ("[image]\nwidth_px = 70.5\nheight_px = 70\nwidth_mm = 14.4\nheight_mm = 24\n", "width_px must be an integer"),
        ("[image]\nwidth_px = 0\nheight_px = 70\nwidth_mm = 14.4\nheight_mm = 24\n", r"\[image\]"),
        ("[image]\nwidth_px = 70\nheight_px = 70\nwidth_mm = nan\nheight_mm = 24\n", "width_mm must be a positive"),
        ("[image]\nwidth_px = 70\nheight_px = 70\nwidth_mm = 14.4\nheight_mm = 24\nfoo = 1\n", "unknown keys"),
        (
            "[image]\nwidth_px = 70\nheight_px = 70\nwidth_mm = 14.4\nheight_mm = 24\n"
            "[probe_face_T_us_image]\ntranslation_mm = [1, 2]\nrpy_deg = [0, 0, 0]\n",
            "translation_mm must be 3 finite numbers",
        ),
        (
            "[image]\nwidth_px = 70\nheight_px = 70\nwidth_mm = 14.4\nheight_mm = 24\n"
            "[probe_face_T_us_image]\ntranslation_mm = [1, 2, 3]\n",
            "exactly translation_mm and rpy_deg",
        ),
    ],
)
def test_bad_probe_toml_names_the_file(tmp_path, text, fragment):
    path = tmp_path / "probe.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=fragment) as info:
        load_probe_calibration(path)
    assert info.value.path == str(path)


def test_check_pixel():
    cal = load_probe_calibration()
    cal.check_pixel(0, 69)
    with pytest.raises(UnreachableError, match="outside the 70 x 70 image") as info:
        cal.check_pixel(70.0, 3)
    assert info.value.reason == "outside_image"
    with pytest.raises(KinematicsError, match="not finite"):
        cal.check_pixel(math.nan, 3)
