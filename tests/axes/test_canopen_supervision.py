"""The generic supervisor (app.axes.supervision), on an injected clock."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from app.axes.supervision import Supervisor, TripCause
from app.errors import AxisConnectionError, AxisFaultError, AxisLimitError


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture
def sup():
    clock = Clock()
    s = Supervisor({5: (0.0, 50.0), 6: (0.0, 60.0)}, {5: 1.0, 6: 1.0}, heartbeat_timeout_s=0.1, clock=clock)
    s.clock = clock
    trips = []
    s.add_trip_listener(trips.append)
    s.trips = trips
    return s


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_setpoint_outside_limits_always_trips(x):
    s = Supervisor({6: (0.0, 60.0)}, {6: 1.0})
    if 0.0 <= x <= 60.0:
        s.check_setpoint(6, x)
        assert s.allow_setpoints()
    else:
        with pytest.raises(AxisLimitError, match="axis 6 setpoint"):
            s.check_setpoint(6, x)
        assert not s.allow_setpoints() and s.tripped.cause is TripCause.SETPOINT_LIMIT


def test_first_trip_wins_and_listeners_run_once(sup):
    sup.check_following_error(6, 10.0, 8.5)
    sup.emcy(5, 0x2310)
    assert sup.tripped.cause is TripCause.FOLLOWING_ERROR and sup.tripped.axis == 6
    assert len(sup.trips) == 1
    with pytest.raises(AxisFaultError, match="axis 6 following error 1.500 exceeds the limit 1"):
        sup.raise_if_tripped()
    sup.reset()
    assert sup.allow_setpoints()
    sup.emcy(5, 0x2310)
    assert len(sup.trips) == 2 and sup.tripped.cause is TripCause.EMCY


def test_emcy_error_reset_is_not_a_fault(sup):
    sup.emcy(5, 0x0000)
    assert sup.allow_setpoints()


def test_heartbeat_timeout(sup):
    sup.monitor_heartbeats([5, 6])
    sup.clock.t += 0.08
    sup.heartbeat(5)
    assert sup.poll() is None
    sup.clock.t += 0.05  # 6 silent for 0.13 s
    trip = sup.poll()
    assert trip.cause is TripCause.HEARTBEAT_LOST and trip.axis == 6
    assert isinstance(trip.error(), AxisConnectionError)


def test_stale_segmentation_only_while_armed(sup):
    sup.clock.t += 10.0
    assert sup.poll() is None
    sup.arm_segmentation_watchdog(0.2)
    sup.clock.t += 0.15
    sup.feed_segmentation()
    sup.clock.t += 0.15
    assert sup.poll() is None
    sup.clock.t += 0.1
    trip = sup.poll()
    assert trip.cause is TripCause.STALE_SEGMENTATION and "250 ms ago, limit 200 ms" in trip.message
    sup.reset()
    sup.disarm_segmentation_watchdog()
    sup.clock.t += 5.0
    assert sup.poll() is None


def test_a_failing_listener_does_not_silence_the_others(sup):
    seen = []
    sup.add_trip_listener(lambda t: 1 / 0)
    sup.add_trip_listener(seen.append)
    sup.drive_fault(5, "statusword 0x0218")
    assert seen and seen[0].cause is TripCause.DRIVE_FAULT


def test_invalid_construction():
    with pytest.raises(ValueError):
        Supervisor({1: (5.0, 1.0)}, {})
    with pytest.raises(ValueError):
        Supervisor({1: (0.0, 1.0)}, {1: 0.0})


def test_a_host_stall_is_excused_from_heartbeat_silence_but_a_lost_drive_still_trips(sup):
    sup.monitor_heartbeats([5, 6])
    sup.clock.t += 0.35  # this process did not run for 0.34 s: no heartbeat could be read
    sup.excuse_host_stall(0.34)
    assert sup.poll() is None
    sup.heartbeat(6)  # the queued heartbeat of axis 6 is read; axis 5 stays silent
    sup.clock.t += 0.09
    assert sup.poll() is None  # 0.10 s of silence that this process saw: at the limit
    sup.clock.t += 0.02
    trip = sup.poll()
    assert trip.cause is TripCause.HEARTBEAT_LOST and trip.axis == 5
    assert "silent for 120 ms" in trip.message


def test_excusing_a_stall_never_moves_a_heartbeat_clock_past_now(sup):
    sup.monitor_heartbeats([5])
    sup.excuse_host_stall(5.0)
    sup.clock.t += 0.11
    assert sup.poll().cause is TripCause.HEARTBEAT_LOST


def test_a_gap_between_polls_is_taken_for_a_host_stall():
    clock = Clock()
    s = Supervisor({5: (0.0, 50.0)}, {5: 1.0}, heartbeat_timeout_s=0.1, clock=clock, poll_period_s=0.004)
    s.monitor_heartbeats([5])
    for _ in range(10):
        clock.t += 0.004
        s.heartbeat(5)
        assert s.poll() is None
    clock.t += 0.5  # no poll and no heartbeat read for half a second
    assert s.poll() is None  # excused: 0.004 s of that gap was this process running
    for _ in range(23):  # polled on time from here, and still no heartbeat: 0.096 s in all
        clock.t += 0.004
        assert s.poll() is None
    clock.t += 0.008  # silent for 0.104 s of running time
    assert s.poll().cause is TripCause.HEARTBEAT_LOST
    # Without a poll period nothing is excused.
    s2 = Supervisor({5: (0.0, 50.0)}, {5: 1.0}, heartbeat_timeout_s=0.1, clock=clock)
    s2.monitor_heartbeats([5])
    s2.poll()
    clock.t += 0.5
    assert s2.poll().cause is TripCause.HEARTBEAT_LOST
