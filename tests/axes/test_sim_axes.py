"""SimulatedAxes: servo following, limits, quick stop, faults, homing, listeners, threads, persistence."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.axes import create_backend
from app.axes.base import AxesBackend, BackendState, MotionOutcome
from app.axes.sim import ServoModel, SimFault, SimulatedAxes
from app.axes.supervision import TripCause
from app.config import load_axes_config
from app.errors import AxisConnectionError, AxisError, AxisFaultError, AxisLimitError, ConfigError
from app.planning import plan_move
from app.planning.trajectory import SampledTrajectory

AXES = load_axes_config()


@pytest.fixture
def sim():
    s = SimulatedAxes(AXES)
    s.connect()
    s.enable()
    yield s
    s.close()


def test_is_an_axes_backend_and_the_factory_builds_it(tmp_path):
    s = create_backend("sim", config=AXES, state_path=tmp_path / "s.json")
    assert isinstance(s, AxesBackend) and isinstance(s, SimulatedAxes)
    with pytest.raises(ConfigError, match="unknown axes backend 'ethercat'"):
        create_backend("ethercat")
    with pytest.raises(ConfigError, match=r"options \['can_channel'\] do not apply"):
        create_backend("sim", can_channel="can0")


def test_move_lands_within_10_um_with_a_small_following_error_and_quantised_encoders(sim):
    traj = sim.move_to({5: 10.0, 6: 20.0})
    assert sim.status().state is BackendState.MOVING and sim.status().outcome is MotionOutcome.RUNNING
    worst_fe = 0.0
    while sim.status().outcome is MotionOutcome.RUNNING:
        sim.step(0.004)
        worst_fe = max(worst_fe, max(abs(s.following_error) for s in sim.status().axes.values()))
    st = sim.status()
    assert st.outcome is MotionOutcome.SUCCEEDED and st.state is BackendState.IDLE
    assert abs(st.axes[5].position - 10.0) <= 0.01 and abs(st.axes[6].position - 20.0) <= 0.01
    # settled shortly after the plan: lag, not a slow crawl
    assert traj.duration_s <= st.time_s <= traj.duration_s + 0.3
    # a position loop with velocity feed-forward lags by about a / w^2 while accelerating
    assert 1e-4 < worst_fe < 0.1
    for a, s in st.axes.items():
        counts = s.position * AXES[a].encoder_counts_per_unit
        assert counts == pytest.approx(round(counts), abs=1e-6)


def test_stepping_is_deterministic():
    runs = []
    for _ in range(2):
        s = SimulatedAxes(AXES)
        s.connect()
        s.enable()
        s.move_to({1: 30.0, 4: -20.0, 6: 12.0})
        for _ in range(700):
            s.step(0.001)
        runs.append(s.status())
    assert runs[0] == runs[1]


def test_setpoint_outside_travel_is_refused_before_anything_moves(sim):
    before = sim.status()
    with pytest.raises(AxisLimitError, match=r"axis 6 target 61 mm is outside travel 0–60 mm") as info:
        sim.move_to({6: 61.0})
    assert info.value.axis == 6
    traj = plan_move({6: 0.0}, {6: 30.0}, AXES)
    shifted = SampledTrajectory(
        traj.axes,
        traj.time_s,
        traj.position * 2.5,  # ends at 75 mm
        traj.velocity * 0.5,
        traj.acceleration,
        traj.jerk,
        traj.rate_hz,
        traj.duration_s,
        "too far",
    )
    with pytest.raises(AxisLimitError, match=r"axis 6 setpoint 75 mm is outside travel") as info:
        sim.follow(shifted)
    fast = SampledTrajectory(
        traj.axes, traj.time_s, traj.position, traj.velocity * 3, traj.acceleration, traj.jerk, 250.0, 1.0, "fast"
    )
    with pytest.raises(AxisLimitError, match=r"axis 6 setpoint velocity .* exceeds max_velocity 20"):
        sim.follow(fast)
    sim.step(0.5)
    after = sim.status()
    assert after.positions() == before.positions() and after.state is BackendState.IDLE
    with pytest.raises(AxisLimitError):
        sim.move_to({5: math.nan})


def test_trajectory_must_start_at_the_current_position(sim):
    traj = plan_move({6: 10.0}, {6: 20.0}, AXES)
    with pytest.raises(AxisError, match="starts at 10 mm but the axis is at 0 mm"):
        sim.follow(traj)


def test_quick_stop_ramps_down_at_the_quick_stop_deceleration_and_blocks_motion(sim):
    sim.move_to({6: 60.0})
    sim.step(1.5)  # cruising at 20 mm/s
    v0 = sim.status().axes[6].velocity
    assert v0 == pytest.approx(20.0, rel=0.05)
    sim.quick_stop("operator E-stop")
    st = sim.status()
    assert st.state is BackendState.QUICK_STOP and st.outcome is MotionOutcome.STOPPED
    assert st.message == "operator E-stop"
    speeds, positions = [], []
    for _ in range(400):
        sim.step(0.001)
        speeds.append(abs(sim.status().axes[6].velocity))
        positions.append(sim.status().axes[6].position)
    ramp_s = v0 / AXES[6].max_acceleration  # 0.2 s at 100 mm/s^2
    t_rest = next(i for i, v in enumerate(speeds) if v < 0.05) * 1e-3
    assert 0.8 * ramp_s <= t_rest <= ramp_s + 0.1
    assert positions[-1] == pytest.approx(positions[-2], abs=1e-3)
    assert sim.wait(1.0) is MotionOutcome.STOPPED
    with pytest.raises(AxisFaultError, match="axes are in quick_stop"):
        sim.move_to({6: 10.0})
    with pytest.raises(AxisFaultError, match="reset first"):
        sim.enable()
    sim.reset()
    assert sim.status().state is BackendState.DISABLED
    sim.enable()
    stop_at = sim.status().axes[6].position
    sim.move_to({6: stop_at - 5.0})
    assert sim.wait(10.0) is MotionOutcome.SUCCEEDED


@pytest.mark.parametrize("state", ["disconnected", "disabled", "idle", "moving", "homing", "fault", "quick_stop"])
def test_quick_stop_works_from_every_state_and_never_raises(state):
    s = SimulatedAxes(AXES, initial_positions={6: 30.0})
    if state != "disconnected":
        s.connect()
    if state in ("idle", "moving", "homing", "fault", "quick_stop"):
        s.enable()
    if state == "moving":
        s.move_to({6: 50.0})
        s.step(0.3)
    if state == "homing":
        s.home([6])
        s.step(0.2)
    if state == "fault":
        s.inject_fault(2, SimFault.DRIVE_FAULT)
    if state == "quick_stop":
        s.quick_stop()
    assert s.status().state.value == state
    s.quick_stop("E-stop")
    s.wait(5.0)
    after = s.status()
    assert after.state in (BackendState.QUICK_STOP, BackendState.FAULT, BackendState.DISCONNECTED)
    assert all(abs(a.velocity) < 0.05 for a in after.axes.values())


def test_stall_trips_the_following_error_limit_and_names_the_axis(sim):
    sim.move_to({5: 30.0, 6: 30.0})
    sim.inject_fault(5, SimFault.STALL, after_s=0.3)
    assert sim.wait(10.0) is MotionOutcome.FAULTED
    st = sim.status()
    assert st.state is BackendState.FAULT
    assert st.message.startswith("axis 5: following error") and "exceeds the limit 1 mm" in st.message
    assert st.axes[5].fault == "following error" and st.axes[6].fault is None
    assert all(abs(a.velocity) < 0.05 for a in st.axes.values())  # quick-stopped
    with pytest.raises(AxisFaultError) as info:
        sim.move_to({6: 1.0})
    assert info.value.axis == 5
    sim.reset()
    sim.enable()
    here = sim.status().axes[5].position
    sim.move_to({5: here + 1.0})
    assert sim.wait(5.0) is MotionOutcome.SUCCEEDED  # reset cleared the stall


def test_drive_fault_stops_all_axes(sim):
    sim.move_to({1: 80.0, 6: 40.0})
    sim.step(0.5)
    sim.inject_fault(1, SimFault.DRIVE_FAULT)
    st = sim.status()
    assert st.state is BackendState.FAULT and st.outcome is MotionOutcome.FAULTED
    assert st.axes[1].fault == "drive fault (injected)"
    sim.wait(5.0)
    assert all(abs(a.velocity) < 0.05 for a in sim.status().axes.values())


def test_connection_loss_stops_the_drives_and_refuses_commands_until_reconnected(sim):
    sim.move_to({6: 40.0})
    sim.step(0.5)
    sim.inject_fault(6, SimFault.CONNECTION_LOST)
    assert sim.wait(5.0) is MotionOutcome.FAULTED
    st = sim.status()
    assert st.state is BackendState.DISCONNECTED and "connection lost" in st.message
    assert abs(st.axes[6].velocity) < 0.05
    with pytest.raises(AxisConnectionError, match="not connected"):
        sim.enable()
    sim.connect()
    assert sim.status().state is BackendState.DISABLED
    assert sim.status().axes[6].position == pytest.approx(st.axes[6].position)


def test_homing_references_the_axes_and_follow_needs_it():
    s = SimulatedAxes(AXES, homed=False, initial_positions={5: 12.0, 6: 3.0})
    s.connect()
    s.enable()
    with pytest.raises(AxisError, match=r"axes \[5\] are not homed"):
        s.follow(plan_move({5: 12.0}, {5: 1.0}, AXES))
    s.home([5, 6], timeout_s=30.0)
    assert s.status().state is BackendState.HOMING
    assert s.wait(30.0) is MotionOutcome.SUCCEEDED
    st = s.status()
    assert st.axes[5].homed and st.axes[6].homed and not st.axes[1].homed
    assert st.axes[5].position == pytest.approx(0.0, abs=0.002)
    # homing runs at the homing speed, a quarter of the axis maximum
    assert st.time_s > 12.0 / (0.25 * AXES[5].max_velocity)


def test_homing_timeout_is_reported():
    s = SimulatedAxes(AXES, homed=False, initial_positions={6: 50.0})
    s.connect()
    s.enable()
    s.home([6], timeout_s=1.0)
    assert s.wait(5.0) is MotionOutcome.TIMED_OUT
    assert s.status().message == "homing timed out" and not s.status().axes[6].homed


def test_disable_is_refused_while_moving_and_commands_need_enable(sim):
    sim.move_to({6: 30.0})
    with pytest.raises(AxisError, match="cannot disable while the axes move"):
        sim.disable()
    sim.wait(10.0)
    sim.disable()
    assert sim.status().state is BackendState.DISABLED
    with pytest.raises(AxisError, match="expected idle"):
        sim.move_to({6: 0.0})


def test_listeners_see_state_changes_and_positions_and_a_broken_one_is_harmless(sim):
    seen = []
    unsubscribe = sim.subscribe(seen.append)

    def broken(_status):
        raise RuntimeError("view crashed")

    sim.subscribe(broken)
    sim.move_to({6: 20.0})
    sim.wait(10.0)
    states = [s.state for s in seen]
    assert states[0] is BackendState.MOVING and states[-1] is BackendState.IDLE
    positions = [s.axes[6].position for s in seen]
    # periodic updates during motion, monotonic but for the servo's overshoot of a count or two
    assert len(positions) > 20 and np.all(np.diff(positions) > -0.002)
    unsubscribe()
    n = len(seen)
    sim.quick_stop()
    assert len(seen) == n


def test_realtime_thread_follows_in_wall_clock_time():
    s = SimulatedAxes(AXES)
    s.connect()
    s.enable()
    s.start_realtime()
    try:
        traj = s.move_to({6: 6.0})
        t0 = time.monotonic()
        assert s.wait(10.0) is MotionOutcome.SUCCEEDED
        elapsed = time.monotonic() - t0
        assert elapsed >= 0.8 * traj.duration_s
        assert abs(s.status().axes[6].position - 6.0) <= 0.01
    finally:
        s.close()
    assert s._thread is None


def test_state_persists_between_instances_atomically(tmp_path):
    path = tmp_path / "state" / "sim_axes.json"
    a = SimulatedAxes(AXES, state_path=path)
    a.connect()
    a.enable()
    a.move_to({5: 7.5, 6: 11.0})
    a.wait(10.0)
    a.close()
    raw = json.loads(path.read_text())
    assert raw["version"] == 1 and raw["axes"]["5"]["position"] == pytest.approx(7.5, abs=0.001)
    assert list(path.parent.iterdir()) == [path]  # no temporary file left behind
    b = SimulatedAxes(AXES, state_path=path)
    b.connect()
    st = b.status()
    assert st.state is BackendState.IDLE and st.axes[6].position == pytest.approx(11.0, abs=0.001)
    b.quick_stop("estop")
    b.close()
    c = SimulatedAxes(AXES, state_path=path)
    c.connect()
    assert c.status().state is BackendState.QUICK_STOP and c.status().message == "estop"


@pytest.mark.parametrize(
    "content",
    [
        "not json at all",
        json.dumps({"version": 99}),
        json.dumps({"version": 1, "state": "idle", "axes": {}}),
        json.dumps(
            {
                "version": 1,
                "state": "idle",
                "axes": {str(a): {"position": 1e9, "homed": True, "enabled": True} for a in range(1, 7)},
            }
        ),
        json.dumps({"version": 1, "state": "flying", "axes": {}}),
    ],
)
def test_corrupt_state_file_is_reported_and_reset_to_home(tmp_path, content):
    path = tmp_path / "sim_axes.json"
    path.write_text(content)
    s = SimulatedAxes(AXES, state_path=path)
    s.connect()
    st = s.status()
    assert st.state is BackendState.DISABLED
    assert "was unreadable or corrupt" in s.state_note and str(path) in st.message
    assert st.positions() == {a: AXES[a].home_position for a in AXES.axes}


def test_interrupted_motion_in_the_state_file_comes_back_as_quick_stop(tmp_path):
    path = tmp_path / "sim_axes.json"
    axes = {str(a): {"position": 1.0, "homed": True, "enabled": True, "fault": None} for a in range(1, 7)}
    path.write_text(json.dumps({"version": 1, "state": "moving", "outcome": "running", "axes": axes}))
    s = SimulatedAxes(AXES, state_path=path)
    s.connect()
    assert s.status().state is BackendState.QUICK_STOP
    assert "ended during motion" in s.status().message


def test_servo_model_validation():
    with pytest.raises(ValueError, match="natural_frequency_hz must be a positive number"):
        ServoModel(natural_frequency_hz=0.0)
    with pytest.raises(ValueError, match="step_s"):
        ServoModel(step_s=0.1)


def test_step_rejects_bad_dt(sim):
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(AxisError, match="dt_s"):
            sim.step(bad)
    assert np.isfinite(sim.status().time_s)


def _stop_from_another_thread(stop_name: str, block: str):
    """Start a minute-long move, stop it from a timer thread 20 ms later while this thread
    is inside ``wait()`` or ``step()``; return the simulator."""
    import threading

    s = SimulatedAxes(AXES)
    s.connect()
    s.enable()
    s.move_to({6: 60.0}, velocity_scale=0.05)  # a minute of simulated motion
    stop = {
        "quick_stop": lambda: s.quick_stop("E-stop button"),
        "trip": lambda: s.supervisor.trip(TripCause.EMCY, 6, "axis 6 EMCY (test)"),
    }[stop_name]
    stopper = threading.Timer(0.02, stop)
    stopper.start()
    try:
        s.wait(120.0) if block == "wait" else s.step(120.0)  # step() holds the lock throughout
    finally:
        stopper.join(timeout=5.0)
    return s


# Python locks are not fair: a wait() that retook its lock between bursts once starved the
# E-stop thread for the whole move (14 runs of 40), and a long step() always did. Repeated.
@pytest.mark.parametrize("attempt", range(3))
@pytest.mark.parametrize(
    ("stop_name", "block", "outcome", "message"),
    [
        ("quick_stop", "wait", MotionOutcome.STOPPED, "E-stop button"),
        ("quick_stop", "step", MotionOutcome.STOPPED, "E-stop button"),
        ("trip", "wait", MotionOutcome.FAULTED, "axis 6 EMCY (test)"),
    ],
)
def test_a_stop_from_another_thread_lands_at_once(stop_name, block, outcome, message, attempt):
    s = _stop_from_another_thread(stop_name, block)
    status = s.status()
    assert status.outcome is outcome and message in status.message
    assert status.axes[6].position < 59.0
    s.close()


@settings(max_examples=15, deadline=None)
@given(
    st.dictionaries(st.sampled_from([1, 2, 3, 4, 5, 6]), st.floats(0.0, 1.0, allow_nan=False), min_size=1, max_size=6),
    st.sampled_from([250.0, 1000.0]),
)
def test_property_any_move_within_travel_lands_within_the_encoder_window(fractions, rate):
    """Any planned move within travel ends SUCCEEDED, on target to the position window, no fault."""
    s = SimulatedAxes(AXES)
    s.connect()
    s.enable()
    targets = {
        a: AXES[a].min_position + f * (AXES[a].max_position - AXES[a].min_position) for a, f in fractions.items()
    }
    current = {a: s.status().axes[a].position for a in targets}
    traj = plan_move(current, targets, AXES, rate_hz=rate)
    s.follow(traj)
    assert s.wait(traj.duration_s + 5.0) is MotionOutcome.SUCCEEDED, s.status().message
    st_ = s.status()
    for a, t in targets.items():
        resolution = 1.0 / AXES[a].encoder_counts_per_unit
        assert abs(st_.axes[a].position - t) <= max(0.01, 0.5001 * resolution)
        assert st_.axes[a].fault is None
