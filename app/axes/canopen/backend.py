"""The real axes: Maxon EPOS4 (or any CiA 402 position drive) over CANopen.

python-canopen does the CiA 301 services — SDO, NMT, EMCY, the bus notifier — and this
module owns everything timing-critical: the PDO frames (RPDO1 = controlword 0x6040,
sent on change; RPDO2 = target position 0x607A, one per SYNC; TPDO1 = statusword 0x6041
+ position actual 0x6064 + mode display 0x6061, sent on every SYNC), the SYNC producer at the control rate, the CiA 402
state machine driver (event-driven waits on fresh statuswords with our own timeouts,
transition numbers from :mod:`.cia402`), homing, cyclic synchronous position streaming
and the profile position fallback. ``canopen.BaseNode402`` is deliberately not used: it
falls back to slow SDO polling when 0x6040/0x6041/0x6060/0x6061 are not PDO-mapped and
runs its transitions and fault reset on fixed sleeps.

Threads: the python-can notifier (TPDO, heartbeat and EMCY callbacks), one control
thread (SYNC + RPDOs every period, supervision poll, CSP streaming), one SDO poller only
for drives without PDOs, and one worker per long command (home / follow).

Safety: every setpoint is checked against the drive's software travel (inside
``axes.toml``) before it is sent; any supervision trip sends quick stop to every axis
from the thread that detected it, latches, and blocks all further setpoints until
:meth:`CanopenAxes.reset`. The backend never connects without ``real=True``.
"""

from __future__ import annotations

import logging
import math
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import numpy as np

from app.axes.base import AxesStatus, AxisState, BackendState, MotionOutcome, StatusListener
from app.axes.canopen.bus import BusSettings, describe, open_bus
from app.axes.canopen.cia402 import (
    CHANGE_SET_IMMEDIATELY,
    HOMING_ATTAINED,
    HOMING_ERROR,
    HOMING_START,
    NEW_SETPOINT,
    PDO_COB_ID_INVALID,
    SDO_ABORT_NAMES,
    Cia402State,
    Command,
    Od,
    OperationMode,
    Statusword,
    next_transition,
    pdo_map_entry,
)
from app.axes.canopen.config import CanopenConfig, DriveConfig, MotionMode, PdoUse, load_canopen_config
from app.axes.supervision import Supervisor, Trip, TripCause
from app.config import AxesConfig, load_axes_config
from app.errors import (
    AxisConnectionError,
    AxisError,
    AxisFaultError,
    AxisLimitError,
    AxisTimeoutError,
    ConfigError,
)
from app.observe import Listeners
from app.planning.trajectory import SampledTrajectory

logger = logging.getLogger(__name__)

S = Cia402State
_RPDO1 = struct.Struct("<H")  # controlword: sent only when the host commands a change
_RPDO2 = struct.Struct("<i")  # target position: one per SYNC while streaming (CSP)
_TPDO1 = struct.Struct("<Hib")  # statusword, position actual, modes of operation display
_SYNC_COB_ID = 0x80
#: Setpoints held while enabled but idle are re-sent every period (drives in CSP expect
#: one per SYNC); this is the controlword while enabled: enable operation, HALT clear.
_CW_ENABLED = int(Command.ENABLE_OPERATION)
#: How close the trajectory start must be to the actual position, in axis units.
_START_TOLERANCE = 0.05
#: Objects some CiA 402 drives lack; a drive that refuses them is still usable.
#: (The host checks travel and following error itself; the drive's copies are backstops.)
_OPTIONAL_OBJECTS = {
    Od.COMMUNICATION_CYCLE_PERIOD,
    Od.INTERPOLATION_TIME_PERIOD,
    Od.SOFTWARE_POSITION_LIMIT,
    Od.FOLLOWING_ERROR_WINDOW,
    Od.MAX_PROFILE_VELOCITY,
    Od.HOMING_SPEEDS,
    Od.HOMING_ACCELERATION,
}
_NOT_IN_OD = {0x06020000, 0x06090011}
#: "Attempt to write a read only object": an optional object the drive fixes itself.
_READ_ONLY = 0x06010002
#: Controlwords that only stop or reset, allowed while supervision is tripped.
_ALWAYS_ALLOWED_CW = {int(Command.DISABLE_VOLTAGE), int(Command.QUICK_STOP), int(Command.FAULT_RESET)}
#: Drive following error window 0x6065 = this x the host's following_error_limit.
_DRIVE_WINDOW_FACTOR = 1.5
#: CiA 402 emergency codes that python-canopen names only by their CiA 301 class ("Monitoring").
_DRIVE_PROFILE_EMCY = {0x8611: "following error", 0x8612: "reference limit"}
#: How long the least SYNC backlog of a drive is remembered (see :class:`_AnswerLag`).
_ANSWER_LAG_HORIZON_S = 10.0


class _AnswerLag:
    """Which SYNC a drive's latest TPDO answers, counted back from the newest SYNC sent.

    A synchronous TPDO answers one SYNC each. ``syncs_sent - tpdos_received`` is then a
    constant while every answer is processed before the next SYNC goes out, and grows by
    one for each SYNC still unanswered when the drive (or this host's bus thread) runs
    late. The lag is that backlog above its least value over the last ``horizon`` to
    ``2 * horizon`` updates, so a TPDO lost on the bus widens it by one for at most that
    long.
    """

    def __init__(self, horizon: int) -> None:
        self.horizon = max(1, int(horizon))
        self.reset()

    def reset(self) -> None:
        """Forget every backlog seen (a new connection)."""
        self._previous: int | None = None  # least backlog of the last full bucket
        self._current: int | None = None
        self._count = 0

    def update(self, backlog: int) -> int:
        """Record this tick's backlog; returns the lag in SYNCs (0: the newest SYNC answered)."""
        self._current = backlog if self._current is None else min(self._current, backlog)
        least = self._current if self._previous is None else min(self._previous, self._current)
        self._count += 1
        if self._count >= self.horizon:
            self._previous, self._current, self._count = self._current, None, 0
        return backlog - least


class _Axis:
    """Mutable run-time record of one drive (guarded by the backend's lock)."""

    def __init__(self, cfg: DriveConfig, window: int, horizon: int) -> None:
        self.cfg = cfg
        self.node = None  # canopen.RemoteNode
        self.sdo_lock = threading.Lock()
        self.pdo = False
        self.mode = MotionMode.CSP
        self.statusword = 0
        self.state = S.NOT_READY_TO_SWITCH_ON
        self.position_counts = 0
        self.mode_display = 0
        self.mode_in_tpdo = True  # 0x6061 mapped into TPDO1 (else read over SDO when needed)
        self.feedback_count = 0  # bumps on every fresh statusword
        self.feedback_time_s = 0.0
        self.feedback_sync = 0  # SYNCs sent when that statusword arrived
        self.tpdo_count = 0  # synchronous TPDOs received (one answers one SYNC)
        self.velocity = 0.0
        self.controlword = 0
        self.target_counts = 0
        self.setpoint = 0.0  # last commanded position, axis unit
        #: CSP setpoints sent, one per SYNC, newest last (bounded by the feedback timeout).
        self.sent_setpoints: deque[float] = deque([0.0], maxlen=max(1, window))
        self.answer_lag = _AnswerLag(horizon)
        self.active = False  # RPDOs are sent cyclically (enabling / enabled)
        self.expect_enabled = False  # we enabled it; leaving OPERATION_ENABLED uncommanded trips
        self.homed = False
        self.nmt_state = 0
        self.nmt_supervised = False  # set once we have seen it OPERATIONAL after our NMT start

    @property
    def axis(self) -> int:
        return self.cfg.axis

    def hold_here(self) -> None:
        """Command the actual position and forget the setpoints sent before."""
        self.target_counts = self.position_counts
        self.setpoint = self.position
        self.sent_setpoints.clear()
        self.sent_setpoints.append(self.setpoint)

    def answered_setpoint(self, lag: int) -> float:
        """The setpoint sent with the SYNC ``lag`` SYNCs before the newest (the oldest kept if older)."""
        return self.sent_setpoints[-1 - min(lag, len(self.sent_setpoints) - 1)]

    @property
    def position(self) -> float:
        return self.cfg.from_counts(self.position_counts)

    def label(self) -> str:
        return f"axis {self.cfg.axis} (node {self.cfg.node_id})"


class _Stream:
    """A CSP setpoint stream the control thread plays, one row per period."""

    def __init__(self, axes: tuple[int, ...], positions: np.ndarray) -> None:
        self.axes = axes
        self.positions = positions  # (N, K) axis units
        self.index = 0
        self.done = threading.Event()

    def next_row(self) -> np.ndarray | None:
        if self.index >= self.positions.shape[0]:
            self.done.set()
            return None
        row = self.positions[self.index]
        self.index += 1
        return row


class CanopenAxes:
    """CiA 402 axes over CANopen; follows :class:`app.axes.base.AxesBackend`.

    Parameters
    ----------
    real : bool
        Must be ``True`` (the CLI's ``--real``); the backend refuses to connect otherwise.
    canopen_config : path, CanopenConfig or None
        Per-drive settings (default ``resources/canopen.toml``).
    axes_config : path, AxesConfig or None
        Limits (default ``resources/axes.toml``).
    can_interface, can_channel, can_bitrate, can_config :
        Bus overrides; anything not given comes from python-can's configuration
        (``CAN_INTERFACE`` / ``CAN_CHANNEL`` / ``CAN_BITRATE`` / ``CAN_CONFIG``,
        ``~/.canrc``); ``can_config`` is a python-can config file path.
    spin_s : float
        The control thread sleeps until this long before each deadline, then spins,
        to cut SYNC jitter (0 disables spinning).
    switch_interval_s : float or None
        While connected, the interpreter's thread switch interval
        (``sys.setswitchinterval``) is lowered to this (default 0.5 ms; Python's is
        5 ms), so the control thread gets the GIL within a fraction of a period even
        when other threads are busy. ``None`` leaves it alone. Restored on close.

    Raises
    ------
    ConfigError
        If a configuration file is malformed (at construction).
    """

    name = "canopen"

    def __init__(
        self,
        *,
        real: bool = False,
        canopen_config: str | Path | CanopenConfig | None = None,
        axes_config: str | Path | AxesConfig | None = None,
        can_interface: str | None = None,
        can_channel: str | None = None,
        can_bitrate: int | None = None,
        can_config: str | None = None,
        spin_s: float = 0.0003,
        switch_interval_s: float | None = 0.0005,
    ) -> None:
        self.real = bool(real)
        axes = axes_config if isinstance(axes_config, AxesConfig) else load_axes_config(axes_config)
        if isinstance(canopen_config, CanopenConfig):
            self.config = canopen_config
        else:
            self.config = load_canopen_config(canopen_config, axes)
        self.axes_config = axes
        self.bus_settings = BusSettings(can_interface, can_channel, can_bitrate, can_config)
        self.spin_s = max(0.0, float(spin_s))
        self.switch_interval_s = switch_interval_s
        self._saved_switch_interval: float | None = None
        # A TPDO answering a SYNC older than the feedback timeout is no better than none.
        window = max(2, math.ceil(self.config.feedback_timeout_ms / 1000.0 / self.config.period_s))
        horizon = max(1, round(_ANSWER_LAG_HORIZON_S / self.config.period_s))
        self._axes: dict[int, _Axis] = {a: _Axis(cfg, window, horizon) for a, cfg in self.config.drives.items()}
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._state = BackendState.DISCONNECTED
        self._outcome = MotionOutcome.NONE
        self._message = ""
        self._error: AxisError | None = None
        self._listeners: Listeners[AxesStatus] = Listeners("axes")
        self._network = None
        self._bus_name = ""
        self._control: threading.Thread | None = None
        self._poller: threading.Thread | None = None
        self._worker: threading.Thread | None = None
        self._stop = threading.Event()
        self._cancel = threading.Event()
        self._stream: _Stream | None = None
        self._t0 = time.monotonic()
        self._last_notify_s = 0.0
        #: Monotonic time of the last SYNC sent (for the bench and tests).
        self.last_sync_s = 0.0
        #: SYNC frames sent since the backend was made (feedback age is counted in them too).
        self.syncs_sent = 0
        self.supervisor = Supervisor(
            limits={a: (d.min_position, d.max_position) for a, d in self.config.drives.items()},
            following_error_limit={a: d.following_error_limit for a, d in self.config.drives.items()},
            heartbeat_timeout_s=self.config.heartbeat_timeout_ms / 1000.0,
            poll_period_s=self.config.period_s,  # polled once per control period
        )
        self.supervisor.add_trip_listener(self._on_trip)

    # ------------------------------------------------------------------ connection
    def connect(self) -> None:
        """Open the bus, probe and configure every drive, start NMT and the SYNC loop.

        Calling it again (after a bus loss) tears the old link down first.

        Raises
        ------
        ConfigError
            Without ``real=True``.
        AxisConnectionError
            If the bus cannot be opened.
        AxisTimeoutError
            If a drive does not answer (wrong node id, no power, wrong bit rate).
        AxisFaultError
            If a drive refuses a configuration value (SDO abort).
        """
        if not self.real:
            raise ConfigError(
                "refusing to open the real CANopen axes without the explicit opt-in: pass --real "
                "(CanopenAxes(real=True)); check resources/axes.toml limits and docs/hardware.md first"
            )
        self._teardown()
        import canopen

        bus = open_bus(self.bus_settings)
        if self.switch_interval_s is not None and self._saved_switch_interval is None:
            self._saved_switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(min(self._saved_switch_interval, self.switch_interval_s))
        network = canopen.Network(bus)
        network.NOTIFIER_CYCLE = 0.1
        network.NOTIFIER_SHUTDOWN_TIMEOUT = 2.0
        try:
            network.connect()
        except Exception as exc:  # noqa: BLE001 - python-can raises many types here
            bus.shutdown()
            raise AxisConnectionError(f"cannot start the CAN notifier on {describe(bus)}: {exc}") from None
        self._network = network
        self._bus_name = describe(bus)
        self.supervisor.stop_heartbeat_monitoring()
        self.supervisor.reset()
        with self._lock:
            self._error = None
            self._message = ""
            self._outcome = MotionOutcome.NONE
        try:
            for ax in self._axes.values():
                ax.answer_lag.reset()  # SYNCs unanswered while away are no lag
                self._attach(ax)
            for ax in self._axes.values():
                self._probe(ax)
            # NMT per node, not broadcast: other devices may share the bus.
            for ax in self._axes.values():
                network.send_message(0, bytes([0x80, ax.cfg.node_id]))  # enter PRE-OPERATIONAL
            for ax in self._axes.values():
                self._configure(ax)
            for ax in self._axes.values():
                network.send_message(0, bytes([0x01, ax.cfg.node_id]))  # start: OPERATIONAL
            self._stop.clear()
            self._control = threading.Thread(target=self._control_loop, name="canopen-control", daemon=True)
            self._control.start()
            if any(not ax.pdo for ax in self._axes.values()):
                self._poller = threading.Thread(target=self._sdo_poll_loop, name="canopen-sdo-poll", daemon=True)
                self._poller.start()
            self._wait_first_feedback()
            self._wait_operational()
            for ax in self._axes.values():
                ax.nmt_supervised = True
            self.supervisor.monitor_heartbeats(self._axes)
            self._settle_initial_state()
        except Exception:
            # Nothing may keep moving because connect failed half-way: quick stop (SDO,
            # not awaited) to every node that may have been left enabled, then let go.
            self._sdo_quick_stop_frames(lambda cob, data: network.send_message(cob, data))
            self._teardown()
            raise
        with self._lock:
            if self.supervisor.allow_setpoints():
                self._state = BackendState.DISABLED
        logger.info("connected to %d drives on %s", len(self._axes), self._bus_name)
        self._notify(force=True)

    def _attach(self, ax: _Axis) -> None:
        import canopen

        node = canopen.RemoteNode(ax.cfg.node_id, canopen.ObjectDictionary())
        node.sdo.RESPONSE_TIMEOUT = self.config.sdo_timeout_s
        self._network.add_node(node)
        ax.node = node
        ax.feedback_count = 0
        ax.active = False
        ax.homed = False  # a reconnect may follow a power cycle: home again
        nid = ax.cfg.node_id
        self._network.subscribe(0x180 + nid, lambda cid, data, ts, ax=ax: self._on_tpdo(ax, data))
        self._network.subscribe(0x700 + nid, lambda cid, data, ts, ax=ax: self._on_heartbeat(ax, data))
        self._network.subscribe(0x80 + nid, lambda cid, data, ts, ax=ax: self._on_emcy(ax, data))

    def _probe(self, ax: _Axis) -> None:
        """Read the device type: the drive exists at this node id and answers."""
        try:
            device_type = self._sdo_read(ax, Od.DEVICE_TYPE, 0, "I")
        except AxisTimeoutError:
            raise AxisTimeoutError(
                f"{ax.label()}: no answer to an SDO read of 0x1000 within {self.config.sdo_timeout_s} s; "
                f"check the node id in {self.config.path}, the drive's power, the wiring, termination and bit rate",
                ax.axis,
            ) from None
        if device_type & 0xFFFF != 402:
            logger.warning("%s: device type 0x%08X is not a CiA 402 drive", ax.label(), device_type)

    def _configure(self, ax: _Axis) -> None:
        """SDO configuration and PDO mapping (node in PRE-OPERATIONAL)."""
        cfg, lim = ax.cfg, ax.cfg.limits
        period_ms = self.config.period_s * 1e3
        lo, hi = sorted((cfg.to_counts(cfg.min_position), cfg.to_counts(cfg.max_position)))
        writes: list[tuple[int, int, str, int]] = [
            (Od.PRODUCER_HEARTBEAT_TIME, 0, "H", self.config.heartbeat_period_ms),
            (Od.QUICK_STOP_DECELERATION, 0, "I", cfg.acceleration_units(lim.max_acceleration)),
            # The drive's own window is the backstop if the host stops supervising; it is
            # wider so that, on timely feedback, the host trips first. On late feedback the
            # drive may (EMCY 0x8611): the host judges each TPDO against the setpoint of
            # the SYNC it answers, and learns of a stall only as late as its feedback.
            (
                Od.FOLLOWING_ERROR_WINDOW,
                0,
                "I",
                max(1, int(round(_DRIVE_WINDOW_FACTOR * cfg.following_error_limit * cfg.counts_per_unit))),
            ),  # fmt: skip
            (Od.MAX_PROFILE_VELOCITY, 0, "I", cfg.velocity_units(lim.max_velocity)),
            (Od.PROFILE_VELOCITY, 0, "I", cfg.velocity_units(lim.max_velocity)),
            (Od.PROFILE_ACCELERATION, 0, "I", cfg.acceleration_units(lim.max_acceleration)),
            (Od.PROFILE_DECELERATION, 0, "I", cfg.acceleration_units(lim.max_acceleration)),
            (Od.HOMING_METHOD, 0, "b", cfg.homing_method),
            (Od.HOME_OFFSET, 0, "i", cfg.to_counts(cfg.home_offset)),
            (Od.HOMING_SPEEDS, 1, "I", cfg.velocity_units(cfg.homing_speed)),
            (Od.HOMING_SPEEDS, 2, "I", cfg.velocity_units(0.25 * cfg.homing_speed)),
            (Od.HOMING_ACCELERATION, 0, "I", cfg.acceleration_units(cfg.homing_acceleration)),
            (Od.SOFTWARE_POSITION_LIMIT, 1, "i", lo),
            (Od.SOFTWARE_POSITION_LIMIT, 2, "i", hi),
            (Od.COMMUNICATION_CYCLE_PERIOD, 0, "I", int(round(self.config.period_s * 1e6))),
        ]
        if abs(period_ms - round(period_ms)) < 1e-9:
            writes += [(Od.INTERPOLATION_TIME_PERIOD, 1, "B", int(round(period_ms))),
                       (Od.INTERPOLATION_TIME_PERIOD, 2, "b", -3)]  # fmt: skip
        for index, sub, fmt, value in writes:
            self._sdo_write(ax, index, sub, fmt, value, optional=index in _OPTIONAL_OBJECTS)
        ax.pdo = False
        if self.config.pdo is not PdoUse.OFF:
            try:
                self._map_pdos(ax)
                ax.pdo = True
            except AxisFaultError as exc:
                if self.config.pdo is PdoUse.REQUIRED:
                    raise
                logger.warning("%s: PDO mapping refused (%s); using SDO and profile position (slow)", ax.label(), exc)
        ax.mode = self.config.mode if ax.pdo else MotionMode.PP
        if ax.pdo and not ax.mode_in_tpdo:
            ax.mode_display = self._sdo_read(ax, Od.MODES_OF_OPERATION_DISPLAY, 0, "b")

    def _map_pdos(self, ax: _Axis) -> None:
        """CiA 301 mapping procedure: RPDO1 controlword, RPDO2 target, TPDO1 status.

        The controlword has its own PDO, sent only when the host commands a change:
        a controlword repeated with every setpoint would re-enable a drive that
        quick-stopped by itself (transition 16) before the host even saw it stop.
        """
        nid = ax.cfg.node_id
        w = self._sdo_write
        for n in (2, 3):  # stray factory PDOs would only load the bus
            w(ax, Od.RPDO1_COMMUNICATION + n, 1, "I", PDO_COB_ID_INVALID | (0x200 + 0x100 * n + nid), optional=True)
        for n in (1, 2, 3):
            w(ax, Od.TPDO1_COMMUNICATION + n, 1, "I", PDO_COB_ID_INVALID | (0x180 + 0x100 * n + nid), optional=True)
        for n, entry, ttype in (
            (0, pdo_map_entry(Od.CONTROLWORD, 0, 16), 255),  # event driven: acted upon on reception
            (1, pdo_map_entry(Od.TARGET_POSITION, 0, 32), 1),  # synchronous: taken at the next SYNC
        ):
            comm, mapping, cob = Od.RPDO1_COMMUNICATION + n, Od.RPDO1_MAPPING + n, 0x200 + 0x100 * n + nid
            w(ax, comm, 1, "I", PDO_COB_ID_INVALID | cob)
            w(ax, mapping, 0, "B", 0)
            w(ax, mapping, 1, "I", entry)
            w(ax, mapping, 0, "B", 1)
            w(ax, comm, 2, "B", ttype)
            w(ax, comm, 1, "I", cob)
        tx_comm, tx_map = Od.TPDO1_COMMUNICATION, Od.TPDO1_MAPPING
        w(ax, tx_comm, 1, "I", PDO_COB_ID_INVALID | (0x180 + nid))
        w(ax, tx_map, 0, "B", 0)
        w(ax, tx_map, 1, "I", pdo_map_entry(Od.STATUSWORD, 0, 16))
        w(ax, tx_map, 2, "I", pdo_map_entry(Od.POSITION_ACTUAL_VALUE, 0, 32))
        try:
            w(ax, tx_map, 3, "I", pdo_map_entry(Od.MODES_OF_OPERATION_DISPLAY, 0, 8))
            ax.mode_in_tpdo = True
        except AxisFaultError:
            # Some drives cannot map 0x6061: keep the PDO path, read the mode over SDO.
            logger.info("%s: 0x6061 cannot be mapped; mode display read over SDO", ax.label())
            ax.mode_in_tpdo = False
        w(ax, tx_map, 0, "B", 3 if ax.mode_in_tpdo else 2)
        w(ax, tx_comm, 2, "B", 1)  # synchronous: sent after every SYNC
        w(ax, tx_comm, 1, "I", 0x180 + nid)

    def _wait_first_feedback(self) -> None:
        timeout_s = max(self.config.state_timeout_s, 5 * self.config.period_s)
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                missing = [ax for ax in self._axes.values() if ax.feedback_count == 0]
                if not missing:
                    return
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    ax = missing[0]
                    kind = "TPDO1 (statusword) after SYNC" if ax.pdo else "statusword over SDO"
                    raise AxisTimeoutError(
                        f"{ax.label()}: no {kind} within {timeout_s:g} s of NMT start; "
                        "check the drive's PDO configuration and NMT state",
                        ax.axis,
                    )
                self._cond.wait(remaining)

    def _wait_operational(self) -> None:
        timeout_s = self.config.heartbeat_timeout_ms / 1000.0 + self.config.state_timeout_s
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                missing = [ax for ax in self._axes.values() if ax.nmt_state != 5]
                if not missing:
                    return
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    ax = missing[0]
                    raise AxisTimeoutError(
                        f"{ax.label()}: no heartbeat reporting OPERATIONAL within {timeout_s:.2f} s "
                        f"(last NMT state {ax.nmt_state}); "
                        "check 0x1017 and the drive's NMT state",
                        ax.axis,
                    )
                self._cond.wait(remaining)

    def _settle_initial_state(self) -> None:
        """Nothing moves on connect: drives left enabled by an earlier session are
        disabled; a drive found quick-stopped or in fault stays so and latches
        supervision, so the operator must ``reset`` before anything is enabled."""
        for ax in self._axes.values():
            ax.hold_here()
        for ax in self._axes.values():
            if ax.state in (S.OPERATION_ENABLED, S.SWITCHED_ON, S.READY_TO_SWITCH_ON):
                self._drive_to(ax, S.SWITCH_ON_DISABLED)
        for ax in self._axes.values():
            if ax.state is S.QUICK_STOP_ACTIVE:
                self.supervisor.trip(TripCause.E_STOP, ax.axis, f"{ax.label()} was found quick-stopped at connect")
            elif ax.state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
                self.supervisor.drive_fault(ax.axis, f"found in fault at connect (statusword 0x{ax.statusword:04X})")

    def close(self) -> None:
        """Disable every axis (best effort), stop the threads and release the bus."""
        if self._network is not None and self.supervisor.allow_setpoints():
            for ax in self._axes.values():
                if ax.state in (S.OPERATION_ENABLED, S.SWITCHED_ON, S.READY_TO_SWITCH_ON, S.QUICK_STOP_ACTIVE):
                    try:
                        self._drive_to(ax, S.SWITCH_ON_DISABLED, timeout_s=min(0.2, self.config.state_timeout_s))
                    except AxisError as exc:
                        logger.warning("close: %s", exc)
        self._teardown()
        if self._saved_switch_interval is not None:
            sys.setswitchinterval(self._saved_switch_interval)
            self._saved_switch_interval = None
        with self._lock:
            self._state = BackendState.DISCONNECTED
        self._notify(force=True)

    def _cancel_worker(self) -> None:
        """Cancel the running long command (home, follow) and wait for its thread."""
        self._cancel.set()
        worker = self._worker
        if worker is not None and worker is not threading.current_thread():
            worker.join(timeout=2.0)
        self._worker = None
        self._cancel.clear()

    def _teardown(self) -> None:
        self._cancel_worker()
        self._stop.set()
        for thread in (self._control, self._poller):
            if thread is not None and thread is not threading.current_thread():
                thread.join(timeout=2.0)
        self._control = self._poller = None
        self._stream = None
        self.supervisor.stop_heartbeat_monitoring()
        network, self._network = self._network, None
        if network is not None:
            for nid in list(network.nodes):
                del network[nid]
            try:
                network.disconnect()
            except Exception as exc:  # noqa: BLE001 - the bus may already be gone
                logger.warning("disconnect: %s", exc)
        for ax in self._axes.values():
            ax.node = None
            ax.active = False
            ax.nmt_state = 0
            ax.nmt_supervised = False
            ax.expect_enabled = False
            ax.feedback_count = 0

    # ------------------------------------------------------------------ SDO helpers
    def _sdo_write(self, ax: _Axis, index: int, sub: int, fmt: str, value: int, optional: bool = False) -> bool:
        from canopen.sdo import SdoAbortedError, SdoCommunicationError

        data = struct.pack("<" + fmt, value)
        where = f"0x{int(index):04X}:{sub:02X} = {value}"
        try:
            with ax.sdo_lock:
                ax.node.sdo.download(int(index), sub, data)
            return True
        except SdoAbortedError as exc:
            if optional and exc.code in _NOT_IN_OD:
                logger.info("%s: optional object %s not supported", ax.label(), where)
                return False
            if optional and exc.code == _READ_ONLY:
                logger.warning("%s: optional object %s is read-only; the drive keeps its own value", ax.label(), where)
                return False
            name = SDO_ABORT_NAMES.get(exc.code, "unknown abort code")
            raise AxisFaultError(
                f"{ax.label()}: drive refused SDO write {where} (abort 0x{exc.code:08X}: {name}); "
                f"check the value in {self.config.path} and the drive's documentation",
                ax.axis,
            ) from None
        except SdoCommunicationError as exc:
            raise AxisTimeoutError(
                f"{ax.label()}: no answer to SDO write {where} within {self.config.sdo_timeout_s} s ({exc})", ax.axis
            ) from None
        except Exception as exc:  # noqa: BLE001 - can.CanError, RuntimeError("Not connected")
            raise AxisConnectionError(f"{ax.label()}: SDO write {where} failed on the bus: {exc}", ax.axis) from None

    def _sdo_read(self, ax: _Axis, index: int, sub: int, fmt: str) -> int:
        from canopen.sdo import SdoAbortedError, SdoCommunicationError

        where = f"0x{int(index):04X}:{sub:02X}"
        try:
            with ax.sdo_lock:
                data = ax.node.sdo.upload(int(index), sub)
        except SdoAbortedError as exc:
            name = SDO_ABORT_NAMES.get(exc.code, "unknown abort code")
            raise AxisFaultError(
                f"{ax.label()}: SDO read {where} aborted (0x{exc.code:08X}: {name})", ax.axis
            ) from None
        except SdoCommunicationError:
            raise AxisTimeoutError(
                f"{ax.label()}: no answer to SDO read {where} within {self.config.sdo_timeout_s} s", ax.axis
            ) from None
        except Exception as exc:  # noqa: BLE001
            raise AxisConnectionError(f"{ax.label()}: SDO read {where} failed on the bus: {exc}", ax.axis) from None
        size = struct.calcsize("<" + fmt)
        if len(data) < size:
            raise AxisFaultError(f"{ax.label()}: SDO read {where} returned {len(data)} bytes, expected {size}", ax.axis)
        return struct.unpack_from("<" + fmt, data)[0]

    # ------------------------------------------------------------------ bus callbacks
    def _on_tpdo(self, ax: _Axis, data: bytes) -> None:
        data = bytes(data)
        if ax.mode_in_tpdo and len(data) >= _TPDO1.size:
            statusword, position, mode = _TPDO1.unpack_from(data)
        elif not ax.mode_in_tpdo and len(data) >= 6:
            (statusword, position), mode = struct.unpack_from("<Hi", data), ax.mode_display
        else:
            logger.warning("%s: short TPDO1 (%d bytes)", ax.label(), len(data))
            return
        ax.tpdo_count += 1
        self._feedback(ax, statusword, position, mode)

    def _feedback(self, ax: _Axis, statusword: int, position_counts: int, mode: int) -> None:
        now = time.monotonic()
        with self._cond:
            rising_fault = ax.feedback_count > 0 and not ax.statusword & Statusword.FAULT
            dt = now - ax.feedback_time_s
            if ax.feedback_count and dt > 0:
                ax.velocity = (ax.cfg.from_counts(position_counts) - ax.position) / dt
            ax.statusword = statusword
            ax.state = S.from_statusword(statusword)
            ax.position_counts = position_counts
            ax.mode_display = mode
            ax.feedback_count += 1
            ax.feedback_time_s = now
            ax.feedback_sync = self.syncs_sent
            unexpected = ax.expect_enabled and ax.state is not S.OPERATION_ENABLED
            if unexpected:
                ax.expect_enabled = False
            self._cond.notify_all()
        if unexpected and not statusword & Statusword.FAULT:
            # E.g. a quick stop from a limit switch or a second master. Our cyclic
            # "enable operation" would otherwise re-enable it (transition 16).
            self.supervisor.drive_fault(
                ax.axis,
                f"left operation enabled without a command: now {ax.state.value} (statusword 0x{statusword:04X})",
            )
        if statusword & Statusword.FAULT and rising_fault:
            self.supervisor.drive_fault(ax.axis, f"statusword 0x{statusword:04X} has the fault bit ({ax.state.value})")

    def _on_heartbeat(self, ax: _Axis, data: bytes) -> None:
        if not data:
            return
        state = data[0] & 0x7F
        previous = ax.nmt_state
        with self._cond:
            ax.nmt_state = state
            self._cond.notify_all()
        self.supervisor.heartbeat(ax.axis)
        if ax.nmt_supervised and previous == 5 and state != 5:
            what = "rebooted (boot-up message)" if state == 0 else f"left OPERATIONAL (NMT state {state})"
            self.supervisor.trip(TripCause.NMT_STATE, ax.axis, f"{ax.label()} {what}")

    def _on_emcy(self, ax: _Axis, data: bytes) -> None:
        if len(data) < 3:
            return
        code, register = struct.unpack_from("<HB", bytes(data))
        if code == 0:
            return
        from canopen.emcy import EmcyError

        desc = _DRIVE_PROFILE_EMCY.get(code) or EmcyError(code, register, bytes(data[3:]), time.time()).get_desc()
        self.supervisor.emcy(ax.axis, code, f"{desc}, error register 0x{register:02X}")

    # ------------------------------------------------------------------ frames
    def _send(self, cob_id: int, data: bytes) -> None:
        network = self._network
        if network is None:
            raise AxisConnectionError("not connected: call connect()")
        try:
            network.send_message(cob_id, data)
        except Exception as exc:  # noqa: BLE001 - can.CanError, the notifier's exception
            raise AxisConnectionError(f"CAN send of 0x{cob_id:03X} failed: {exc}") from None

    def _set_controlword(self, ax: _Axis, controlword: int) -> None:
        if controlword not in _ALWAYS_ALLOWED_CW and not self.supervisor.allow_setpoints():
            # A worker half-way through enabling must not re-enable a quick-stopped drive.
            self.supervisor.raise_if_tripped()
        ax.controlword = controlword
        if ax.pdo:
            ax.active = True
            self._send(0x200 + ax.cfg.node_id, _RPDO1.pack(controlword & 0xFFFF))
        else:
            self._sdo_write(ax, Od.CONTROLWORD, 0, "H", controlword)

    def _send_quick_stop_all(self) -> None:
        """Quick stop command (CiA 402 transition 11) to every axis, now, never raising."""
        cw = int(Command.QUICK_STOP)
        network = self._network
        if network is None:
            return
        sdo_axes = []
        for ax in self._axes.values():
            ax.expect_enabled = False
            ax.controlword = cw
            if ax.pdo:
                try:
                    network.send_message(0x200 + ax.cfg.node_id, _RPDO1.pack(cw))
                except Exception as exc:  # noqa: BLE001
                    logger.error("quick stop to %s failed: %s", ax.label(), exc)
            else:
                sdo_axes.append(ax)
        if sdo_axes:
            # SDO needs the notifier thread to deliver the answer, and a trip may be
            # raised on that very thread: write from a helper thread, never wait here.
            def write() -> None:
                for ax in sdo_axes:
                    try:
                        self._sdo_write(ax, Od.CONTROLWORD, 0, "H", cw)
                    except AxisError as exc:
                        logger.error("quick stop to %s failed: %s", ax.label(), exc)

            threading.Thread(target=write, name="canopen-sdo-quick-stop", daemon=True).start()

    # ------------------------------------------------------------------ control loop
    def _control_loop(self) -> None:
        period = self.config.period_s
        clock = time.perf_counter
        deadline = clock()
        while not self._stop.is_set():
            deadline += period
            wait = deadline - clock() - self.spin_s
            if wait > 0:
                self._stop.wait(wait)
            while clock() < deadline:
                pass
            behind = clock() - deadline
            if behind > period:  # overrun (machine stalled): skip missed ticks, never burst
                if behind * 1000.0 > self.config.feedback_timeout_ms:
                    logger.warning("control loop stalled for %.0f ms (no SYNC or setpoint meanwhile)", behind * 1e3)
                deadline = clock()
            try:
                self._tick()
            except AxisError as exc:
                self.supervisor.bus_error(exc.axis, str(exc))
            except Exception:  # noqa: BLE001 - a control loop must never die silently
                logger.exception("control loop")
                self.supervisor.trip(TripCause.BUS_ERROR, None, "internal error in the control loop (see log)")

    def _tick(self) -> None:
        network = self._network
        if network is None:
            return
        self.supervisor.poll()
        now = time.monotonic()
        feedback_timeout_s = self.config.feedback_timeout_ms / 1000.0
        # A drive is lost when it has not answered the SYNCs of the whole timeout, not
        # merely when the clock ran: a stall of this process (a GC pause, a loaded
        # scheduler) sends no SYNC either, and then no drive can have answered one.
        syncs_needed = max(2, math.ceil(feedback_timeout_s / self.config.period_s))
        for ax in self._axes.values():
            age = now - ax.feedback_time_s
            unanswered = self.syncs_sent - ax.feedback_sync
            lost = age > feedback_timeout_s and unanswered >= syncs_needed
            if ax.pdo and ax.feedback_count and lost and self.supervisor.allow_setpoints():
                self.supervisor.trip(
                    TripCause.FEEDBACK_LOST,
                    ax.axis,
                    f"{ax.label()}: no TPDO (statusword, position) for {age * 1e3:.0f} ms ({unanswered} SYNCs "
                    f"unanswered), limit {self.config.feedback_timeout_ms} ms; check the cable and the drive",
                )
        # Counted from a drive's first answer: SYNCs sent before it answered any (a drive
        # still starting its PDOs after NMT start) are no lag.
        lags = {
            a: ax.answer_lag.update(self.syncs_sent - ax.tpdo_count)
            for a, ax in self._axes.items()
            if ax.pdo and ax.feedback_count
        }
        allowed = self.supervisor.allow_setpoints()
        stream = self._stream
        frames: list[tuple[int, bytes]] = []
        if allowed:
            row = stream.next_row() if stream is not None else None
            if row is not None:
                for axis, position in zip(stream.axes, row, strict=True):
                    ax = self._axes[axis]
                    try:
                        self.supervisor.check_setpoint(axis, float(position))
                    except AxisLimitError:
                        return  # tripped: quick stop already sent, nothing else goes out
                    ax.setpoint = float(position)
                    ax.target_counts = ax.cfg.to_counts(float(position))
            for ax in self._axes.values():
                if ax.pdo and ax.active and ax.mode_display == OperationMode.CYCLIC_SYNCHRONOUS_POSITION:
                    if ax.state is S.OPERATION_ENABLED and now - ax.feedback_time_s < 2.5 * self.config.period_s:
                        # The latest TPDO answers the setpoint sent with the SYNC it answers:
                        # the previous one, or older while the drive or this host runs late
                        # (stale feedback says nothing; the feedback timeout covers it).
                        answered = ax.answered_setpoint(lags.get(ax.axis, 0))
                        self.supervisor.check_following_error(ax.axis, answered, ax.position)
                        if not self.supervisor.allow_setpoints():
                            return
                    ax.sent_setpoints.append(ax.setpoint)
                    frames.append((0x300 + ax.cfg.node_id, _RPDO2.pack(ax.target_counts)))
        for cob_id, data in frames:
            self._send(cob_id, data)
        if any(ax.pdo for ax in self._axes.values()):
            self._send(_SYNC_COB_ID, b"")
            self.last_sync_s = time.monotonic()
            self.syncs_sent += 1
        self._notify()

    def _sdo_poll_loop(self) -> None:
        """Statusword / position / mode of drives without PDOs (about 100 Hz)."""
        while not self._stop.wait(0.01):
            for ax in self._axes.values():
                if ax.pdo or ax.node is None:
                    continue
                try:
                    sw = self._sdo_read(ax, Od.STATUSWORD, 0, "H")
                    pos = self._sdo_read(ax, Od.POSITION_ACTUAL_VALUE, 0, "i")
                    mode = self._sdo_read(ax, Od.MODES_OF_OPERATION_DISPLAY, 0, "b")
                except AxisError as exc:
                    if not self._stop.is_set():
                        logger.warning("SDO poll: %s", exc)
                    continue
                self._feedback(ax, sw, pos, mode)

    # ------------------------------------------------------------------ supervision
    def _on_trip(self, trip: Trip) -> None:
        self._send_quick_stop_all()
        self._stream = None
        self._cancel.set()
        with self._cond:
            if trip.cause is not TripCause.COMMAND_FAILED:  # _fail_safe keeps the original error
                self._error = trip.error()
                self._message = str(self._error)
            if trip.cause is TripCause.E_STOP:
                self._state = BackendState.QUICK_STOP
                if self._outcome is MotionOutcome.RUNNING:
                    self._outcome = MotionOutcome.STOPPED
            else:
                self._state = BackendState.FAULT
                if self._outcome is MotionOutcome.RUNNING:
                    self._outcome = MotionOutcome.FAULTED
            self._cond.notify_all()
        log = logger.warning if trip.cause is TripCause.E_STOP else logger.error
        log("supervision trip: %s", trip.message)
        self._notify(force=True)

    def quick_stop(self, reason: str = "quick stop") -> None:
        """E-stop: quick stop to every axis now; latched until :meth:`reset`. Never raises.

        Works from every state: when not connected (never, or after a failed connect),
        it opens the bus just long enough to send an expedited SDO write of the
        quick-stop controlword to every configured node (needs ``real=True``).
        """
        try:
            if self._network is None:
                self._quick_stop_unconnected()
            else:
                self._send_quick_stop_all()
            self.supervisor.trip(TripCause.E_STOP, None, f"E-stop: {reason}")
        except Exception:  # noqa: BLE001 - E-stop must never raise
            logger.exception("quick_stop")

    def _quick_stop_unconnected(self) -> None:
        if not self.real:
            logger.error("quick_stop: not connected and real=False; no frame sent")
            return
        import can

        try:
            bus = open_bus(self.bus_settings)
        except AxisError as exc:
            logger.error("quick_stop: cannot open the bus: %s", exc)
            return
        try:
            self._sdo_quick_stop_frames(
                lambda cob, data: bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
            )
        finally:
            bus.shutdown()

    def _sdo_quick_stop_frames(self, send: Callable[[int, bytes], None]) -> None:
        """Expedited SDO download of the quick-stop controlword to every node, not awaited."""
        # 0x2B: expedited download of 2 bytes; index 0x6040, sub 0; nothing here may block.
        payload = bytes([0x2B, 0x40, 0x60, 0x00, int(Command.QUICK_STOP), 0x00, 0x00, 0x00])
        for ax in self._axes.values():
            try:
                send(0x600 + ax.cfg.node_id, payload)
            except Exception as exc:  # noqa: BLE001 - E-stop path: log and go on
                logger.error("quick stop to %s failed: %s", ax.label(), exc)

    def feed_segmentation(self) -> None:
        """A fresh segmentation arrived (insertion watchdog)."""
        self.supervisor.feed_segmentation()

    def arm_segmentation_watchdog(self, timeout_s: float) -> None:
        """Quick-stop every axis if no segmentation arrives for ``timeout_s`` (insertion)."""
        self.supervisor.arm_segmentation_watchdog(timeout_s)

    def disarm_segmentation_watchdog(self) -> None:
        self.supervisor.disarm_segmentation_watchdog()

    def raise_if_faulted(self) -> None:
        """Raise the latched error (trip, timeout, fault of the last command), if any."""
        error = self._error
        if error is not None:
            raise error

    # ------------------------------------------------------------------ state machine
    def _require_connected(self) -> None:
        if self._network is None:
            raise AxisConnectionError("the CANopen axes are not connected: call connect() (after a bus loss, again)")

    def _wait_for(self, ax: _Axis, predicate: Callable[[_Axis], bool], timeout_s: float) -> bool:
        """Wait for fresh feedback satisfying ``predicate``; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            seen = ax.feedback_count
            while True:
                if ax.feedback_count > seen and predicate(ax):
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._network is None:
                    return False
                self._cond.wait(min(remaining, 0.05))

    def _drive_to(self, ax: _Axis, target: Cia402State, timeout_s: float | None = None) -> None:
        """Walk the CiA 402 FSA to ``target`` (OPERATION_ENABLED or SWITCH_ON_DISABLED).

        Each commanded transition waits for a fresh statusword showing the next state,
        at most ``state_timeout_s``; the drive's own transitions (1, 13, 14) too.

        Raises
        ------
        AxisTimeoutError
            If a transition is not confirmed in time (message: number, states, statusword).
        """
        timeout_s = self.config.state_timeout_s if timeout_s is None else timeout_s
        if target is not S.OPERATION_ENABLED:
            ax.expect_enabled = False
        for _ in range(8):  # the longest route has 4 hops; a bound against oscillation
            current = ax.state
            if current is target:
                return
            step = next_transition(current, target)
            if step is None:  # not ready / fault reaction: the drive moves on by itself
                ok = self._wait_for(ax, lambda a, c=current: a.state is not c, timeout_s)
                if not ok:
                    raise AxisTimeoutError(
                        f"{ax.label()}: stuck in {current.value} for {timeout_s} s (statusword 0x{ax.statusword:04X})",
                        ax.axis,
                    )
                continue
            number, command, nxt = step
            if command is Command.FAULT_RESET:
                self._set_controlword(ax, int(Command.DISABLE_VOLTAGE))  # bit 7 low first: reset is an edge
            self._set_controlword(ax, int(command))
            if not self._wait_for(ax, lambda a, n=nxt: a.state is n, timeout_s):
                raise AxisTimeoutError(
                    f"{ax.label()}: CiA 402 transition {number} ({current.value} -> {nxt.value}, controlword "
                    f"0x{int(command):04X}) not confirmed within {timeout_s} s; statusword 0x{ax.statusword:04X} "
                    f"({ax.state.value})",
                    ax.axis,
                )
        raise AxisTimeoutError(f"{ax.label()}: could not reach {target.value}; now {ax.state.value}", ax.axis)

    def _set_mode(self, ax: _Axis, mode: OperationMode) -> None:
        """Write 0x6060 and wait until 0x6061 shows it (EPOS4 reports it late)."""
        if ax.mode_display == mode:
            return
        if mode is OperationMode.CYCLIC_SYNCHRONOUS_POSITION:
            ax.hold_here()  # CSP starts from where the axis is
        self._sdo_write(ax, Od.MODES_OF_OPERATION, 0, "b", int(mode))
        if ax.pdo and not ax.mode_in_tpdo:
            shown = self._poll_mode_display(ax, mode)
        else:
            shown = self._wait_for(ax, lambda a: a.mode_display == mode, self.config.mode_timeout_s)
        if not shown:
            raise AxisTimeoutError(
                f"{ax.label()}: modes of operation display 0x6061 shows {ax.mode_display}, not {int(mode)} "
                f"({mode.name.lower()}), {self.config.mode_timeout_s} s after writing 0x6060; raise mode_timeout_s "
                f"in {self.config.path} if the drive is just slow",
                ax.axis,
            )

    def _poll_mode_display(self, ax: _Axis, mode: OperationMode) -> bool:
        deadline = time.monotonic() + self.config.mode_timeout_s
        while True:
            ax.mode_display = self._sdo_read(ax, Od.MODES_OF_OPERATION_DISPLAY, 0, "b")
            if ax.mode_display == mode:
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.005)

    def _run_mode(self, ax: _Axis) -> OperationMode:
        return (
            OperationMode.CYCLIC_SYNCHRONOUS_POSITION if ax.mode is MotionMode.CSP else OperationMode.PROFILE_POSITION
        )

    def _select(self, axes: Iterable[int] | None) -> list[_Axis]:
        if axes is None:
            return list(self._axes.values())
        chosen = []
        for axis in axes:
            if axis not in self._axes:
                raise AxisError(f"axis {axis} has no drive in {self.config.path}; drives: {sorted(self._axes)}", axis)
            chosen.append(self._axes[axis])
        return chosen

    def _fail_safe(self, exc: AxisError) -> None:
        """A command failed: latch supervision (quick stop to every axis), keep ``exc``."""
        with self._cond:
            # Before the trip, so no waiter ever sees a generic outcome or error.
            self._error = exc
            self._message = str(exc)
            if self._outcome is MotionOutcome.RUNNING:
                self._outcome = MotionOutcome.TIMED_OUT if isinstance(exc, AxisTimeoutError) else MotionOutcome.FAULTED
        self.supervisor.trip(TripCause.COMMAND_FAILED, exc.axis, str(exc))
        with self._cond:
            self._state = BackendState.FAULT
            self._cond.notify_all()
        self._notify(force=True)

    def enable(self, axes: Iterable[int] | None = None) -> None:
        """Enable the axes (all by default) in their run mode, holding position.

        Raises
        ------
        AxisFaultError
            If supervision is tripped (run :meth:`reset` first) or a drive is in fault.
        AxisTimeoutError
            If a mode switch or transition is not confirmed; every axis is then stopped.
        """
        self._require_connected()
        self.supervisor.raise_if_tripped()
        chosen = self._select(axes)
        try:
            for ax in chosen:
                self._enable_one(ax)
        except AxisError as exc:
            self._fail_safe(exc)
            raise
        with self._lock:
            if self._state in (BackendState.DISABLED, BackendState.IDLE):
                self._state = BackendState.IDLE
        self._notify(force=True)

    def _enable_one(self, ax: _Axis) -> None:
        if ax.state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
            raise AxisFaultError(f"{ax.label()} is in FAULT (statusword 0x{ax.statusword:04X}); run reset", ax.axis)
        ax.hold_here()
        if ax.state is S.OPERATION_ENABLED:
            ax.active = ax.pdo
            ax.expect_enabled = True
            self._set_mode(ax, self._run_mode(ax))
            return
        self._set_mode(ax, self._run_mode(ax))
        ax.hold_here()
        self._drive_to(ax, S.OPERATION_ENABLED)
        ax.expect_enabled = True

    def disable(self, axes: Iterable[int] | None = None) -> None:
        """Remove power (CiA 402 transitions 9/10/7 to switch on disabled)."""
        self._require_connected()
        chosen = self._select(axes)
        for ax in chosen:
            if ax.state in (S.FAULT, S.FAULT_REACTION_ACTIVE, S.SWITCH_ON_DISABLED, S.NOT_READY_TO_SWITCH_ON):
                ax.active = False
                continue
            self._drive_to(ax, S.SWITCH_ON_DISABLED)
            ax.active = False
        with self._lock:
            if self._state is BackendState.IDLE and not any(
                ax.state is S.OPERATION_ENABLED for ax in self._axes.values()
            ):
                self._state = BackendState.DISABLED
        self._notify(force=True)

    def reset(self) -> None:
        """Operator acknowledgement: fault reset (15) / disable voltage (12) on every
        axis, clear the latched trip. State becomes DISABLED; re-enable to move.

        Raises
        ------
        AxisConnectionError
            If the bus is gone (call :meth:`connect` again).
        AxisTimeoutError
            If a drive does not leave fault / quick stop (its fault persists).
        """
        self._require_connected()
        self._cancel_worker()
        self._stream = None
        for ax in self._axes.values():
            ax.hold_here()
            self._drive_to(ax, S.SWITCH_ON_DISABLED)
            ax.active = False
        lost = [ax for ax in self._axes.values() if ax.nmt_state != 5]
        if lost:
            raise AxisConnectionError(
                f"{lost[0].label()} is not OPERATIONAL (NMT state {lost[0].nmt_state}); call connect() again",
                lost[0].axis,
            )
        self.supervisor.reset()
        with self._cond:
            self._error = None
            self._message = ""
            self._state = BackendState.DISABLED
            self._outcome = MotionOutcome.NONE
            self._cond.notify_all()
        self._notify(force=True)

    # ------------------------------------------------------------------ long commands
    def _start_job(self, target: Callable[[], None], state: BackendState) -> None:
        self._require_connected()
        self.supervisor.raise_if_tripped()
        if self._worker is not None and self._worker.is_alive():
            raise AxisError("a home or move is already running; wait() or quick_stop() first")
        with self._cond:
            self._outcome = MotionOutcome.RUNNING
            self._state = state
            self._error = None
            self._message = ""
        self._cancel.clear()

        def run() -> None:
            try:
                target()
            except AxisError as exc:
                if self.supervisor.allow_setpoints():
                    self._fail_safe(exc)
                else:
                    with self._cond:
                        self._cond.notify_all()
            except Exception as exc:  # noqa: BLE001
                logger.exception("worker")
                self._fail_safe(AxisFaultError(f"internal error: {exc}"))
            else:
                with self._cond:
                    if self._outcome is MotionOutcome.RUNNING:
                        self._outcome = MotionOutcome.SUCCEEDED
                        self._state = BackendState.IDLE
                    self._cond.notify_all()
            self._notify(force=True)

        self._worker = threading.Thread(target=run, name="canopen-job", daemon=True)
        self._worker.start()
        self._notify(force=True)

    def _check_cancel(self) -> None:
        if self._cancel.is_set() or not self.supervisor.allow_setpoints():
            trip = self.supervisor.tripped
            raise trip.error() if trip is not None else AxisError("command cancelled")

    def home(self, axes: Iterable[int] | None = None, timeout_s: float = 30.0) -> None:
        """Home the axes (mode 6) one after another in ``homing_order``; returns at once.

        Each axis is enabled, switched to homing (0x6061 confirmed), started with a rising
        edge of controlword bit 4 and HALT clear, and waited for "homing attained"; then
        switched back to its run mode. ``timeout_s`` bounds the whole command.
        """
        chosen = {ax.axis for ax in self._select(axes)}
        order = [self._axes[a] for a in self.config.homing_order if a in chosen]
        deadline = time.monotonic() + timeout_s

        def run() -> None:
            for ax in order:
                self._check_cancel()
                self._enable_one(ax)
                self._home_one(ax, deadline, timeout_s)

        self._start_job(run, BackendState.HOMING)

    def _home_one(self, ax: _Axis, deadline: float, timeout_s: float) -> None:
        ax.homed = False
        self._set_mode(ax, OperationMode.HOMING)
        # HALT (bit 8) must be clear, or EPOS4 accepts the start and never moves.
        self._set_controlword(ax, _CW_ENABLED)
        self._set_controlword(ax, _CW_ENABLED | int(HOMING_START))

        def finished(a: _Axis) -> bool:
            sw = a.statusword
            return bool(sw & HOMING_ERROR) or (bool(sw & HOMING_ATTAINED) and bool(sw & Statusword.TARGET_REACHED))

        while True:
            self._check_cancel()
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AxisTimeoutError(
                    f"{ax.label()}: homing (method {ax.cfg.homing_method}) not attained within {timeout_s} s; "
                    f"statusword 0x{ax.statusword:04X}",
                    ax.axis,
                )
            if self._wait_for(ax, finished, min(remaining, 0.1)):
                break
        if ax.statusword & HOMING_ERROR:
            raise AxisFaultError(
                f"{ax.label()}: homing error (statusword 0x{ax.statusword:04X}, method {ax.cfg.homing_method}); "
                "check the limit switch / hard stop and the homing method",
                ax.axis,
            )
        self._set_controlword(ax, _CW_ENABLED)
        self._set_mode(ax, self._run_mode(ax))
        ax.homed = True

    def follow(self, trajectory: SampledTrajectory) -> None:
        """Start following ``trajectory``; returns at once.

        CSP axes get one sample per SYNC (resampled to the control rate if needed);
        profile-position axes (no PDOs, or ``mode = "pp"``) get the end point with the
        trajectory's peak velocity and acceleration.

        Raises
        ------
        AxisLimitError
            If any sample lies outside the software travel, exceeds the velocity limit,
            or the trajectory does not start at the actual positions; nothing moves.
        """
        self._require_connected()
        self.supervisor.raise_if_tripped()
        axes = tuple(int(a) for a in trajectory.axes)
        for axis in axes:
            if axis not in self._axes:
                raise AxisLimitError(f"trajectory axis {axis} has no drive; drives: {sorted(self._axes)}", axis)
        positions = np.asarray(trajectory.position, dtype=float)
        velocities = np.asarray(trajectory.velocity, dtype=float)
        for k, axis in enumerate(axes):
            cfg = self._axes[axis].cfg
            col = positions[:, k]
            bad = np.flatnonzero(~((col >= cfg.min_position) & (col <= cfg.max_position)))
            if bad.size:
                i = int(bad[0])
                raise AxisLimitError(
                    f"axis {axis} sample {i} at {col[i]:.3f} {cfg.unit} is outside the software travel "
                    f"{cfg.min_position:g}–{cfg.max_position:g} {cfg.unit}; nothing was sent",
                    axis,
                )
            vmax = float(np.max(np.abs(velocities[:, k]))) if len(col) else 0.0
            if vmax > cfg.limits.max_velocity * (1 + 1e-6):
                raise AxisLimitError(
                    f"axis {axis} trajectory velocity {vmax:.3f} {cfg.unit}/s exceeds max_velocity "
                    f"{cfg.limits.max_velocity:g} (axes.toml); nothing was sent",
                    axis,
                )
            start, actual = float(col[0]), self._axes[axis].position
            if abs(start - actual) > _START_TOLERANCE:
                raise AxisLimitError(
                    f"axis {axis} trajectory starts at {start:.3f} {cfg.unit} but the axis is at {actual:.3f}; "
                    "plan from the current position",
                    axis,
                )
        rate = self.config.control_rate_hz
        if abs(trajectory.rate_hz - rate) > 1e-9 and len(trajectory) > 1:
            t = np.asarray(trajectory.time_s, dtype=float)
            grid = np.arange(0.0, t[-1] + 0.5 / rate, 1.0 / rate)
            grid[-1] = min(grid[-1], t[-1])
            positions = np.column_stack([np.interp(grid, t, positions[:, k]) for k in range(len(axes))])
            positions[-1] = np.asarray(trajectory.position)[-1]
        accels = np.asarray(trajectory.acceleration, dtype=float)
        csp = tuple(a for a in axes if self._axes[a].mode is MotionMode.CSP)
        pp = tuple(a for a in axes if self._axes[a].mode is MotionMode.PP)
        duration = float(trajectory.duration_s)

        def run() -> None:
            for axis in axes:
                self._check_cancel()
                self._enable_one(self._axes[axis])
            for axis in pp:
                k = axes.index(axis)
                self._start_profile_move(
                    self._axes[axis],
                    float(positions[-1, k]),
                    float(np.max(np.abs(velocities[:, k]))),
                    float(np.max(np.abs(accels[:, k]))),
                )
            stream = None
            if csp:
                cols = [axes.index(a) for a in csp]
                stream = _Stream(csp, positions[:, cols].copy())
                self._stream = stream
            end_by = time.monotonic() + duration + 2.0 + self.config.state_timeout_s
            while stream is not None and not stream.done.wait(0.02):
                self._check_cancel()
                if time.monotonic() > end_by:
                    raise AxisTimeoutError("the setpoint stream did not finish in time (control loop stalled)")
            if self._stream is stream:
                self._stream = None
            targets = {a: float(positions[-1, axes.index(a)]) for a in axes}
            self._settle(targets, end_by)

        self._start_job(run, BackendState.MOVING)

    def _start_profile_move(self, ax: _Axis, target: float, velocity: float, acceleration: float) -> None:
        """Profile position (mode 1): end point, peak velocity/acceleration, new setpoint edge."""
        cfg = ax.cfg
        self.supervisor.check_setpoint(ax.axis, target)
        velocity = min(max(velocity, 0.05 * cfg.limits.max_velocity), cfg.limits.max_velocity)
        acceleration = min(max(acceleration, 0.05 * cfg.limits.max_acceleration), cfg.limits.max_acceleration)
        self._sdo_write(ax, Od.PROFILE_VELOCITY, 0, "I", cfg.velocity_units(velocity))
        self._sdo_write(ax, Od.PROFILE_ACCELERATION, 0, "I", cfg.acceleration_units(acceleration))
        self._sdo_write(ax, Od.PROFILE_DECELERATION, 0, "I", cfg.acceleration_units(acceleration))
        ax.setpoint = target
        ax.target_counts = cfg.to_counts(target)
        self._sdo_write(ax, Od.TARGET_POSITION, 0, "i", ax.target_counts)
        self._set_controlword(ax, _CW_ENABLED | int(CHANGE_SET_IMMEDIATELY))
        self._set_controlword(ax, _CW_ENABLED | int(CHANGE_SET_IMMEDIATELY) | int(NEW_SETPOINT))

    def _settle(self, targets: Mapping[int, float], end_by: float) -> None:
        tol = self.config.target_tolerance
        while True:
            self._check_cancel()
            off = {a: abs(self._axes[a].position - t) for a, t in targets.items()}
            if all(v <= tol for v in off.values()):
                for a in targets:
                    ax = self._axes[a]
                    if ax.mode is MotionMode.PP:
                        self._set_controlword(ax, _CW_ENABLED)
                return
            if time.monotonic() > end_by:
                axis, err = max(off.items(), key=lambda kv: kv[1])
                raise AxisTimeoutError(
                    f"axis {axis} did not settle: {err:.4f} {self._axes[axis].cfg.unit} from its target, tolerance "
                    f"{tol:g}",
                    axis,
                )
            with self._cond:
                self._cond.wait(0.02)

    def wait(self, timeout_s: float) -> MotionOutcome:
        """Block until the running command ends or ``timeout_s`` passes."""
        if not (math.isfinite(timeout_s) and timeout_s >= 0):
            raise ValueError(f"timeout_s must be a finite number >= 0, got {timeout_s}")
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._outcome is MotionOutcome.RUNNING:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            return self._outcome

    # ------------------------------------------------------------------ observation
    def status(self) -> AxesStatus:
        trip = self.supervisor.tripped
        axes = {}
        for a, ax in self._axes.items():
            fault = None
            if ax.state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
                fault = f"drive {ax.state.value} (statusword 0x{ax.statusword:04X})"
            elif trip is not None and trip.axis == a:
                fault = trip.cause.value
            axes[a] = AxisState(
                axis=a,
                position=ax.position,
                velocity=ax.velocity,
                following_error=ax.setpoint - ax.position if ax.state is S.OPERATION_ENABLED else 0.0,
                enabled=ax.state is S.OPERATION_ENABLED,
                homed=ax.homed,
                fault=fault,
            )
        with self._lock:
            return AxesStatus(
                backend=self.name,
                state=self._state,
                outcome=self._outcome,
                axes=axes,
                time_s=time.monotonic() - self._t0,
                message=self._message,
            )

    def drive_states(self) -> dict[int, Cia402State]:
        """CiA 402 state of every drive (from the latest statusword)."""
        return {a: ax.state for a, ax in self._axes.items()}

    def transports(self) -> dict[int, str]:
        """``"pdo"`` or ``"sdo"`` per axis (after connect)."""
        return {a: "pdo" if ax.pdo else "sdo" for a, ax in self._axes.items()}

    def subscribe(self, listener: StatusListener) -> Callable[[], None]:
        return self._listeners.add(listener)

    def _notify(self, force: bool = False) -> None:
        """Listeners get every state change, and positions at most 25 Hz while moving."""
        if not self._listeners:
            return
        now = time.monotonic()
        if not force and (now - self._last_notify_s < 0.04 or self._state not in (BackendState.MOVING,
                                                                                   BackendState.HOMING)):  # fmt: skip
            return
        self._last_notify_s = now
        self._listeners.notify(self.status())

    def __enter__(self) -> CanopenAxes:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
