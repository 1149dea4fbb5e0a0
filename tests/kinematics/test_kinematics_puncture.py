"""Closed-form puncture IK: FK-verified tip accuracy and typed errors for unreachable targets."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.errors import KinematicsError, UnreachableError
from app.kinematics import TIP_TOLERANCE_MM, Kinematics, PunctureSolution

POSE = {1: 50.0, 2: 60.0, 3: 50.0, 4: 0.0}


@pytest.fixture(scope="module")
def kin() -> Kinematics:
    return Kinematics.load()


def _tip_error_mm(kin: Kinematics, sol: PunctureSolution) -> float:
    """Independent check: Pinocchio FK of the solution vs the pixel mapped through base_T_us_image."""
    poses = kin.fk(sol.positions)
    tip_mm = poses["base_T_needle_tip"][:3, 3] * 1e3
    return float(np.linalg.norm(tip_mm - np.asarray(sol.target_base_mm)))


def _random_pose(rng, margin_mm: float = 0.0) -> dict[int, float]:
    return {
        1: rng.uniform(margin_mm, 100.0 - margin_mm),
        2: rng.uniform(0.0, 100.0),
        3: rng.uniform(margin_mm, 100.0 - margin_mm),
        4: rng.uniform(-90.0, 90.0),
    }


def test_geometry_reaches_vein_depths_on_the_centre_column(kin):
    assert kin.needle_column_px() == pytest.approx(34.5)  # the centre of a 70-column frame
    first, last = kin.reachable_rows()
    depth_of = lambda row: (row + 0.5) * 24.0 / 70  # noqa: E731 - depth below the face, mm
    assert depth_of(first) <= 1.0 and depth_of(last) >= 15.0, (depth_of(first), depth_of(last))
    # at axis 6 = 0 the tip is retracted above the face and behind the image plane
    home = kin.fk({**POSE, 5: 0.0, 6: 0.0})
    face_T_tip = np.linalg.inv(home["base_T_probe_face"]) @ home["base_T_needle_tip"]
    assert face_T_tip[2, 3] < 0  # probe_face z points into tissue: negative = above the skin
    assert abs(face_T_tip[1, 3]) > 0.005  # out of the image plane by more than 5 mm


def test_1000_random_centroids_on_the_needle_column(kin):
    rng = np.random.default_rng(2026)
    col = kin.needle_column_px()
    first, last = kin.reachable_rows()
    worst = 0.0
    for _ in range(1000):
        pose = _random_pose(rng)
        sol = kin.solve_puncture((col, rng.uniform(first, last)), pose)
        err = _tip_error_mm(kin, sol)
        assert err == pytest.approx(sol.tip_error_mm, abs=1e-9)
        assert not sol.corrected and set(sol.targets_mm) == {5, 6}
        assert {a: sol.positions[a] for a in (1, 2, 3, 4)} == pose  # the positioning unit stays
        worst = max(worst, err)
    assert worst <= TIP_TOLERANCE_MM


def test_1000_random_pixels_with_lateral_correction(kin):
    rng = np.random.default_rng(17)
    first, last = kin.reachable_rows()
    worst = 0.0
    for _ in range(1000):
        # a margin of 8 mm keeps the axis-1/3 correction (at most 7.2 mm) inside travel
        pose = _random_pose(rng, margin_mm=8.0)
        centroid = (rng.uniform(0.0, 69.0), rng.uniform(first, last))
        world = kin.pixel_to_base_mm(*centroid, pose)
        sol = kin.solve_puncture(centroid, pose, correct_lateral=True)
        np.testing.assert_allclose(sol.target_base_mm, world, atol=1e-9)  # the world target stays fixed
        err = _tip_error_mm(kin, sol)
        worst = max(worst, err)
        assert sol.positions[2] == pose[2] and sol.positions[4] == pose[4]
        if abs(sol.lateral_offset_mm) > kin.lateral_tolerance_mm:
            assert sol.corrected and set(sol.targets_mm) == {1, 3, 5, 6}
            # with yaw the correction runs along the needle-plane normal (cos, sin) of yaw
            th = math.radians(pose[4])
            move = np.array([sol.positions[1] - pose[1], sol.positions[3] - pose[3]])
            np.testing.assert_allclose(move, sol.lateral_offset_mm * np.array([math.cos(th), math.sin(th)]), atol=1e-9)
    assert worst <= TIP_TOLERANCE_MM


@settings(max_examples=200, deadline=None)
@given(
    q=st.fixed_dictionaries(
        {
            1: st.floats(0, 100),
            2: st.floats(0, 100),
            3: st.floats(0, 100),
            4: st.floats(-90, 90),
            5: st.floats(0, 50),
            6: st.floats(0, 60),
        }
    )
)
def test_fk_then_ik_round_trip(kin, q):
    """IK of the FK tip of any configuration gives back its axis-5/6 positions."""
    tip_mm = kin.fk(q)["base_T_needle_tip"][:3, 3] * 1e3
    sol = kin.solve_point(tip_mm, q)
    assert (sol.axis5_mm, sol.axis6_mm) == pytest.approx((q[5], q[6]), abs=1e-7)
    assert sol.tip_error_mm <= 1e-6


def test_solution_fields(kin):
    col = kin.needle_column_px()
    sol = kin.solve_puncture((col, 20.0), POSE)
    assert sol.depth_mm == pytest.approx(20.5 * 24 / 70)
    assert sol.lateral_offset_mm == pytest.approx(0.0, abs=1e-9)
    assert sol.verified and sol.centroid_px == (col, 20.0)
    # deeper centroid -> motor 5 further out (the needle line crosses the image plane lower)
    deeper = kin.solve_puncture((col, 30.0), POSE)
    assert deeper.axis5_mm > sol.axis5_mm and deeper.axis6_mm > sol.axis6_mm
    unverified = kin.solve_puncture((col, 20.0), POSE, verify=False)
    assert unverified.tip_error_mm is None and not unverified.verified
    assert kin.verify(unverified).tip_error_mm == pytest.approx(sol.tip_error_mm)
    d = sol.to_dict()
    assert d["targets_mm"].keys() == {"5", "6"} and d["tip_error_mm"] == sol.tip_error_mm


def test_lateral_offset_raises_with_the_axis_1_3_correction(kin):
    col = kin.needle_column_px()
    with pytest.raises(UnreachableError, match=r"\+2\.057 mm off the needle plane") as info:
        kin.solve_puncture((col + 10, 20.0), POSE)
    assert info.value.reason == "lateral_offset"
    assert "move axis 1 by +2.057 mm and axis 3 by +0.000 mm" in str(info.value)
    with pytest.raises(UnreachableError, match="move axis 1 by -0.000 mm and axis 3 by -2.057 mm"):
        kin.solve_puncture((col - 10, 20.0), {**POSE, 4: 90.0})
    # within the tolerance the centroid is solved without moving axes 1/3
    near = kin.solve_puncture((col + 0.02, 20.0), POSE)
    assert not near.corrected and near.tip_error_mm <= 0.005


@pytest.mark.parametrize(
    ("centroid", "pose", "exc", "reason", "axis", "fragment"),
    [
        ((34.5, 70.0), POSE, UnreachableError, "outside_image", None, "outside the 70 x 70 image"),
        ((-1.0, 20.0), POSE, UnreachableError, "outside_image", None, "outside the 70 x 70 image"),
        ((34.5, 60.0), POSE, UnreachableError, "axis_limit", 5, r"axis 5 target 6\d\.\d+ mm is outside travel 0–50"),
        ((math.nan, 20.0), POSE, KinematicsError, None, None, "not finite"),
        ((34.5, math.inf), POSE, KinematicsError, None, None, "not finite"),
        ((34.5, 20.0), {**POSE, 2: math.nan}, KinematicsError, None, None, "axis 2 current position nan"),
        ((34.5, 20.0), {**POSE, 4: 120.0}, KinematicsError, None, None, "axis 4 current position 120.0000 deg"),
        ((34.5, 20.0), {1: 50.0, 2: 60.0, 3: 50.0}, KinematicsError, None, None, "lacks axis 4"),
        ("centre", POSE, KinematicsError, None, None, "centroid_px must be"),
        ((34.5, 20.0), [50.0, 60.0, 50.0, 0.0], KinematicsError, None, None, "positioning must map axis"),
    ],
)
def test_unreachable_and_bad_input_raise_typed_errors(kin, centroid, pose, exc, reason, axis, fragment):
    with pytest.raises(exc, match=fragment) as info:
        kin.solve_puncture(centroid, pose)
    if reason is not None:
        assert info.value.reason == reason
        assert info.value.axis == axis


def test_lateral_correction_outside_axis_travel_names_the_axis(kin):
    with pytest.raises(UnreachableError, match="axis 1 target -1.440 mm is outside travel") as info:
        kin.solve_puncture((kin.needle_column_px() - 7, 20.0), {**POSE, 1: 0.0}, correct_lateral=True)
    assert info.value.reason == "axis_limit" and info.value.axis == 1


def test_shallow_target_above_reach_names_axis_6(kin, tmp_path):
    # a probe calibration that puts the image 5 mm above the face: row 0 then needs axis 6 < 0
    path = tmp_path / "probe.toml"
    path.write_text(
        "[image]\nwidth_px = 70\nheight_px = 70\nwidth_mm = 14.4\nheight_mm = 24.0\n"
        "[probe_face_T_us_image]\ntranslation_mm = [-7.097142857142857, 0.0, -5.0]\nrpy_deg = [90.0, 0.0, 0.0]\n"
    )
    shifted = Kinematics.load(probe_path=path)
    with pytest.raises(UnreachableError) as info:
        shifted.solve_puncture((34.5, 0.0), POSE)
    assert info.value.reason == "axis_limit" and info.value.axis in (5, 6)


def test_lateral_tolerance_must_stay_below_the_tip_tolerance(kin):
    with pytest.raises(KinematicsError, match="lateral_tolerance_mm"):
        Kinematics(kin.robot, kin.probe, lateral_tolerance_mm=0.02)


@settings(max_examples=300, deadline=None)
@given(
    col=st.floats(0, 69),
    row=st.floats(0, 69),
    pose=st.fixed_dictionaries(
        {1: st.floats(0, 100), 2: st.floats(0, 100), 3: st.floats(0, 100), 4: st.floats(-90, 90)}
    ),
    correct=st.booleans(),
)
def test_any_centroid_is_solved_within_limits_or_refused(kin, col, row, pose, correct):
    """Safety: a solution never leaves axis travel and always hits the target; otherwise a typed refusal."""
    try:
        sol = kin.solve_puncture((col, row), pose, correct_lateral=correct)
    except UnreachableError as exc:
        assert exc.reason in ("axis_limit", "lateral_offset")
        return
    for axis, value in sol.positions.items():
        cfg = kin.robot.axes[axis]
        assert cfg.min_position <= value <= cfg.max_position, (axis, value)
    assert sol.tip_error_mm <= TIP_TOLERANCE_MM


def test_the_closed_form_follows_a_different_urdf(tmp_path, monkeypatch):
    """Another needle angle, an offset needle plane and a tilted yaw axis: still within 0.01 mm."""
    import robot_model.generate as gen

    monkeypatch.setattr(gen, "NEEDLE_INCLINATION_DEG", 25.0)
    monkeypatch.setattr(gen, "NEEDLE_TIP_HOME", (1.0, 9.0, -84.0))
    original = gen.joint_origins

    def tilted():
        origins = original()
        origins["axis4_yaw"] = (origins["axis4_yaw"][0], (0.02, -0.01, 0.3))
        return origins

    monkeypatch.setattr(gen, "joint_origins", tilted)
    gen.generate(tmp_path)
    other = Kinematics.load(urdf_path=tmp_path / "venibot.urdf")
    assert other.needle_column_px() == pytest.approx(34.5 + 1.0 / (14.4 / 70), abs=0.05)
    rng = np.random.default_rng(5)
    first, last = other.reachable_rows()
    assert last - first > 10
    for _ in range(300):
        pose = _random_pose(rng, margin_mm=8.0)
        centroid = (rng.uniform(0, 69), rng.uniform(first + 1, last - 1))
        try:
            sol = other.solve_puncture(centroid, pose, correct_lateral=True)
        except UnreachableError as exc:  # the tilt can push a few targets out of travel
            assert exc.reason == "axis_limit"
            continue
        assert _tip_error_mm(other, sol) <= TIP_TOLERANCE_MM
