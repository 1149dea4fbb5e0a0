"""CiA 402 backend against emulated drives on python-can's ``virtual`` bus.

Every test opens its own virtual channel, and the ``rig`` fixture closes backend, drives
and recorder, so no thread or bus outlives a test.
"""

from __future__ import annotations

import time
import uuid

import numpy as np
import pytest

from app.axes.base import BackendState, MotionOutcome
from app.axes.canopen import CanopenAxes, Cia402State
from app.axes.canopen.backend import _Stream
from app.axes.canopen.emulator import DriveBank, FrameRecorder, decode_controlwords, decode_targets, write_canopen_toml
from app.axes.supervision import TripCause
from app.errors import AxisConnectionError, AxisError, AxisFaultError, AxisLimitError, AxisTimeoutError, ConfigError
from app.planning import plan_move

pytestmark = pytest.mark.timeout(30)

QUICK_STOP_CW = 0x02


class Rig:
    def __init__(self, tmp_path, axes, node_ids=None, drive_extra=None, bank_nodes=None, per_node=None, **top):
        self.channel = f"venibot-test-{uuid.uuid4().hex[:10]}"
        self.toml = write_canopen_toml(
            tmp_path / f"{self.channel}.toml", axes, node_ids=node_ids, drive_extra=drive_extra, **top
        )
        nodes = bank_nodes if bank_nodes is not None else [(node_ids or {}).get(a, a) for a in axes]
        self.drive_options = {}
        self.bank = DriveBank(self.channel, nodes, per_node=per_node)
        self.recorder = FrameRecorder(self.channel)
        self.backend = CanopenAxes(
            real=True, canopen_config=self.toml, can_interface="virtual", can_channel=self.channel
        )

    def close(self):
        self.backend.close()
        self.bank.close()
        self.recorder.close()


@pytest.fixture
def rig(tmp_path):
    made: list[Rig] = []

    def make(axes=(5, 6), start=True, **kwargs) -> Rig:
        r = Rig(tmp_path, axes, **kwargs)
        made.append(r)
        if start:
            r.bank.start()
        return r

    yield make
    for r in reversed(made):
        r.close()
    # Clean shutdown: no control loop, poller, worker or emulator thread outlives a test.
    import threading

    def leftovers():
        names = [t.name for t in threading.enumerate()]
        # Our threads, and python-can notifiers of this file's virtual channels.
        return [n for n in names if n.startswith(("canopen-", "emulated-drives-")) or "venibot-test-" in n]

    assert wait_until(lambda: not leftovers(), 2.0), leftovers()


def wait_until(predicate, timeout_s=2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def move(backend, targets, velocity_scale=1.0):
    traj = plan_move(backend.status().positions(), targets, backend.axes_config, velocity_scale=velocity_scale)
    backend.follow(traj)
    return traj


def assert_quick_stopped_and_silent(r: Rig, since_s: float, nodes=(5, 6)):
    """Every node got a quick-stop controlword after ``since_s``, then no setpoint and
    no other controlword."""
    time.sleep(0.1)  # several control periods: a leaking stream would show
    frames = r.recorder.snapshot()
    for nid in nodes:
        cws = [f for f in decode_controlwords(frames, nid) if f[0] >= since_s]
        qs = [ts for ts, cw in cws if cw == QUICK_STOP_CW]
        assert qs, f"node {nid}: no quick-stop controlword after the trip"
        other = [f for f in cws if f[0] > qs[0] and f[1] != QUICK_STOP_CW]
        assert other == [], f"node {nid}: controlwords after the quick stop: {other[:3]}"
        setpoints = [f for f in decode_targets(frames, nid) if f[0] > qs[0]]
        assert setpoints == [], f"node {nid}: {len(setpoints)} setpoints after the quick stop: {setpoints[:3]}"
        assert wait_until(lambda n=nid: r.bank[n].state in (Cia402State.QUICK_STOP_ACTIVE, Cia402State.FAULT))


# -- nominal paths ------------------------------------------------------------------------
def test_connect_enable_disable_all_six_axes(rig):
    r = rig(axes=(1, 2, 3, 4, 5, 6))
    b = r.backend
    b.connect()
    assert b.status().state is BackendState.DISABLED
    assert b.transports() == {a: "pdo" for a in range(1, 7)}
    b.enable()
    assert set(b.drive_states().values()) == {Cia402State.OPERATION_ENABLED}
    assert all(s.enabled for s in b.status().axes.values())
    assert all(r.bank[n].mode_display == 8 for n in range(1, 7))
    b.disable([5])
    assert r.bank[5].state is Cia402State.SWITCH_ON_DISABLED
    assert r.bank[6].state is Cia402State.OPERATION_ENABLED
    b.disable()
    assert b.status().state is BackendState.DISABLED
    # Heartbeat producer configured by the backend.
    assert r.bank[1]._get(0x1017) == 25


def test_home_runs_each_axis_in_mode_6_and_returns_to_csp(rig):
    r = rig(per_node={5: {"initial_position_counts": 8000}, 6: {"initial_position_counts": 4000}})
    b = r.backend
    b.connect()
    assert b.status().axes[5].position == pytest.approx(8000 / 2048)
    b.home(timeout_s=5.0)
    assert b.wait(5.0) is MotionOutcome.SUCCEEDED, b.status().message
    st = b.status()
    assert st.axes[5].homed and st.axes[6].homed
    assert st.axes[5].position == pytest.approx(0.0) and st.axes[6].position == pytest.approx(0.0)
    assert r.bank[5].mode_display == 8 and r.bank[6].mode_display == 8
    # Homing was started with a rising edge of bit 4 and HALT (bit 8) clear.
    cws = [cw for _, cw in decode_controlwords(r.recorder.snapshot(), 6)]
    assert 0x1F in cws and all(not cw & 0x100 for cw in cws)


def test_planned_move_lands_on_target_and_stream_respects_limits(rig):
    r = rig()
    b = r.backend
    b.connect()
    b.enable()
    r.recorder.clear()
    traj = move(b, {5: 3.0, 6: 4.0})
    assert b.wait(traj.duration_s + 3.0) is MotionOutcome.SUCCEEDED, b.status().message
    pos = b.status().positions()
    assert abs(pos[5] - 3.0) <= 0.01 and abs(pos[6] - 4.0) <= 0.01
    frames = r.recorder.snapshot()
    period = 1.0 / b.config.control_rate_hz
    for axis, nid in ((5, 5), (6, 6)):
        lim = b.axes_config[axis]
        cpu = b.config[axis].counts_per_unit
        targets = np.array([t for _, t in decode_targets(frames, nid)], dtype=float) / cpu
        assert len(targets) >= len(traj) - 1
        assert targets.min() >= lim.min_position and targets.max() <= lim.max_position
        # Consecutive setpoints never step faster than max_velocity (one count of rounding).
        assert np.max(np.abs(np.diff(targets))) <= lim.max_velocity * period + 1.0 / cpu
        assert targets[-1] == pytest.approx(traj.final_position[axis], abs=1.0 / cpu)
    syncs = [m.timestamp for m in frames if m.arbitration_id == 0x80]
    assert len(syncs) >= len(traj) - 1


def test_trajectory_outside_limits_is_refused_before_anything_is_sent(rig):
    r = rig()
    b = r.backend
    b.connect()
    b.enable()
    traj = plan_move(b.status().positions(), {6: 5.0}, b.axes_config)
    bad = type(traj)(
        axes=traj.axes,
        time_s=traj.time_s,
        position=traj.position + 58.0,
        velocity=traj.velocity,
        acceleration=traj.acceleration,
        jerk=traj.jerk,
        rate_hz=traj.rate_hz,
        duration_s=traj.duration_s,
    )
    r.recorder.clear()
    with pytest.raises(AxisLimitError, match="axis 6 .*outside the software travel"):
        b.follow(bad)
    time.sleep(0.05)
    assert {t for _, t in decode_targets(r.recorder.snapshot(), 6)} <= {0}
    assert b.status().outcome is MotionOutcome.NONE


def test_trajectory_must_start_at_the_actual_position(rig):
    r = rig(per_node={6: {"initial_position_counts": 10240}})
    b = r.backend
    b.connect()
    traj = plan_move({6: 0.0}, {6: 5.0}, b.axes_config)
    with pytest.raises(AxisLimitError, match="starts at 0.000 mm but the axis is at 10.000"):
        b.follow(traj)


# -- supervision: every fault ends in quick stop, then silence -------------------------------
def start_move(r: Rig):
    b = r.backend
    b.connect()
    b.enable()
    move(b, {5: 8.0, 6: 10.0})
    assert wait_until(lambda: b.status().axes[6].position > 0.2)
    return b


def test_following_error_trips_quick_stop(rig):
    r = rig()
    b = start_move(r)
    t0 = time.time()
    r.bank[6].stalled = True
    assert b.wait(3.0) is MotionOutcome.FAULTED
    trip = b.supervisor.tripped
    # The host trips at 1x the limit on timely feedback; the drive at 1.5x (EMCY 0x8611)
    # when this loaded machine delivers its TPDOs late. Either names axis and cause.
    assert trip.axis == 6 and trip.cause in (TripCause.FOLLOWING_ERROR, TripCause.EMCY), trip.message
    with pytest.raises(AxisFaultError, match="axis 6 (following error|drive sent EMCY 0x8611 \\(following error)"):
        b.raise_if_faulted()
    assert_quick_stopped_and_silent(r, t0)
    # No further setpoints until reset: enable and follow refuse.
    with pytest.raises(AxisFaultError):
        b.enable()
    r.bank[6].stalled = False
    b.reset()
    assert b.status().state is BackendState.DISABLED
    assert set(b.drive_states().values()) == {Cia402State.SWITCH_ON_DISABLED}
    b.enable()
    traj = move(b, {6: 1.0})
    assert b.wait(traj.duration_s + 3.0) is MotionOutcome.SUCCEEDED


def enabled_with_late_tpdos(r: Rig, latency_syncs: int):
    """Connect and enable; then both drives send each TPDO ``latency_syncs`` SYNCs late."""
    r.backend.connect()
    r.backend.enable()
    for nid in (5, 6):
        r.bank[nid].tpdo_latency_syncs = latency_syncs
    return r.backend


def test_late_tpdos_are_checked_against_the_setpoint_of_the_sync_they_answer(rig):
    # Both drives answer 20 SYNCs late (80 ms at 250 Hz; a slow drive, a backed-up bus or a
    # busy host). Against the setpoint of the previous SYNC, axis 6 at 20 mm/s would trail
    # by 20 setpoint steps, 1.6 mm, over its 1 mm limit: a false trip.
    b = enabled_with_late_tpdos(rig(), 20)
    traj = move(b, {5: 10.0, 6: 20.0})
    assert b.wait(traj.duration_s + 3.0) is MotionOutcome.SUCCEEDED, b.status().message
    assert b.supervisor.tripped is None
    assert abs(b.status().positions()[6] - 20.0) <= 0.01


def test_a_stall_still_trips_when_tpdos_are_late(rig):
    r = rig()
    b = enabled_with_late_tpdos(r, 10)
    for nid in (5, 6):
        r.bank[nid].node.data_store[0x6065][0] = bytes(4)  # the drives' own window off: only the host checks
    move(b, {5: 8.0, 6: 10.0})
    assert wait_until(lambda: b.status().axes[6].position > 0.2)
    r.bank[6].stalled = True
    assert b.wait(5.0) is MotionOutcome.FAULTED
    trip = b.supervisor.tripped
    assert trip.cause is TripCause.FOLLOWING_ERROR and trip.axis == 6, trip.message


def test_syncs_sent_before_a_drive_first_answers_are_no_lag(rig):
    # A drive slow to start its PDOs after NMT start leaves the first SYNCs unanswered. Counted
    # as lag, those 40 SYNCs would have each TPDO of the move compared with the setpoint sent
    # 40 SYNCs earlier: at 20 mm/s axis 6 would seem up to 3 mm ahead of its setpoint.
    r = rig()
    for nid in (5, 6):
        r.bank[nid].unanswered_first_syncs = 40
    b = r.backend
    b.connect()
    b.enable()
    traj = move(b, {5: 10.0, 6: 20.0})
    assert b.wait(traj.duration_s + 3.0) is MotionOutcome.SUCCEEDED, b.status().message
    assert b.supervisor.tripped is None


def test_answer_lag_counts_unanswered_syncs_above_the_least_backlog():
    from app.axes.canopen.backend import _AnswerLag

    lag = _AnswerLag(horizon=4)
    assert [lag.update(b) for b in (3, 3, 5, 9)] == [0, 0, 2, 6]  # 3 SYNCs always in flight
    # A TPDO lost on the bus lifts the backlog for good: it counts as lag until the least
    # backlog of a whole horizon has forgotten the old value (4 to 8 updates here).
    assert [lag.update(b) for b in (4, 4, 4, 4, 4, 4, 4, 4)] == [1, 1, 1, 1, 0, 0, 0, 0]
    assert lag.update(2) == 0  # fewer in flight than ever: the new least


def test_heartbeat_loss_trips_with_connection_error(rig):
    r = rig()
    b = start_move(r)
    t0 = time.time()
    r.bank[5].stop_heartbeat()
    assert b.wait(3.0) is MotionOutcome.FAULTED
    trip = b.supervisor.tripped
    assert trip.cause is TripCause.HEARTBEAT_LOST and trip.axis == 5
    with pytest.raises(AxisConnectionError, match="axis 5 heartbeat lost"):
        b.raise_if_faulted()
    assert_quick_stopped_and_silent(r, t0)


def test_a_stall_of_this_process_is_not_a_lost_drive(rig, caplog):
    # A GC pause or a loaded scheduler stops the control loop: no SYNC goes out, so no drive
    # can answer one. Counted in unanswered SYNCs, that is not feedback loss.
    r = rig()
    b = r.backend
    b.connect()
    b.enable()
    poll, stalled = b.supervisor.poll, []

    def stall_once():
        if not stalled:
            stalled.append(time.monotonic())
            time.sleep(2.0 * b.config.feedback_timeout_ms / 1000.0)
        poll()

    b.supervisor.poll = stall_once
    with caplog.at_level("WARNING", logger="app.axes.canopen.backend"):
        assert wait_until(lambda: stalled and b.syncs_sent > 0 and time.monotonic() - stalled[0] > 0.8, 3.0)
        time.sleep(0.1)  # ticks after the stall, with the drives' feedback back
    assert b.supervisor.tripped is None, b.supervisor.tripped
    assert b.status().state is BackendState.IDLE
    assert "control loop stalled" in caplog.text


def test_a_stall_of_this_process_is_not_a_lost_heartbeat(rig):
    # A whole-process stall: neither the control loop nor the bus reader runs, so the
    # drives' heartbeats wait unread. The control loop's overrun is not drive silence.
    r = rig()
    b = r.backend
    b.connect()
    b.enable()
    poll, heartbeat, stalling = b.supervisor.poll, b.supervisor.heartbeat, []
    stall_s = 2.0 * b.config.heartbeat_timeout_ms / 1000.0

    def unread_while_stalled(axis, now_s=None):
        if not (stalling and stalling[-1] is None):
            heartbeat(axis, now_s)

    def stall_once():
        if not stalling:
            stalling.append(None)
            time.sleep(stall_s)
            stalling.append(time.monotonic())
        poll()

    b.supervisor.heartbeat, b.supervisor.poll = unread_while_stalled, stall_once
    assert wait_until(lambda: len(stalling) == 2, 3.0)
    time.sleep(0.1)
    assert b.supervisor.tripped is None, b.supervisor.tripped
    # A drive lost after the stall is still found.
    r.bank[5].stop_heartbeat()
    assert wait_until(lambda: b.supervisor.tripped is not None, 3.0)
    assert b.supervisor.tripped.cause is TripCause.HEARTBEAT_LOST and b.supervisor.tripped.axis == 5


def test_a_drive_that_stops_answering_sync_still_trips(rig):
    r = rig()
    b = r.backend
    b.connect()
    b.enable()
    r.bank[5].tpdo_enabled = False  # alive (heartbeat), deaf to SYNC
    assert wait_until(lambda: b.supervisor.tripped is not None, 3.0)
    trip = b.supervisor.tripped
    assert trip.cause is TripCause.FEEDBACK_LOST and trip.axis == 5
    assert "SYNCs unanswered" in trip.message


def test_emcy_trips_quick_stop(rig):
    r = rig()
    b = start_move(r)
    t0 = time.time()
    r.bank[5].node.emcy.send(0x4310, 0x08)  # temperature warning from the drive
    assert b.wait(3.0) is MotionOutcome.FAULTED
    trip = b.supervisor.tripped
    assert trip.cause is TripCause.EMCY and trip.axis == 5
    assert "0x4310" in b.status().message
    assert_quick_stopped_and_silent(r, t0)


def test_statusword_fault_bit_trips_quick_stop(rig):
    r = rig()
    b = start_move(r)
    t0 = time.time()
    r.bank[6].raise_fault(0x3210, emcy=False)  # no EMCY: only the statusword tells
    assert b.wait(3.0) is MotionOutcome.FAULTED
    trip = b.supervisor.tripped
    assert trip.cause is TripCause.DRIVE_FAULT and trip.axis == 6
    assert b.status().axes[6].fault.startswith("drive fault")
    assert_quick_stopped_and_silent(r, t0, nodes=(5,))
    assert r.bank[6].state is Cia402State.FAULT
    b.reset()  # fault reset (transition 15)
    assert r.bank[6].state is Cia402State.SWITCH_ON_DISABLED
    b.enable()


def test_out_of_limit_setpoint_in_the_stream_is_never_sent(rig):
    r = rig()
    b = r.backend
    b.connect()
    b.enable()
    t0 = time.time()
    # Bypass follow()'s up-front check: the control loop's own check is the last line.
    b._stream = _Stream((6,), np.array([[0.0], [0.004], [75.0], [0.01]]))
    assert wait_until(lambda: b.supervisor.tripped is not None)
    trip = b.supervisor.tripped
    assert trip.cause is TripCause.SETPOINT_LIMIT and trip.axis == 6
    assert "75.0000 is outside the limits 0–60" in trip.message
    targets = [t for ts, t in decode_targets(r.recorder.snapshot(), 6) if ts >= t0]
    assert max(targets) < 60 * 1024
    assert_quick_stopped_and_silent(r, t0)


def test_stale_segmentation_during_insertion_trips(rig):
    r = rig()
    b = start_move(r)
    b.arm_segmentation_watchdog(0.06)
    for _ in range(5):
        b.feed_segmentation()
        time.sleep(0.02)
    assert b.supervisor.tripped is None
    t0 = time.time()
    assert b.wait(3.0) is MotionOutcome.FAULTED  # feeding stopped
    trip = b.supervisor.tripped
    assert trip.cause is TripCause.STALE_SEGMENTATION
    assert trip.time_s - (b.supervisor._last_segmentation_s) < 0.06 + 2 * b.config.period_s + 0.05
    assert_quick_stopped_and_silent(r, t0)


def test_estop_latency_and_latch(rig):
    r = rig()
    b = start_move(r)
    called = time.time()
    b.quick_stop("test E-stop")
    assert b.wait(2.0) is MotionOutcome.STOPPED
    assert b.status().state is BackendState.QUICK_STOP

    def first_quick_stop(nid):
        stamps = [ts for ts, cw in decode_controlwords(r.recorder.snapshot(), nid) if cw == QUICK_STOP_CW]
        return min(stamps) if stamps else None

    assert wait_until(lambda: first_quick_stop(5) is not None and first_quick_stop(6) is not None)
    last_qs = max(first_quick_stop(5), first_quick_stop(6))
    # Promptly, not at the end of the move (it had seconds to go). The 10 ms target itself is
    # measured by `venibot bench --suite canopen`, not by a timed unit test that a loaded CI
    # machine can fail.
    assert last_qs - called < 0.25
    assert_quick_stopped_and_silent(r, called)
    with pytest.raises(AxisError):
        move(b, {6: 1.0})
    b.reset()
    b.enable()


# -- bus loss and reconnect -----------------------------------------------------------------
def test_reconnect_after_the_drives_vanish(rig):
    r = rig()
    b = start_move(r)
    r.bank.close()  # cable pulled: the drives go silent
    assert b.wait(3.0) is MotionOutcome.FAULTED
    with pytest.raises(AxisConnectionError, match="heartbeat lost|no TPDO"):
        b.raise_if_faulted()
    with pytest.raises(AxisTimeoutError):
        b.reset()  # nobody answers
    r.bank.start()  # cable back (the drives rebooted)
    b.connect()
    assert b.status().state is BackendState.DISABLED
    b.enable()
    traj = move(b, {5: 0.5})
    # A generous bound (wait returns when the move ends): once, with the full suite and a
    # training run on two cores, 3 s were not enough for the emulated drives' threads.
    assert b.wait(traj.duration_s + 15.0) is MotionOutcome.SUCCEEDED


def test_adapter_loss_is_a_bus_error_and_connect_recovers(rig):
    r = rig()
    b = r.backend
    b.connect()
    b.enable()
    b._network.bus.shutdown()  # the USB adapter is unplugged under us
    assert wait_until(lambda: b.supervisor.tripped is not None)
    assert b.supervisor.tripped.cause in (TripCause.BUS_ERROR, TripCause.HEARTBEAT_LOST, TripCause.FEEDBACK_LOST)
    assert b.status().state is BackendState.FAULT
    b.connect()
    b.enable()
    assert set(b.drive_states().values()) == {Cia402State.OPERATION_ENABLED}


# -- drives without PDOs, SDO abort, silent drive ---------------------------------------------
def test_drive_without_pdo_mapping_falls_back_to_sdo_and_profile_position(rig):
    r = rig(per_node={6: {"pdo_configurable": False}})
    b = r.backend
    b.connect()
    assert b.transports() == {5: "pdo", 6: "sdo"}
    b.home(timeout_s=5.0)
    assert b.wait(5.0) is MotionOutcome.SUCCEEDED, b.status().message
    assert r.bank[6].mode_display == 1  # profile position
    traj = move(b, {5: 1.0, 6: 2.0})
    assert b.wait(traj.duration_s + 5.0) is MotionOutcome.SUCCEEDED, b.status().message
    pos = b.status().positions()
    assert abs(pos[5] - 1.0) <= 0.01 and abs(pos[6] - 2.0) <= 0.01
    # Quick stop reaches the SDO-only drive too.
    b.quick_stop("test")
    assert wait_until(lambda: r.bank[6].state is Cia402State.QUICK_STOP_ACTIVE, 1.0)


def test_pdo_required_refuses_a_drive_without_pdos(rig):
    r = rig(per_node={6: {"pdo_configurable": False}}, pdo="required")
    with pytest.raises(AxisFaultError, match="axis 6 .*refused SDO write 0x1"):
        r.backend.connect()
    assert r.backend.status().state is BackendState.DISCONNECTED


def test_sdo_abort_on_configuration_is_a_clear_error_and_nothing_moves(rig):
    r = rig(start=False)
    r.bank[6].sdo_aborts[(0x6085, 0)] = 0x06090031
    r.bank.start()
    with pytest.raises(AxisFaultError, match=r"axis 6 \(node 6\).*0x6085.*0x06090031.*too high"):
        r.backend.connect()
    assert r.bank[5].state is Cia402State.SWITCH_ON_DISABLED
    frames = r.recorder.snapshot()
    assert decode_controlwords(frames, 5) == [] and decode_targets(frames, 5) == []


def test_optional_objects_missing_or_read_only_are_skipped(rig, caplog):
    # Another drive: no communication cycle period, no drive-side following error window,
    # and a fixed interpolation period and software limits. The host's own checks remain.
    r = rig(start=False)
    aborts = r.bank[6].sdo_aborts
    aborts[(0x1006, 0)] = aborts[(0x6065, 0)] = 0x06020000  # object does not exist
    aborts[(0x60C2, 1)] = aborts[(0x607D, 1)] = aborts[(0x607D, 2)] = 0x06010002  # read-only
    r.bank.start()
    b = r.backend
    b.connect()
    assert "axis 6 (node 6): optional object 0x607D:01" in caplog.text and "read-only" in caplog.text
    b.enable()
    traj = move(b, {5: 2.0, 6: 3.0})
    assert b.wait(traj.duration_s + 3.0) is MotionOutcome.SUCCEEDED, b.status().message


def test_a_read_only_required_object_is_a_clear_error(rig):
    r = rig(start=False)
    r.bank[6].sdo_aborts[(0x1017, 0)] = 0x06010002  # heartbeat producer time fixed: no supervision
    r.bank.start()
    with pytest.raises(AxisFaultError, match=r"axis 6 \(node 6\).*0x1017.*0x06010002"):
        r.backend.connect()
    assert r.bank[5].state is Cia402State.SWITCH_ON_DISABLED


def test_wrong_node_id_times_out_naming_the_axis(rig):
    r = rig(node_ids={5: 5, 6: 16}, bank_nodes=[5, 6])
    t0 = time.monotonic()
    with pytest.raises(AxisTimeoutError, match=r"axis 6 \(node 16\): no answer .*0x1000.*node id"):
        r.backend.connect()
    assert time.monotonic() - t0 < 2.0
    assert r.bank[5].state is Cia402State.SWITCH_ON_DISABLED and r.bank[5].received_rpdo == 0


def test_drive_that_stops_answering_during_enable_stops_the_others(rig):
    r = rig(axes=(4, 5, 6), per_node={6: {"state_delay_s": 2.0}}, state_timeout_s=0.2)
    b = r.backend
    b.connect()
    with pytest.raises(AxisTimeoutError, match="axis 6 .*transition 2"):
        b.enable()
    assert b.status().state is BackendState.FAULT
    assert wait_until(lambda: r.bank[4].state is r.bank[5].state is Cia402State.QUICK_STOP_ACTIVE)
    with pytest.raises(AxisTimeoutError, match="transition 2"):
        b.raise_if_faulted()


# -- EPOS4 pitfalls ---------------------------------------------------------------------------
def test_slow_mode_switch_is_waited_for_not_assumed(rig):
    r = rig(per_node={6: {"mode_switch_delay_s": 0.2}})
    b = r.backend
    b.connect()
    b.enable()  # waits for 0x6061 to show 8 before enabling
    assert r.bank[6].mode_display == 8
    b.home([6], timeout_s=5.0)
    assert b.wait(5.0) is MotionOutcome.SUCCEEDED, b.status().message


def test_mode_switch_that_never_shows_is_a_timeout(rig):
    r = rig(per_node={6: {"mode_switch_delay_s": 5.0}}, mode_timeout_s=0.2)
    with pytest.raises(AxisTimeoutError, match="0x6061 shows 0, not 8"):
        r.backend.connect() or r.backend.enable()


def test_homing_with_halt_sensitive_drive(rig):
    r = rig(per_node={5: {"ignore_homing_start": True, "initial_position_counts": 3000}})
    b = r.backend
    b.connect()
    b.home([5], timeout_s=3.0)
    assert b.wait(3.0) is MotionOutcome.SUCCEEDED, b.status().message
    assert b.status().axes[5].position == pytest.approx(0.0)


def test_homing_error_and_homing_timeout(rig):
    r = rig(per_node={5: {"homing_duration_s": 10.0}, 6: {}})
    b = r.backend
    b.connect()
    r.bank[6].fail_homing = True
    b.home([6], timeout_s=3.0)
    assert b.wait(3.0) is MotionOutcome.FAULTED
    with pytest.raises(AxisFaultError, match="axis 6 .*homing error"):
        b.raise_if_faulted()
    r.bank[6].fail_homing = False
    b.reset()
    b.home([5], timeout_s=0.3)
    assert b.wait(3.0) is MotionOutcome.TIMED_OUT
    with pytest.raises(AxisTimeoutError, match="axis 5 .*homing .*not attained within 0.3 s"):
        b.raise_if_faulted()
    assert wait_until(lambda: r.bank[5].state is Cia402State.QUICK_STOP_ACTIVE)


def test_slow_transitions_are_waited_for_event_driven(rig):
    r = rig(per_node={5: {"state_delay_s": 0.15}})
    b = r.backend
    b.connect()
    t0 = time.monotonic()
    b.enable()
    elapsed = time.monotonic() - t0
    assert r.bank[5].state is Cia402State.OPERATION_ENABLED
    assert elapsed >= 3 * 0.15  # transitions 2, 3, 4 each took the drive 0.15 s


# -- opt-in and listeners -------------------------------------------------------------------
def test_never_connects_without_real(tmp_path):
    toml = write_canopen_toml(tmp_path / "c.toml")
    b = CanopenAxes(canopen_config=toml, can_interface="virtual", can_channel="unused")
    with pytest.raises(ConfigError, match="--real"):
        b.connect()


def test_listeners_see_state_changes(rig):
    r = rig()
    b = r.backend
    seen = []
    unsubscribe = b.subscribe(lambda s: seen.append(s.state))
    b.connect()
    b.enable()
    b.quick_stop("listener test")
    unsubscribe()
    b.reset()
    assert BackendState.DISABLED in seen and BackendState.IDLE in seen and BackendState.QUICK_STOP in seen
    assert seen[-1] is BackendState.QUICK_STOP


def test_estop_from_an_unconnected_backend_reaches_the_drives(rig):
    r = rig()
    r.backend.connect()
    r.backend.enable()
    other = CanopenAxes(real=True, canopen_config=r.toml, can_interface="virtual", can_channel=r.channel)
    other.quick_stop("second console")  # never connected: SDO quick stop to every node
    assert wait_until(lambda: r.bank[5].state is r.bank[6].state is Cia402State.QUICK_STOP_ACTIVE)
    assert other.supervisor.tripped.cause is TripCause.E_STOP
    # The connected session sees its drives leave "operation enabled" uncommanded and
    # trips instead of re-enabling them with its cyclic controlword (transition 16).
    assert wait_until(lambda: r.backend.supervisor.tripped is not None)
    assert "left operation enabled without a command" in r.backend.supervisor.tripped.message
    time.sleep(0.05)
    assert r.bank[5].state is r.bank[6].state is Cia402State.QUICK_STOP_ACTIVE


def test_profile_position_mode_with_pdos(rig):
    r = rig(mode="pp")
    b = r.backend
    b.connect()
    b.enable()
    assert r.bank[5].mode_display == 1
    traj = move(b, {5: 1.5, 6: 2.5})
    assert b.wait(traj.duration_s + 5.0) is MotionOutcome.SUCCEEDED, b.status().message
    pos = b.status().positions()
    assert abs(pos[5] - 1.5) <= 0.01 and abs(pos[6] - 2.5) <= 0.01


def test_trajectory_at_another_rate_is_resampled_to_the_control_rate(rig):
    r = rig()
    b = r.backend
    b.connect()
    b.enable()
    traj = plan_move(b.status().positions(), {6: 2.0}, b.axes_config, rate_hz=1000.0)
    r.recorder.clear()
    b.follow(traj)
    assert b.wait(traj.duration_s + 3.0) is MotionOutcome.SUCCEEDED, b.status().message
    streamed = [t for _, t in decode_targets(r.recorder.snapshot(), 6)]
    # One setpoint per 4 ms SYNC, not per 1 ms sample.
    assert len(streamed) < len(traj) / 2
    assert abs(b.status().positions()[6] - 2.0) <= 0.01


def test_failed_connect_quick_stops_drives_left_enabled(rig):
    r = rig(axes=(5, 6))
    first = r.backend
    first.connect()
    first.enable()
    first._teardown()  # the first session dies without disabling: drives stay enabled
    assert r.bank[5].state is Cia402State.OPERATION_ENABLED
    toml = write_canopen_toml(r.toml.with_name("bad.toml"), (5, 6), node_ids={6: 26})
    second = CanopenAxes(real=True, canopen_config=toml, can_interface="virtual", can_channel=r.channel)
    with pytest.raises(AxisTimeoutError, match="node 26"):
        second.connect()
    assert wait_until(lambda: r.bank[5].state is Cia402State.QUICK_STOP_ACTIVE)
    # And the next session finds it quick-stopped: latched until reset.
    third = CanopenAxes(real=True, canopen_config=r.toml, can_interface="virtual", can_channel=r.channel)
    try:
        third.connect()
        assert third.status().state is BackendState.QUICK_STOP
        with pytest.raises(AxisFaultError):
            third.enable()
        third.reset()
        third.enable()
    finally:
        third.close()


def test_backend_follows_the_protocol_and_the_factory(tmp_path):
    from app.axes import create_backend
    from app.axes.base import AxesBackend

    toml = write_canopen_toml(tmp_path / "c.toml")
    b = create_backend("canopen", canopen_config=str(toml), can_interface="virtual", can_channel="unused")
    assert isinstance(b, AxesBackend) and isinstance(b, CanopenAxes)
    assert b.real is False  # the factory never opts in by itself
    with pytest.raises(ConfigError, match="do not apply"):
        create_backend("canopen", servo=None)


def test_a_tripped_backend_never_sends_enabling_controlwords(rig):
    r = rig()
    b = r.backend
    b.connect()
    b.quick_stop("test")
    r.recorder.clear()
    with pytest.raises(AxisFaultError):
        b._enable_one(b._axes[5])  # as a worker half-way through a command would
    time.sleep(0.05)
    assert [cw for _, cw in decode_controlwords(r.recorder.snapshot(), 5) if cw not in (0x00, 0x02, 0x80)] == []
    assert r.bank[5].state is Cia402State.SWITCH_ON_DISABLED


def test_drive_that_cannot_map_the_mode_display_keeps_pdos(rig):
    r = rig(per_node={6: {"tpdo_maps_mode": False, "mode_switch_delay_s": 0.1}})
    b = r.backend
    b.connect()
    assert b.transports() == {5: "pdo", 6: "pdo"}
    b.home(timeout_s=5.0)
    assert b.wait(5.0) is MotionOutcome.SUCCEEDED, b.status().message
    assert r.bank[6].mode_display == 8
    traj = move(b, {6: 1.0})
    assert b.wait(traj.duration_s + 3.0) is MotionOutcome.SUCCEEDED, b.status().message
    assert abs(b.status().positions()[6] - 1.0) <= 0.01


def test_random_trajectories_leaving_the_travel_are_refused_whole(rig):
    """Property (seeded): one sample outside the travel anywhere -> AxisLimitError and
    not a single setpoint of it on the bus."""
    r = rig()
    b = r.backend
    b.connect()
    b.enable()
    rng = np.random.default_rng(1234)
    base = plan_move(b.status().positions(), {5: 0.0, 6: 0.0}, b.axes_config)
    r.recorder.clear()
    for _ in range(40):
        n = int(rng.integers(2, 200))
        pos = np.zeros((n, 2))
        pos[1:, :] = rng.uniform(0.0, 40.0, size=(n - 1, 2))
        i, k = int(rng.integers(1, n)), int(rng.integers(0, 2))
        lim = b.config[(5, 6)[k]]
        pos[i, k] = lim.max_position + rng.uniform(1e-3, 100.0) if rng.random() < 0.5 else -rng.uniform(1e-3, 100.0)
        traj = type(base)(
            axes=(5, 6),
            time_s=np.arange(n) / 250.0,
            position=pos,
            velocity=np.zeros((n, 2)),
            acceleration=np.zeros((n, 2)),
            jerk=np.zeros((n, 2)),
            rate_hz=250.0,
            duration_s=(n - 1) / 250.0,
        )
        with pytest.raises(AxisLimitError, match=f"axis {(5, 6)[k]} sample {i} "):
            b.follow(traj)
    time.sleep(0.05)
    frames = r.recorder.snapshot()
    assert {t for _, t in decode_targets(frames, 5)} <= {0} and {t for _, t in decode_targets(frames, 6)} <= {0}
    assert b.supervisor.allow_setpoints()  # refused up front: nothing had to be stopped


def test_quick_stop_option_code_2_drive_ends_switch_on_disabled(rig):
    """CiA 402 default option code 2: after the ramp the drive disables itself (12)."""
    r = rig(start=False)
    for nid in (5, 6):
        r.bank[nid].node.data_store.setdefault(0x605A, {})[0] = (2).to_bytes(2, "little", signed=True)
    r.bank.start()
    b = start_move(r)
    b.quick_stop("option code 2")
    assert b.wait(2.0) is MotionOutcome.STOPPED
    assert wait_until(lambda: r.bank[5].state is r.bank[6].state is Cia402State.SWITCH_ON_DISABLED)
    b.reset()
    b.enable()
    traj = move(b, {6: b.status().positions()[6] + 0.5})
    assert b.wait(traj.duration_s + 3.0) is MotionOutcome.SUCCEEDED, b.status().message
