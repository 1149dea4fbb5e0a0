"""plan_move / compute_move: limits hold on the samples, ends at target, bad input refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.config import load_axes_config
from app.errors import PlanningError
from app.planning import AxisLimits, MotionState, check_limits, compute_move, plan_move
from app.planning.sampling import sample_times
from app.planning.trajectory import SampledTrajectory

AXES = load_axes_config()


def assert_within_limits(traj: SampledTrajectory, limits: dict[int, AxisLimits] | None = None, rel: float = 1e-6):
    """Check every sample, analytically and by numerical differentiation of the positions."""
    dt = 1.0 / traj.rate_hz
    for col, axis in enumerate(traj.axes):
        lim = limits[axis] if limits else None
        cfg = AXES[axis]
        vmax = lim.max_velocity if lim else cfg.max_velocity
        amax = lim.max_acceleration if lim else cfg.max_acceleration
        jmax = lim.max_jerk if lim else cfg.max_jerk
        p = traj.position[:, col]
        assert np.all(p >= cfg.min_position - 1e-9) and np.all(p <= cfg.max_position + 1e-9), f"axis {axis} travel"
        # The samples Ruckig's profile gives.
        assert np.max(np.abs(traj.velocity[:, col])) <= vmax * (1 + rel), f"axis {axis} velocity"
        assert np.max(np.abs(traj.acceleration[:, col])) <= amax * (1 + rel), f"axis {axis} acceleration"
        assert np.max(np.abs(traj.jerk[:, col])) <= jmax * (1 + rel), f"axis {axis} jerk"
        # Finite differences of the positions alone (the last interval may be shorter).
        t = traj.time_s
        v_num = np.diff(p) / np.diff(t)
        assert np.max(np.abs(v_num), initial=0) <= vmax * (1 + 1e-3) + 1e-9, f"axis {axis} numeric velocity"
        if len(p) >= 4:
            inner = p[: len(p) - 1] if (t[-1] - t[-2]) < dt * (1 - 1e-6) else p
            a_num = np.diff(inner, 2) / dt**2
            j_num = np.diff(inner, 3) / dt**3
            # A second/third difference averages the true derivative over 2-3 periods,
            # so it never exceeds the bound by more than rounding.
            assert np.max(np.abs(a_num), initial=0) <= amax * (1 + 1e-3) + 1e-6, f"axis {axis} numeric accel"
            assert np.max(np.abs(j_num), initial=0) <= jmax * (1 + 1e-3) + 1e-3, f"axis {axis} numeric jerk"


def test_move_ends_exactly_at_target_at_rest_on_the_control_grid():
    traj = plan_move({5: 0.0, 6: 0.0}, {5: 10.0, 6: 20.0}, AXES)
    assert traj.final_position == {5: 10.0, 6: 20.0}
    assert np.all(traj.velocity[-1] == 0.0) and np.all(traj.acceleration[-1] == 0.0)
    assert traj.rate_hz == AXES.control_rate_hz == 250.0
    assert traj.time_s[-1] == traj.duration_s
    np.testing.assert_allclose(np.diff(traj.time_s), 1.0 / 250.0, rtol=1e-6)
    assert len(traj) == round(traj.duration_s * 250.0) + 1
    assert_within_limits(traj)


def test_duration_equals_ruckigs_and_axes_are_time_synchronised():
    move = compute_move({5: 0.0, 6: 0.0}, {5: 2.0, 6: 40.0}, AXES, rate_hz=1000.0)
    assert move.duration_s == move.trajectory.duration
    traj = move.sample()
    assert traj.duration_s == move.duration_s
    # The short axis is slowed so that both arrive together: both still move in the last
    # 5 % of the duration.
    late = traj.time_s > 0.95 * traj.duration_s
    for col in range(2):
        assert np.any(np.abs(traj.velocity[late, col]) > 1e-6)
    # Without synchronisation axis 5 alone would be much quicker.
    alone = compute_move({5: 0.0}, {5: 2.0}, AXES, rate_hz=1000.0)
    assert alone.duration_s < 0.5 * move.duration_s


def test_vectorised_sampling_matches_ruckig_at_time_including_a_brake_profile():
    # Axis 5 starts faster than its velocity limit: Ruckig prepends a brake profile.
    move = compute_move(
        {5: MotionState(10.0, 25.0, 0.0), 6: MotionState(3.0, -2.0, 40.0), 1: 50.0},
        {5: 30.0, 6: 20.0, 1: 10.0},
        AXES,
        rate_hz=1000.0,
    )
    assert move.trajectory.profiles[0][move.axes.index(5)].brake.duration > 0
    traj = move.sample()
    for i in range(0, len(traj) - 1, 7):
        p, v, a = move.trajectory.at_time(float(traj.time_s[i]))
        np.testing.assert_allclose(traj.position[i], p, atol=1e-9)
        np.testing.assert_allclose(traj.velocity[i], v, atol=1e-9)
        np.testing.assert_allclose(traj.acceleration[i], a, atol=1e-7)


def test_1khz_option_and_resampling():
    move = compute_move({6: 0.0}, {6: 33.3}, AXES, rate_hz=1000.0)
    fine = move.sample()
    assert fine.rate_hz == 1000.0 and len(fine) == round(move.duration_s * 1000) + 1
    coarse = move.sample(250.0)
    assert coarse.final_position == fine.final_position == {6: 33.3}
    assert coarse.time_s[-1] == pytest.approx(move.duration_s)


def test_sample_times_end_exactly_at_the_duration():
    t = sample_times(1.0021, 250.0)
    assert t[-1] == 1.0021 and t[-2] == pytest.approx(1.0)
    t = sample_times(0.0, 250.0)
    assert list(t) == [0.0]


def test_zero_length_move_is_a_single_sample_at_the_target():
    traj = plan_move({5: 7.0}, {5: 7.0}, AXES)
    assert traj.duration_s == 0.0 and len(traj) == 1 and traj.final_position == {5: 7.0}


@pytest.mark.parametrize(
    ("current", "targets", "match"),
    [
        ({6: 0.0}, {6: 60.5}, r"axis 6 target 60.5 mm is outside travel 0–60 mm"),
        ({6: 0.0}, {6: -1.0}, r"axis 6 target -1 mm is outside travel"),
        ({5: 0.0}, {5: math.nan}, r"axis 5: target nan mm is not a finite number"),
        ({5: 0.0}, {5: math.inf}, r"axis 5: target inf"),
        ({5: math.nan}, {5: 1.0}, r"axis 5: current state .* is not finite"),
        ({5: MotionState(1.0, math.inf)}, {5: 1.0}, r"axis 5: current state"),
        ({5: 0.0}, {6: 1.0}, r"axis 6: no current state"),
        ({7: 0.0}, {7: 1.0}, r"axis 7 is not configured"),
        ({5: 70.0}, {5: 1.0}, r"axis 5 is at 70 mm, outside travel"),
        ({5: 0.0}, {5: "x"}, r"axis 5: target 'x' is not a number"),
        ({}, {}, r"no target axes"),
        ({5: 0.0}, {"five": 1.0}, r"must be axis numbers"),
    ],
)
def test_bad_input_raises_planning_error_naming_axis_value_and_limit(current, targets, match):
    with pytest.raises(PlanningError, match=match):
        plan_move(current, targets, AXES)


def test_overshoot_from_initial_velocity_is_refused():
    # 20 mm/s towards the end of travel, 0.5 mm away: stopping needs more than that.
    with pytest.raises(PlanningError, match="overshoots"):
        compute_move({6: MotionState(59.5, 20.0)}, {6: 59.9}, AXES)


def test_limits_above_the_config_are_refused():
    fast = AxisLimits(max_velocity=50.0, max_acceleration=100.0, max_jerk=1000.0, min_position=0.0, max_position=60.0)
    with pytest.raises(PlanningError, match="max_velocity 50 exceeds the axis limit 20"):
        compute_move({6: 0.0}, {6: 10.0}, AXES, limits={6: fast})


def test_slower_limits_are_obeyed():
    slow = AxisLimits(max_velocity=2.0, max_acceleration=10.0, max_jerk=100.0, min_position=0.0, max_position=60.0)
    traj = compute_move({6: 0.0}, {6: 10.0}, AXES, limits={6: slow}, rate_hz=1000.0).sample()
    assert np.max(np.abs(traj.velocity)) == pytest.approx(2.0, rel=1e-6)
    assert_within_limits(traj, {6: slow})


@pytest.mark.parametrize("rate", [0.0, -250.0, math.nan, 1e6, True])
def test_bad_rate_is_refused(rate):
    with pytest.raises(PlanningError, match="rate"):
        plan_move({6: 0.0}, {6: 1.0}, AXES, rate_hz=rate)


def test_check_limits_catches_a_trajectory_outside_travel():
    traj = plan_move({6: 0.0}, {6: 10.0}, AXES)
    bad = SampledTrajectory(
        axes=traj.axes,
        time_s=traj.time_s,
        position=traj.position + 55.0,
        velocity=traj.velocity,
        acceleration=traj.acceleration,
        jerk=traj.jerk,
        rate_hz=traj.rate_hz,
        duration_s=traj.duration_s,
        name="shifted",
    )
    check_limits(traj, AXES)
    with pytest.raises(PlanningError, match="axis 6 spans 55–65 mm"):
        check_limits(bad, AXES)


_axis_ids = st.sampled_from([1, 2, 3, 4, 5, 6])


@st.composite
def _moves(draw):
    axes = draw(st.sets(_axis_ids, min_size=1, max_size=6))
    current, targets = {}, {}
    for a in axes:
        cfg = AXES[a]
        pos = st.floats(cfg.min_position, cfg.max_position, allow_nan=False)
        current[a] = draw(pos)
        targets[a] = draw(pos)
    rate = draw(st.sampled_from([250.0, 1000.0]))
    return current, targets, rate


@settings(max_examples=60, deadline=None)
@given(_moves())
def test_property_any_move_within_travel_is_valid(move):
    """duration >= 0, no NaN, ends at the target, every sample within every limit."""
    current, targets, rate = move
    traj = plan_move(current, targets, AXES, rate_hz=rate)
    assert traj.duration_s >= 0.0
    for f in ("position", "velocity", "acceleration", "jerk"):
        assert np.all(np.isfinite(getattr(traj, f)))
    assert traj.final_position == {a: float(targets[a]) for a in traj.axes}
    assert traj.initial_position == pytest.approx({a: float(current[a]) for a in traj.axes}, abs=1e-9)
    assert_within_limits(traj)
