"""The 4-phase puncture plan: phases, limits, config validation, and the IK end to end."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_planning_move import assert_within_limits

from app.config import load_axes_config
from app.errors import ConfigError, PlanningError
from app.planning import PuncturePhase, load_puncture_config, plan_puncture, puncture_targets
from app.planning.move import AxisLimits

AXES = load_axes_config()
PUNCTURE = load_puncture_config(axes=AXES)
START = {1: 50.0, 2: 60.0, 3: 50.0, 4: 0.0, 5: 0.0, 6: 0.0}


def _needle_limits(v: float, a: float, j: float) -> dict[int, AxisLimits]:
    cfg = AXES[6]
    return {6: AxisLimits(v, a, j, cfg.min_position, cfg.max_position)}


def test_phases_are_named_ordered_and_each_lasts_what_ruckig_says():
    plan = plan_puncture(START, {5: 12.0, 6: 25.0}, AXES, PUNCTURE)
    assert [p.name for p in plan.phases] == [p.value for p in PuncturePhase]
    for phase in plan.phases:
        assert phase.duration_s == phase.trajectory.duration
        assert phase.axes == (5, 6)
    assert plan.duration_s == pytest.approx(sum(p.trajectory.duration for p in plan.phases))
    assert plan.phase(PuncturePhase.DWELL).duration_s == pytest.approx(PUNCTURE.dwell_s)
    starts = plan.phase_start_times_s()
    assert starts["approach"] == 0.0 and starts["retract"] == pytest.approx(plan.duration_s - plan.phases[3].duration_s)


def test_each_phase_does_its_job_and_the_samples_respect_the_phase_limits():
    plan = plan_puncture(START, {5: 12.0, 6: 25.0}, AXES, PUNCTURE, rate_hz=1000.0)
    approach, insert, dwell, retract = plan.sample_phases()
    col5, col6 = approach.axes.index(5), approach.axes.index(6)
    # approach: motor 5 to depth, the needle stays retracted
    assert approach.final_position == {5: 12.0, 6: PUNCTURE.retract_position_mm}
    assert np.all(approach.position[:, col6] == PUNCTURE.retract_position_mm)
    assert_within_limits(approach)
    # insert: only motor 6 moves, at the insertion limits
    assert insert.final_position == {5: 12.0, 6: 25.0}
    assert np.all(insert.position[:, col5] == 12.0)
    assert np.max(insert.velocity[:, col6]) == pytest.approx(PUNCTURE.insertion_velocity_mm_s, rel=1e-6)
    assert_within_limits(
        insert,
        {
            5: AxisLimits(20.0, 100.0, 1000.0, 0.0, 50.0),
            **_needle_limits(
                PUNCTURE.insertion_velocity_mm_s, PUNCTURE.insertion_acceleration_mm_s2, PUNCTURE.insertion_jerk_mm_s3
            ),
        },
    )
    # dwell: holds still
    assert np.all(dwell.position == dwell.position[0]) and np.all(dwell.velocity == 0.0)
    assert dwell.duration_s == pytest.approx(PUNCTURE.dwell_s)
    # retract: back to the safe position, no faster than the retract speed
    assert retract.final_position == {5: 12.0, 6: PUNCTURE.retract_position_mm}
    assert np.max(np.abs(retract.velocity[:, col6])) <= PUNCTURE.retract_velocity_mm_s * (1 + 1e-9)
    # the whole plan is one continuous trajectory
    whole = plan.sample(1000.0)
    assert len(whole) == sum(len(p) for p in (approach, insert, dwell, retract)) - 3
    assert whole.duration_s == pytest.approx(plan.duration_s)
    assert whole.final_position == {5: 12.0, 6: PUNCTURE.retract_position_mm}
    assert_within_limits(whole)


def test_lateral_axes_move_during_the_approach_only():
    plan = plan_puncture(START, {1: 52.0, 3: 47.5, 5: 12.0, 6: 25.0}, AXES, PUNCTURE)
    assert plan.axes == (1, 3, 5, 6)
    approach, insert, _, retract = plan.sample_phases()
    assert approach.final_position[1] == 52.0 and approach.final_position[3] == 47.5
    for part in (insert, retract):
        assert np.all(part.position[:, 0] == 52.0) and np.all(part.position[:, 1] == 47.5)


def test_plan_from_a_moving_depth_axis_is_planned_from_that_state():
    from app.planning import MotionState

    plan = plan_puncture({5: MotionState(5.0, 10.0, 0.0), 6: 0.0}, {5: 12.0, 6: 25.0}, AXES, PUNCTURE)
    first = plan.phases[0].sample()
    assert first.velocity[0, 0] == pytest.approx(10.0)


@pytest.mark.parametrize(
    ("current", "targets", "match"),
    [
        ({5: 0.0, 6: 5.0}, {5: 12.0, 6: 25.0}, r"motor 6 is at 5 mm, not retracted to 0"),
        ({5: 0.0, 6: 0.0}, {5: 12.0, 6: 0.0}, r"insertion target 0 mm is not beyond the retract position"),
        ({5: 0.0, 6: 0.0}, {5: 51.0, 6: 25.0}, r"axis 5 target 51 mm is outside travel 0–50 mm"),
        ({5: 0.0, 6: 0.0}, {5: 12.0, 6: math.nan}, r"axis 6: target nan mm is not a finite number"),
        ({5: math.nan, 6: 0.0}, {5: 12.0, 6: 25.0}, r"axis 5: current state"),
        ({6: 0.0}, {5: 12.0, 6: 25.0}, r"axis 5: no current state"),
        ({5: 0.0, 6: 0.0}, {6: 25.0}, r"puncture targets lack motor 5"),
        ({5: 0.0, 6: 0.0}, {5: 1.0, 6: 2.0, 9: 1.0}, r"unknown axes \[9\]"),
    ],
)
def test_bad_puncture_input_is_refused(current, targets, match):
    with pytest.raises(PlanningError, match=match):
        plan_puncture(current, targets, AXES, PUNCTURE)


def test_puncture_targets_reads_solution_objects():
    class Sol:
        targets_mm = {5: 3.0, 6: 4.0}

    assert puncture_targets(Sol()) == {5: 3.0, 6: 4.0}
    with pytest.raises(PlanningError, match="cannot read axis targets"):
        puncture_targets(object())


def _write(tmp_path, body: str):
    path = tmp_path / "puncture.toml"
    path.write_text(body)
    return path


GOOD = """[puncture]
approach_velocity_scale = 1.0
insertion_velocity_mm_s = 5.0
insertion_acceleration_mm_s2 = 50.0
insertion_jerk_mm_s3 = 500.0
dwell_s = 0.5
retract_position_mm = 0.0
retract_velocity_mm_s = 10.0
retracted_tolerance_mm = 0.05
"""


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda s: s.replace("dwell_s = 0.5\n", ""), r"missing key 'dwell_s'"),
        (lambda s: s + "speed = 3\n", r"unknown keys \['speed'\]"),
        (lambda s: s.replace("dwell_s = 0.5", 'dwell_s = "long"'), r"dwell_s must be a number"),
        (lambda s: s.replace("dwell_s = 0.5", "dwell_s = -1"), r"dwell_s must be within 0–60 s"),
        (lambda s: s.replace("insertion_velocity_mm_s = 5.0", "insertion_velocity_mm_s = 25.0"), r"exceeds motor 6"),
        (lambda s: s.replace("insertion_velocity_mm_s = 5.0", "insertion_velocity_mm_s = 0"), r"must be a positive"),
        (lambda s: s.replace("retract_position_mm = 0.0", "retract_position_mm = 70.0"), r"outside motor 6's travel"),
        (lambda s: s.replace("approach_velocity_scale = 1.0", "approach_velocity_scale = 2.0"), r"in \(0, 1\]"),
        (lambda s: s.replace("[puncture]", "[other]"), r"missing \[puncture\] table"),
        (lambda s: s.replace("= 5.0", "= = 5"), r"malformed TOML"),
    ],
)
def test_bad_puncture_config_raises_config_error_naming_the_file(tmp_path, edit, match):
    path = _write(tmp_path, edit(GOOD))
    with pytest.raises(ConfigError, match=match) as info:
        load_puncture_config(path, AXES)
    assert str(path) in str(info.value)


def test_shipped_config_loads_and_the_good_copy_matches_it(tmp_path):
    assert load_puncture_config(_write(tmp_path, GOOD), AXES) == replace(PUNCTURE, path=str(tmp_path / "puncture.toml"))


@settings(max_examples=40, deadline=None)
@given(
    depth=st.floats(0.0, 50.0),
    insertion=st.floats(0.5, 60.0),
    start5=st.floats(0.0, 50.0),
    dwell=st.floats(0.0, 2.0),
)
def test_property_any_reachable_puncture_plan_is_valid(depth, insertion, start5, dwell):
    puncture = replace(PUNCTURE, dwell_s=dwell)
    plan = plan_puncture({5: start5, 6: 0.0}, {5: depth, 6: insertion}, AXES, puncture)
    assert plan.duration_s >= dwell - 1e-9
    whole = plan.sample()
    assert np.all(np.isfinite(whole.position))
    assert plan.phase("insert").sample().final_position == {5: depth, 6: insertion}
    assert whole.final_position == {5: depth, 6: puncture.retract_position_mm}
    assert_within_limits(whole)


@pytest.mark.slow
def test_1000_random_centroids_the_planned_tip_lands_within_10_um():
    """Puncture IK -> plan -> sampled end of insert -> Pinocchio FK: tip on the centroid."""
    kin_mod = pytest.importorskip("app.kinematics")
    kin = kin_mod.Kinematics.load()
    rng = np.random.default_rng(7)
    first, last = kin.reachable_rows()
    insert_limits = _needle_limits(
        PUNCTURE.insertion_velocity_mm_s, PUNCTURE.insertion_acceleration_mm_s2, PUNCTURE.insertion_jerk_mm_s3
    )
    worst = 0.0
    corrected = 0
    for _ in range(1000):
        # An 8 mm margin keeps the lateral axis-1/3 correction inside travel.
        pose = {1: rng.uniform(8, 92), 2: rng.uniform(0, 100), 3: rng.uniform(8, 92), 4: rng.uniform(-90, 90)}
        centroid = (rng.uniform(0.0, 69.0), rng.uniform(first, last))
        sol = kin.solve_puncture(centroid, pose, correct_lateral=True)
        corrected += sol.corrected
        plan = plan_puncture({**pose, 5: 0.0, 6: 0.0}, sol, AXES, PUNCTURE)
        whole = plan.sample()
        # The sample at the end of the insert phase, taken from the streamed trajectory.
        t_end = plan.phase_start_times_s()["dwell"]
        i = int(np.argmin(np.abs(whole.time_s - t_end)))
        assert abs(whole.time_s[i] - t_end) < 1e-9
        q = dict(pose)
        q.update({a: float(p) for a, p in zip(whole.axes, whole.position[i], strict=True)})
        tip_mm = kin.fk(q)["base_T_needle_tip"][:3, 3] * 1e3
        err = float(np.linalg.norm(tip_mm - np.asarray(sol.target_base_mm)))
        worst = max(worst, err)
        assert err <= 0.01, (centroid, pose, err)
        assert_within_limits(whole)
        insert = plan.phase("insert").sample()
        base = {
            a: AxisLimits(AXES[a].max_velocity, AXES[a].max_acceleration, AXES[a].max_jerk, 0, 1) for a in insert.axes
        }
        assert_within_limits(insert, {**base, **insert_limits})
    assert corrected > 100  # the lateral axes were exercised, not only motors 5/6
    assert worst <= 0.01


def test_whole_plan_sampling_equals_the_phases_joined_and_concatenate_checks_its_parts():
    from app.planning import concatenate

    plan = plan_puncture(START, {1: 52.0, 5: 12.0, 6: 25.0}, AXES, PUNCTURE, rate_hz=1000.0)
    whole = plan.sample()
    joined = concatenate(plan.sample_phases())
    assert whole.axes == joined.axes and len(whole) == len(joined)
    np.testing.assert_allclose(whole.time_s, joined.time_s, atol=1e-12)
    np.testing.assert_allclose(whole.position, joined.position, atol=1e-9)
    np.testing.assert_allclose(whole.velocity, joined.velocity, atol=1e-9)
    np.testing.assert_allclose(whole.acceleration, joined.acceleration, atol=1e-7)
    approach, insert, _, _ = plan.sample_phases()
    with pytest.raises(PlanningError, match="starts .* away from the end"):
        concatenate([insert, approach])
    other = plan_puncture(START, {5: 12.0, 6: 25.0}, AXES, PUNCTURE).sample()
    with pytest.raises(PlanningError, match="cannot join"):
        concatenate([whole, other])
    with pytest.raises(PlanningError, match="nothing to concatenate"):
        concatenate([])
