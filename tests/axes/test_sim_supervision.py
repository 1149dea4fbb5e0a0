"""SimulatedAxes supervision: the segmentation watchdog of the shared Supervisor."""

from __future__ import annotations

import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.axes.base import AxesBackend, BackendState, MotionOutcome
from app.axes.sim import SimulatedAxes
from app.axes.supervision import Supervisor, TripCause
from app.config import load_axes_config
from app.errors import AxisError, AxisFaultError
from app.planning import PuncturePhase, load_puncture_config, plan_puncture

pytestmark = pytest.mark.timeout(60)

AXES = load_axes_config()
PUNCTURE = load_puncture_config(axes=AXES)
WATCHDOG_S = 0.1
FRAME_S = 0.02  # a 50 Hz segmentation stream


def _insertion_ready(depth_mm: float = 20.0, insert_mm: float = 30.0) -> tuple[SimulatedAxes, object]:
    """A simulator that has followed the approach; returns it and the insert trajectory."""
    sim = SimulatedAxes(AXES)
    sim.connect()
    sim.enable()
    plan = plan_puncture(sim.status().positions(), {5: depth_mm, 6: insert_mm}, AXES, PUNCTURE)
    phases = dict(zip((p.name for p in plan.phases), plan.sample_phases(), strict=True))
    sim.follow(phases[PuncturePhase.APPROACH.value])
    assert sim.wait(30.0) is MotionOutcome.SUCCEEDED, sim.status().message
    return sim, phases[PuncturePhase.INSERT.value]


def _step_feeding(sim: SimulatedAxes, duration_s: float, feed_until_s: float) -> float:
    """Step ``duration_s`` in frame periods, feeding until ``feed_until_s``; returns the last feed time."""
    start = sim.status().time_s
    last_feed = start
    t = 0.0
    while t < duration_s - 1e-9:
        if t <= feed_until_s + 1e-9:
            sim.feed_segmentation()
            last_feed = sim.status().time_s
        sim.step(FRAME_S)
        t += FRAME_S
    return last_feed


def test_the_protocol_has_the_supervision_methods_and_the_sim_shares_the_supervisor():
    sim = SimulatedAxes(AXES)
    assert isinstance(sim, AxesBackend)
    assert isinstance(sim.supervisor, Supervisor)
    for name in ("arm_segmentation_watchdog", "feed_segmentation", "disarm_segmentation_watchdog", "raise_if_faulted"):
        assert name in AxesBackend.__dict__
    sim.raise_if_faulted()  # nothing latched: returns
    with pytest.raises(AxisError, match="watchdog timeout must be > 0"):
        sim.arm_segmentation_watchdog(0.0)
    with pytest.raises(AxisError, match="watchdog timeout must be > 0"):
        sim.arm_segmentation_watchdog(float("nan"))
    assert sim.supervisor.segmentation_watchdog_timeout_s is None


def test_stale_segmentation_during_insertion_quick_stops_and_latches():
    sim, insert = _insertion_ready()
    sim.arm_segmentation_watchdog(WATCHDOG_S)
    assert sim.supervisor.segmentation_watchdog_timeout_s == WATCHDOG_S
    sim.follow(insert)
    last_feed = _step_feeding(sim, 1.0, feed_until_s=0.3)
    status = sim.status()
    assert status.state is BackendState.FAULT and status.outcome is MotionOutcome.FAULTED
    assert "segmentation is stale" in status.message and "stale_segmentation" in status.message
    trip = sim.supervisor.tripped
    assert trip is not None and trip.cause is TripCause.STALE_SEGMENTATION and trip.axis is None
    # tripped within one simulation step of the limit, in simulated time
    assert WATCHDOG_S < trip.time_s - last_feed <= WATCHDOG_S + sim.servo.step_s + 1e-9
    # the quick stop brought every axis to rest short of the insertion target
    sim.step(1.0)
    status = sim.status()
    assert all(abs(s.velocity) < 1e-3 for s in status.axes.values())
    assert status.axes[6].position < insert.final_position[6] - 1.0
    with pytest.raises(AxisFaultError, match="segmentation is stale.*stale_segmentation"):
        sim.raise_if_faulted()
    # no further motion until reset, even if segmentation comes back
    sim.feed_segmentation()
    with pytest.raises(AxisFaultError, match="reset first"):
        sim.enable()
    with pytest.raises(AxisFaultError):
        sim.move_to({6: 1.0})
    position = sim.status().axes[6].position
    sim.step(0.5)
    assert sim.status().axes[6].position == position
    sim.close()


def test_feeding_the_watchdog_keeps_the_insertion_moving_to_its_target():
    sim, insert = _insertion_ready()
    sim.arm_segmentation_watchdog(WATCHDOG_S)
    sim.follow(insert)
    _step_feeding(sim, insert.duration_s + 1.0, feed_until_s=insert.duration_s + 1.0)
    status = sim.status()
    assert status.outcome is MotionOutcome.SUCCEEDED and status.state is BackendState.IDLE, status.message
    assert abs(status.axes[6].position - insert.final_position[6]) <= 0.01
    assert sim.supervisor.tripped is None
    sim.raise_if_faulted()
    # disarmed after the insertion: no more segmentations needed
    sim.disarm_segmentation_watchdog()
    sim.step(1.0)
    assert sim.status().state is BackendState.IDLE
    sim.close()


def test_reset_clears_the_trip_and_motion_works_again():
    sim, insert = _insertion_ready()
    sim.arm_segmentation_watchdog(WATCHDOG_S)
    sim.follow(insert)
    _step_feeding(sim, 0.6, feed_until_s=0.2)
    assert sim.status().state is BackendState.FAULT
    sim.step(1.0)  # let the quick-stop ramp end
    sim.reset()
    assert sim.status().state is BackendState.DISABLED and sim.supervisor.tripped is None
    sim.raise_if_faulted()
    sim.enable()
    # still armed after the reset: its clock restarted at the reset, feeding keeps it quiet
    traj = sim.move_to({6: 1.0})
    _step_feeding(sim, traj.duration_s + 1.0, feed_until_s=traj.duration_s + 1.0)
    assert sim.status().outcome is MotionOutcome.SUCCEEDED, sim.status().message
    sim.close()


def test_watchdog_runs_on_simulated_time_when_stepped_by_hand():
    sim = SimulatedAxes(AXES)
    sim.connect()
    sim.enable()
    sim.arm_segmentation_watchdog(0.05)
    time.sleep(0.12)  # wall time passes, simulated time does not
    sim.step(0.02)
    assert sim.status().state is BackendState.IDLE
    sim.step(0.04)  # 60 ms of simulated time since arming
    assert sim.status().state is BackendState.FAULT
    sim.close()


def test_watchdog_runs_on_wall_time_in_real_time_mode():
    sim = SimulatedAxes(AXES)
    sim.connect()
    sim.enable()
    sim.start_realtime()
    try:
        # 0.25 s: a loaded CI machine can pause this thread for tens of milliseconds
        sim.arm_segmentation_watchdog(0.25)
        deadline = time.monotonic() + 0.6
        while time.monotonic() < deadline:  # fed: stays idle
            last_feed = time.monotonic()
            sim.feed_segmentation()
            time.sleep(0.01)
        assert sim.status().state is BackendState.IDLE, sim.status().message
        deadline = time.monotonic() + 5.0
        while sim.status().state is not BackendState.FAULT and time.monotonic() < deadline:
            time.sleep(0.005)
        assert sim.status().state is BackendState.FAULT
        assert time.monotonic() - last_feed >= 0.25
        assert sim.supervisor.tripped.cause is TripCause.STALE_SEGMENTATION
    finally:
        sim.stop_realtime()
        sim.close()


def test_a_trip_from_outside_a_step_stops_the_axes_and_notifies_views():
    sim = SimulatedAxes(AXES)
    sim.connect()
    sim.enable()
    seen = []
    sim.subscribe(lambda status: seen.append(status.state))
    sim.move_to({5: 20.0})
    sim.step(0.2)
    sim.supervisor.trip(TripCause.EMCY, 5, "axis 5 drive sent EMCY 0x2310 (test)")
    assert seen[-1] is BackendState.FAULT
    sim.step(2.0)
    status = sim.status()
    assert status.axes[5].fault == "emcy" and abs(status.axes[5].velocity) < 1e-3
    with pytest.raises(AxisFaultError, match="EMCY 0x2310"):
        sim.raise_if_faulted()
    sim.close()


def test_an_e_stop_trip_is_a_quick_stop_and_reconnecting_restarts_the_watchdog_clock():
    sim = SimulatedAxes(AXES)
    sim.connect()
    sim.enable()
    sim.move_to({6: 30.0})
    sim.step(0.3)
    sim.supervisor.trip(TripCause.E_STOP, None, "E-stop: operator")
    status = sim.status()
    assert status.state is BackendState.QUICK_STOP and status.outcome is MotionOutcome.STOPPED
    sim.step(1.0)
    sim.reset()
    sim.enable()
    sim.arm_segmentation_watchdog(WATCHDOG_S)
    sim.feed_segmentation()
    sim.close()
    sim.step(1.0)  # time passes while disconnected: nothing is polled
    sim.connect()
    sim.enable()
    sim.step(0.5 * WATCHDOG_S)
    assert sim.status().state is BackendState.IDLE  # the clock restarted at connect
    sim.step(WATCHDOG_S)
    assert sim.status().state is BackendState.FAULT
    sim.close()


@settings(max_examples=12, deadline=None)
@given(st.floats(min_value=0.0, max_value=1.0))
def test_any_stale_gap_during_insertion_trips_within_one_step_of_the_limit(fraction):
    sim, insert = _insertion_ready(depth_mm=10.0, insert_mm=20.0)
    sim.arm_segmentation_watchdog(WATCHDOG_S)
    sim.follow(insert)
    feed_until = fraction * insert.duration_s
    last_feed = _step_feeding(sim, feed_until + 3 * WATCHDOG_S, feed_until_s=feed_until)
    trip = sim.supervisor.tripped
    assert trip is not None and trip.cause is TripCause.STALE_SEGMENTATION
    assert WATCHDOG_S < trip.time_s - last_feed <= WATCHDOG_S + sim.servo.step_s + 1e-9
    assert sim.status().state is BackendState.FAULT
    sim.close()
