"""Simulated axes: six position-controlled servos that follow setpoints like real drives.

Each axis is a second-order following-error model, ``x'' = w^2 (x_sp - x) + 2 z w (v_sp - v)``
(a position loop with velocity feed-forward, so the lag grows with acceleration as on a
real drive), discretised exactly for the step length. Positions are read through an
encoder quantised to ``encoder_counts_per_unit`` of ``axes.toml``. Setpoints outside the
travel are refused with :class:`~app.errors.AxisLimitError` before anything moves; a
following error above the limit, a drive fault or a lost link end in a quick stop (a
deceleration ramp) and a state that needs :meth:`SimulatedAxes.reset`.

Three ways to run it:

* deterministic: call :meth:`SimulatedAxes.step` with a fixed ``dt_s`` (tests, rehearsal);
* as fast as possible: :meth:`SimulatedAxes.wait` advances simulated time itself (CLI);
* real time: :meth:`SimulatedAxes.start_realtime` steps on a background thread (GUI).

Views observe it through :meth:`SimulatedAxes.subscribe` (state changes immediately, and
positions every ``notify_period_s`` of simulated time during motion).

Supervision is the same :class:`~app.axes.supervision.Supervisor` as the CANopen backend's
(:attr:`SimulatedAxes.supervisor`): the segmentation watchdog armed for an insertion
(:meth:`SimulatedAxes.arm_segmentation_watchdog`, fed by
:meth:`SimulatedAxes.feed_segmentation`) is polled every simulation step, in simulated time
when the simulation is stepped by the caller and in wall-clock time while the real-time
thread runs; a stale segmentation quick-stops every axis and latches a FAULT until
:meth:`SimulatedAxes.reset`.
"""

from __future__ import annotations

import contextlib
import enum
import json
import logging
import math
import os
import tempfile
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.axes.base import AxesStatus, AxisState, BackendState, MotionOutcome, StatusListener
from app.axes.supervision import Supervisor, Trip, TripCause
from app.config import AxesConfig, load_axes_config
from app.errors import (
    AxisConnectionError,
    AxisError,
    AxisFaultError,
    AxisLimitError,
    AxisTimeoutError,
    PlanningError,
)
from app.observe import Listeners
from app.planning.move import compute_move
from app.planning.trajectory import SampledTrajectory

log = logging.getLogger(__name__)

#: Version of the JSON state file layout.
STATE_FILE_VERSION = 1


class SimFault(enum.Enum):
    """Faults that can be injected into a simulated axis."""

    DRIVE_FAULT = "drive_fault"  # the drive reports a fault (e.g. over-current) at once
    STALL = "stall"  # the axis is blocked mechanically; the following error grows until it trips
    CONNECTION_LOST = "connection_lost"  # the link to all drives drops


@dataclass(frozen=True, slots=True)
class ServoModel:
    """Dynamics and supervision of the simulated drives.

    Attributes
    ----------
    natural_frequency_hz : float
        Bandwidth of the position loop (w = 2 pi f).
    damping_ratio : float
        Damping of the position loop (z).
    following_error_limit_mm, following_error_limit_deg : float
        |setpoint - actual| that trips a fault, for linear and rotary axes.
    position_window_mm, position_window_deg : float
        |target - actual| within which a move counts as arrived (CiA 402 "target reached").
    settle_timeout_s : float
        How long after the end of a trajectory the axes may take to settle.
    quick_stop_deceleration_scale : float
        Quick-stop deceleration as a multiple of each axis's ``max_acceleration``.
    homing_velocity_scale : float
        Homing speed as a fraction of ``max_velocity``.
    step_s : float
        Longest internal step; longer ``step()`` calls are split.
    notify_period_s : float
        Period of position notifications to listeners during motion (simulated time).
    """

    natural_frequency_hz: float = 25.0
    damping_ratio: float = 0.9
    following_error_limit_mm: float = 1.0
    following_error_limit_deg: float = 2.0
    position_window_mm: float = 0.002
    position_window_deg: float = 0.01
    settle_timeout_s: float = 2.0
    quick_stop_deceleration_scale: float = 1.0
    homing_velocity_scale: float = 0.25
    step_s: float = 0.001
    notify_period_s: float = 0.02

    def __post_init__(self) -> None:
        for key in (
            "natural_frequency_hz",
            "damping_ratio",
            "following_error_limit_mm",
            "following_error_limit_deg",
            "position_window_mm",
            "position_window_deg",
            "settle_timeout_s",
            "quick_stop_deceleration_scale",
            "homing_velocity_scale",
            "step_s",
            "notify_period_s",
        ):
            value = getattr(self, key)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (math.isfinite(value) and value > 0)
            ):
                raise ValueError(f"ServoModel.{key} must be a positive number, got {value!r}")
        if self.homing_velocity_scale > 1.0:
            raise ValueError(f"homing_velocity_scale must be <= 1, got {self.homing_velocity_scale!r}")
        if self.step_s > 0.01:
            raise ValueError(f"step_s {self.step_s} s is too coarse for the servo model; use <= 0.01 s")


def _discretise(omega: float, zeta: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of the servo over ``dt``.

    ``[x, v]' = A [x, v] + B [x_sp, v_sp]`` with A = [[0, 1], [-w^2, -2 z w]], B = [[0, 0],
    [w^2, 2 z w]]; returns (Phi, Gamma), each (2, 2), so that
    ``[x, v](t + dt) = Phi [x, v](t) + Gamma [x_sp, v_sp]``.
    """
    from scipy.linalg import expm

    m = np.zeros((4, 4))
    m[0, 1] = 1.0
    m[1, 0] = -(omega**2)
    m[1, 1] = -2.0 * zeta * omega
    m[1, 2] = omega**2
    m[1, 3] = 2.0 * zeta * omega
    e = expm(m * dt)
    return np.ascontiguousarray(e[:2, :2]), np.ascontiguousarray(e[:2, 2:])


#: States in which the following-error supervision no longer trips (already stopping).
_UNSUPERVISED = (BackendState.FAULT, BackendState.DISCONNECTED)


class _Command(enum.Enum):
    NONE = "none"
    FOLLOW = "follow"
    HOME = "home"


class SimulatedAxes:
    """Six simulated CiA 402-like position servos behind the :class:`AxesBackend` protocol.

    Parameters
    ----------
    config : AxesConfig, optional
        Axis limits and encoder resolution (default: the shipped ``axes.toml``).
    servo : ServoModel, optional
        Dynamics and supervision parameters.
    state_path : str or Path, optional
        JSON file the state is loaded from on :meth:`connect` and saved to on
        :meth:`close`, so separate processes (CLI calls) act like one machine.
    homed : bool
        Whether a fresh simulator starts referenced (as drives with absolute encoders do);
        pass ``False`` to rehearse homing.
    initial_positions : Mapping[int, float], optional
        Start positions of a fresh simulator (default: each axis's home position).
    """

    name = "sim"

    def __init__(
        self,
        config: AxesConfig | None = None,
        *,
        servo: ServoModel | None = None,
        state_path: str | Path | None = None,
        homed: bool = True,
        initial_positions: Mapping[int, float] | None = None,
    ) -> None:
        self.config = config if config is not None else load_axes_config()
        self.servo = servo if servo is not None else ServoModel()
        self.state_path = Path(state_path) if state_path is not None else None
        #: Note about the state file (e.g. it was corrupt and was reset), "" if none.
        self.state_note = ""
        self.axis_ids: tuple[int, ...] = tuple(sorted(self.config.axes))
        self._index = {a: i for i, a in enumerate(self.axis_ids)}
        cfgs = [self.config.axes[a] for a in self.axis_ids]
        n = len(cfgs)
        self._min = np.array([c.min_position for c in cfgs])
        self._max = np.array([c.max_position for c in cfgs])
        self._home = np.array([c.home_position for c in cfgs])
        self._vmax = np.array([c.max_velocity for c in cfgs])
        self._counts = np.array([c.encoder_counts_per_unit for c in cfgs])
        self._inv_counts = 1.0 / self._counts
        rotary = np.array([c.kind == "revolute" for c in cfgs])
        s = self.servo
        self._fe_limit = np.where(rotary, s.following_error_limit_deg, s.following_error_limit_mm)
        # A window below half an encoder count could never be met; the CLI reads "reached"
        # with the same floor (app/cli/axes.py).
        self._window = np.maximum(
            np.where(rotary, s.position_window_deg, s.position_window_mm), 0.5001 * self._inv_counts
        )
        # Below this speed (unit/s) an axis counts as at rest after a quick stop.
        self._rest_velocity = self._window * 10.0
        self._qs_decel = np.array([c.max_acceleration for c in cfgs]) * s.quick_stop_deceleration_scale
        self._omega = 2.0 * math.pi * s.natural_frequency_hz
        self._coeffs: dict[float, tuple[np.ndarray, np.ndarray]] = {}

        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._listeners: Listeners[AxesStatus] = Listeners("axes")
        self._thread: threading.Thread | None = None
        self._stop_thread = threading.Event()
        # Stops asked for from any thread (quick stop, supervisor trip), queued without
        # the lock: a fast wait() retakes the lock between bursts and Python locks are
        # not fair, so the stepping loop applies what is queued rather than starve it.
        self._pending_stops: deque[Callable[[], None]] = deque()

        start = self._home.copy()
        if initial_positions is not None:
            for axis, value in initial_positions.items():
                i = self._axis_index(axis)
                value = float(value)
                if not (math.isfinite(value) and self._min[i] <= value <= self._max[i]):
                    raise AxisLimitError(
                        f"axis {axis}: initial position {value!r} is outside travel {self._min[i]:g}–{self._max[i]:g}",
                        axis,
                    )
                start[i] = value
        self._fresh_positions = start.copy()
        self._fresh_homed = bool(homed)
        # Physical state (continuous) and setpoint, each stacked (2, n) as (position,
        # velocity) so one step is two 2x2 matrix products; _x, _v, _sp, _sv are row views.
        self._xv = np.zeros((2, n))
        self._spv = np.zeros((2, n))
        self._x, self._v = self._xv[0], self._xv[1]
        self._sp, self._sv = self._spv[0], self._spv[1]
        self._x[:] = start
        self._sp[:] = start
        self._enabled = np.zeros(n, dtype=bool)
        self._homed = np.full(n, bool(homed))
        self._blocked = np.zeros(n, dtype=bool)
        self._faults: list[str | None] = [None] * n
        self._time_s = 0.0
        self._state = BackendState.DISCONNECTED
        self._outcome = MotionOutcome.NONE
        self._message = ""
        self._ramping = False
        # Current command.
        self._command = _Command.NONE
        self._traj: SampledTrajectory | None = None
        self._traj_cols: np.ndarray | None = None
        self._traj_pv: np.ndarray | None = None  # (N, 2, K) positions and velocities
        self._traj_t = 0.0
        self._deadline_s = math.inf
        self._home_axes: np.ndarray | None = None
        self._scheduled: list[tuple[float, int, SimFault]] = []
        self._next_notify_s = 0.0
        self._loaded = False
        # Supervision shared with the CANopen backend. Its clock is simulated time while the
        # caller steps the simulation and wall-clock time while the real-time thread runs;
        # the bases keep it continuous when the mode changes, so an armed watchdog neither
        # jumps nor forgets how long ago the last segmentation came.
        self._wall_clock = False
        self._clock_base_s = 0.0
        self._watchdog_armed = False
        self._polling = False
        #: The generic safety supervisor (app.axes.supervision); trips quick-stop every axis.
        self.supervisor = Supervisor(
            limits={a: (float(self._min[i]), float(self._max[i])) for i, a in enumerate(self.axis_ids)},
            following_error_limit={a: float(self._fe_limit[i]) for i, a in enumerate(self.axis_ids)},
            heartbeat_timeout_s=None,  # the simulated link has no heartbeat
            clock=self._supervision_clock,
        )
        self.supervisor.add_trip_listener(self._on_trip)

    # ------------------------------------------------------------------ helpers
    def _axis_index(self, axis: int) -> int:
        try:
            return self._index[int(axis)]
        except (KeyError, TypeError, ValueError):
            raise AxisError(f"no axis {axis!r}; axes are {list(self.axis_ids)}", None) from None

    def _indices(self, axes: Iterable[int] | None) -> np.ndarray:
        if axes is None:
            return np.arange(len(self.axis_ids))
        return np.array(sorted({self._axis_index(a) for a in axes}), dtype=int)

    def _require_link(self) -> None:
        if self._state is BackendState.DISCONNECTED:
            raise AxisConnectionError(f"simulated axes are not connected{self._cause()}; call connect() first")

    def _cause(self) -> str:
        return f" ({self._message})" if self._message else ""

    def _require_no_fault(self, what: str) -> None:
        if not self.supervisor.allow_setpoints() or self._state in (BackendState.FAULT, BackendState.QUICK_STOP):
            raise AxisFaultError(
                f"cannot {what}: axes are in {self._state.value}{self._cause()}; reset first",
                self._first_fault_axis(),
            )

    def _first_fault_axis(self) -> int | None:
        for i, f in enumerate(self._faults):
            if f is not None:
                return self.axis_ids[i]
        return None

    def _quantised(self) -> np.ndarray:
        return np.round(self._x * self._counts) * self._inv_counts

    def _set_state(self, state: BackendState, outcome: MotionOutcome | None = None, message: str | None = None) -> None:
        self._state = state
        if outcome is not None:
            self._outcome = outcome
        if message is not None:
            self._message = message
        self._cond.notify_all()

    def _snapshot(self) -> AxesStatus:
        xq = self._quantised()
        fe = self._sp - xq
        axes = {
            a: AxisState(
                axis=a,
                position=float(xq[i]),
                velocity=float(self._v[i]),
                following_error=float(fe[i]),
                enabled=bool(self._enabled[i]),
                homed=bool(self._homed[i]),
                fault=self._faults[i],
            )
            for i, a in enumerate(self.axis_ids)
        }
        return AxesStatus(
            backend=self.name,
            state=self._state,
            outcome=self._outcome,
            axes=axes,
            time_s=self._time_s,
            message=self._message,
        )

    def _notify(self) -> None:
        if self._listeners:
            self._listeners.notify(self.status())

    # --------------------------------------------------------------- protocol
    def connect(self) -> None:
        """Open the (simulated) link; loads the state file if one is configured.

        A corrupt or unreadable state file is reported in :attr:`state_note` and the
        status message, and the simulator starts fresh at home; it never raises for it.
        """
        with self._lock:
            if self._state is not BackendState.DISCONNECTED:
                return
            # A new session: supervision starts clean (an armed watchdog restarts its clock),
            # as in the CANopen backend; a fault kept in the state file still needs reset().
            self.supervisor.reset()
            if self.state_path is not None and not self._loaded:
                self._load_state(self.state_path)
            else:
                # Reconnecting in the same process keeps what the simulation knows;
                # the drives come back powered off.
                self._enabled[:] = False
                self._state = BackendState.DISABLED
            self._loaded = True
            self._cond.notify_all()
        self._notify()

    def close(self) -> None:
        """Stop the real-time thread, bring moving axes to rest, save the state; idempotent."""
        self.stop_realtime()
        with self._lock:
            if self._state is BackendState.DISCONNECTED and self.state_path is None:
                return
            if self._state in (BackendState.MOVING, BackendState.HOMING) or self._ramping:
                self._begin_quick_stop("closed during motion", BackendState.QUICK_STOP, MotionOutcome.STOPPED)
                self._run_fast(self._ramp_time_s() + 1.0, lambda: not self._ramping)
            if self.state_path is not None and self._state is not BackendState.DISCONNECTED:
                self._save_state(self.state_path)
            self._set_state(BackendState.DISCONNECTED)
            self._enabled[:] = False
        self._notify()

    def enable(self, axes: Iterable[int] | None = None) -> None:
        """Power the axes (all by default); they hold their current position."""
        with self._lock:
            self._require_link()
            self._require_no_fault("enable")
            idx = self._indices(axes)
            self._sp[idx] = self._x[idx]
            self._sv[idx] = 0.0
            self._enabled[idx] = True
            if self._state is BackendState.DISABLED:
                self._set_state(BackendState.IDLE)
        self._notify()

    def disable(self, axes: Iterable[int] | None = None) -> None:
        """Remove power (all by default). Refused while moving: quick stop first."""
        with self._lock:
            self._require_link()
            if self._state in (BackendState.MOVING, BackendState.HOMING) or self._ramping:
                raise AxisError("cannot disable while the axes move; quick stop (estop) first")
            idx = self._indices(axes)
            self._enabled[idx] = False
            self._v[idx] = 0.0
            self._sv[idx] = 0.0
            self._sp[idx] = self._x[idx]
            if not self._enabled.any() and self._state is BackendState.IDLE:
                self._set_state(BackendState.DISABLED)
        self._notify()

    def home(self, axes: Iterable[int] | None = None, timeout_s: float = 30.0) -> None:
        """Start homing: each axis drives at the homing speed to its home position.

        Returns at once; :meth:`wait` gives the outcome (TIMED_OUT if it takes longer than
        ``timeout_s`` of simulated time).
        """
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise AxisError(f"homing timeout {timeout_s!r} s must be a positive number")
        with self._lock:
            self._require_link()
            self._require_no_fault("home")
            self._require_idle("home")
            idx = self._indices(axes)
            self._require_enabled(idx, "home")
            current = {self.axis_ids[i]: float(self._quantised()[i]) for i in idx}
            targets = {self.axis_ids[i]: float(self._home[i]) for i in idx}
            try:
                move = compute_move(
                    current,
                    targets,
                    self.config,
                    rate_hz=self.config.control_rate_hz,
                    velocity_scale=self.servo.homing_velocity_scale,
                    name="home",
                )
            except PlanningError as exc:
                raise AxisError(f"cannot home: {exc}") from None
            self._homed[idx] = False
            self._start(move.sample(), _Command.HOME, timeout_s)
            self._home_axes = idx
        self._notify()

    def follow(self, trajectory: SampledTrajectory) -> None:
        """Start following ``trajectory``; returns at once (outcome RUNNING).

        Raises
        ------
        AxisLimitError
            If any sample leaves an axis's travel or exceeds its velocity limit (nothing moves).
        AxisError
            Unknown axis, axes not enabled or not homed, the trajectory does not start at
            the current position, or the backend is not idle.
        """
        with self._lock:
            self._require_link()
            self._require_no_fault("follow a trajectory")
            self._require_idle("follow a trajectory")
            cols = np.array([self._axis_index(a) for a in trajectory.axes], dtype=int)
            self._check_trajectory(trajectory, cols)
            self._require_enabled(cols, "move")
            not_homed = [self.axis_ids[i] for i in cols if not self._homed[i]]
            if not_homed:
                raise AxisError(f"axes {not_homed} are not homed; home them first", not_homed[0])
            self._start(trajectory, _Command.FOLLOW, math.inf)
        self._notify()

    def move_to(self, targets: Mapping[int, float], velocity_scale: float = 1.0) -> SampledTrajectory:
        """Plan a move from the current positions with Ruckig and follow it; returns the plan.

        Raises
        ------
        AxisLimitError
            If a target is outside travel or not a finite number (nothing moves).
        """
        with self._lock:
            xq = self._quantised()
            current = {a: float(xq[self._axis_index(a)]) for a in targets}
            for a, value in targets.items():
                i = self._axis_index(a)
                try:
                    ok = math.isfinite(float(value)) and self._min[i] <= float(value) <= self._max[i]
                except (TypeError, ValueError):
                    ok = False
                if not ok:
                    unit = self.config.axes[self.axis_ids[i]].unit
                    shown = f"{float(value):.4g}" if isinstance(value, int | float) else repr(value)
                    raise AxisLimitError(
                        f"axis {a} target {shown} {unit} is outside travel {self._min[i]:g}–{self._max[i]:g} "
                        f"{unit} ({self.config.path}); nothing moved",
                        int(a),
                    )
            try:
                traj = compute_move(current, targets, self.config, velocity_scale=velocity_scale).sample()
            except PlanningError as exc:
                raise AxisLimitError(str(exc)) from None
            self.follow(traj)
            return traj

    def wait(self, timeout_s: float) -> MotionOutcome:
        """Block until the current command ends and the axes are at rest, or ``timeout_s``.

        With the real-time thread running this waits in wall-clock time; otherwise it
        advances simulated time as fast as possible by up to ``timeout_s``.
        """
        if not (math.isfinite(timeout_s) and timeout_s >= 0):
            raise AxisError(f"wait timeout {timeout_s!r} s must be a finite number >= 0")
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                self._cond.wait_for(self._done, timeout=timeout_s)
                return self._outcome
            end_s = self._time_s + timeout_s
        wall_end = time.monotonic() + 10.0 * timeout_s + 5.0
        while True:
            # Run in short bursts and let go of the lock in between, so another thread
            # (an E-stop button) is never kept waiting for a whole move.
            with self._lock:
                if self._done() or self._time_s >= end_s - 1e-12 or time.monotonic() > wall_end:
                    return self._outcome
                self._run_fast(end_s - self._time_s, self._done, max_steps=256)

    def status(self) -> AxesStatus:
        """Current snapshot (positions as read by the encoders)."""
        with self._lock:
            return self._snapshot()

    def quick_stop(self, reason: str = "quick stop") -> None:
        """Decelerate every axis to rest at the quick-stop deceleration; never raises.

        Safe from any thread: the stop takes effect at the next simulation step even
        while another thread is inside :meth:`wait` or :meth:`step`.
        """
        try:
            self._request_stop(lambda: self._apply_quick_stop(reason))
        except Exception:  # E-stop must never raise; log and keep going
            log.exception("quick stop failed in the simulator")
        self._notify()

    def _request_stop(self, apply: Callable[[], None]) -> None:
        self._pending_stops.append(apply)
        with self._lock:
            self._apply_pending_stops()

    def _apply_pending_stops(self) -> None:
        """Apply the queued stops in order (lock held)."""
        while self._pending_stops:  # only lock holders pop, so popleft cannot find it empty
            apply = self._pending_stops.popleft()
            try:
                apply()
            except Exception:  # a stop must never raise into the stepping thread
                log.exception("simulated axes: applying a stop failed")

    def _apply_quick_stop(self, reason: str) -> None:
        if self._state is BackendState.DISCONNECTED:
            self._message = f"{reason} (not connected: nothing to stop)"
            return
        state = BackendState.FAULT if self._state is BackendState.FAULT else BackendState.QUICK_STOP
        outcome = MotionOutcome.STOPPED if self._outcome is MotionOutcome.RUNNING else None
        self._begin_quick_stop(reason, state, outcome)

    def reset(self) -> None:
        """Clear faults, quick stop and injected faults; state DISABLED.

        Raises
        ------
        AxisError
            If the axes are still decelerating or moving.
        """
        with self._lock:
            self._require_link()
            if self._ramping or self._state in (BackendState.MOVING, BackendState.HOMING):
                raise AxisError("cannot reset while the axes move; wait until they are at rest")
            self._faults = [None] * len(self.axis_ids)
            self._blocked[:] = False
            self._scheduled.clear()
            self._enabled[:] = False
            self._sp[:] = self._x
            self._sv[:] = 0.0
            # The operator's acknowledgement; an armed watchdog restarts its clock now.
            self.supervisor.reset()
            self._set_state(BackendState.DISABLED, message="")
        self._notify()

    def subscribe(self, listener: StatusListener) -> Callable[[], None]:
        """Call ``listener(status)`` on every state change and periodically during motion."""
        return self._listeners.add(listener)

    # ------------------------------------------------------------ supervision
    def _supervision_clock(self) -> float:
        if self._wall_clock:
            return time.monotonic() - self._clock_base_s
        return self._time_s + self._clock_base_s

    def _switch_clock(self, wall: bool) -> None:
        """Change the supervision clock between simulated and wall time, continuously."""
        with self._lock:
            if wall == self._wall_clock:
                return
            now = self._supervision_clock()
            self._wall_clock = wall
            self._clock_base_s = time.monotonic() - now if wall else now - self._time_s

    def _on_trip(self, trip: Trip) -> None:
        """Supervisor trip: quick stop of every axis and a latched FAULT (any thread)."""
        try:
            self._request_stop(lambda: self._apply_trip(trip))
        except Exception:  # a trip must always leave the axes stopping; never raise into the caller
            log.exception("simulated axes: handling the supervision trip failed")
        log.error("supervision trip: %s", trip.message)
        if not self._polling:  # tripped from outside a step (another thread, a direct call)
            self._notify()

    def _apply_trip(self, trip: Trip) -> None:
        if self._state is BackendState.DISCONNECTED:
            self._message = str(trip.error())
            return
        if self._state is BackendState.FAULT:
            # An earlier fault already stopped the axes; it stays the reported cause.
            return
        running = self._outcome is MotionOutcome.RUNNING
        if trip.cause is TripCause.E_STOP:  # an operator stop, as in the CANopen backend
            state, outcome = BackendState.QUICK_STOP, MotionOutcome.STOPPED if running else None
        else:
            state, outcome = BackendState.FAULT, MotionOutcome.FAULTED if running else None
        self._begin_quick_stop(str(trip.error()), state, outcome)
        if trip.axis is not None and trip.axis in self._index:
            self._faults[self._index[trip.axis]] = trip.cause.value

    def arm_segmentation_watchdog(self, timeout_s: float) -> None:
        """Quick-stop every axis if :meth:`feed_segmentation` is not called for ``timeout_s`` s.

        The watchdog runs on the simulated clock while the caller steps the simulation
        (:meth:`step`, :meth:`wait`) and on the wall clock while the real-time thread runs.

        Raises
        ------
        AxisError
            If ``timeout_s`` is not a positive finite number.
        """
        try:
            self.supervisor.arm_segmentation_watchdog(float(timeout_s))
        except (TypeError, ValueError) as exc:
            raise AxisError(f"{exc}; give the longest allowed gap between segmentations in s") from None
        with self._lock:
            self._watchdog_armed = True

    def feed_segmentation(self) -> None:
        """A fresh segmentation arrived (insertion watchdog); any thread."""
        self.supervisor.feed_segmentation()

    def disarm_segmentation_watchdog(self) -> None:
        """Stop requiring fresh segmentations."""
        with self._lock:
            self._watchdog_armed = False
            self.supervisor.disarm_segmentation_watchdog()

    def raise_if_faulted(self) -> None:
        """Raise the typed error of a latched fault, quick stop or timed-out command, if any.

        Raises
        ------
        AxisFaultError, AxisLimitError, AxisConnectionError
            The supervisor's trip (cause and axis), a simulated drive fault or following
            error, or a quick stop, until :meth:`reset`.
        AxisTimeoutError
            If the last command timed out.
        """
        self.supervisor.raise_if_tripped()
        with self._lock:
            state, outcome, message = self._state, self._outcome, self._message
            axis = self._first_fault_axis()
        if state is BackendState.FAULT:
            raise AxisFaultError(f"simulated axes faulted: {message or 'fault'}; reset after checking", axis)
        if state is BackendState.QUICK_STOP:
            raise AxisFaultError(f"simulated axes quick-stopped: {message or 'quick stop'}; reset to move again", axis)
        if outcome is MotionOutcome.TIMED_OUT:
            raise AxisTimeoutError(f"the last command timed out: {message or 'timeout'}", axis)

    # ------------------------------------------------------------ fault injection
    def inject_fault(self, axis: int, fault: SimFault | str, after_s: float = 0.0) -> None:
        """Make ``fault`` happen on ``axis`` after ``after_s`` of simulated time."""
        fault = SimFault(fault)
        i = self._axis_index(axis)
        if not (math.isfinite(after_s) and after_s >= 0):
            raise AxisError(f"after_s {after_s!r} must be a finite number >= 0")
        with self._lock:
            self._scheduled.append((self._time_s + after_s, i, fault))
            self._scheduled.sort(key=lambda e: e[0])
            if after_s == 0.0:
                self._apply_scheduled()
        self._notify()

    def _apply_scheduled(self) -> bool:
        changed = False
        while self._scheduled and self._scheduled[0][0] <= self._time_s + 1e-12:
            _, i, fault = self._scheduled.pop(0)
            axis = self.axis_ids[i]
            changed = True
            if fault is SimFault.STALL:
                self._blocked[i] = True
            elif fault is SimFault.DRIVE_FAULT:
                self._faults[i] = "drive fault (injected)"
                self._fault(f"axis {axis}: drive fault (injected)")
            elif fault is SimFault.CONNECTION_LOST and self._state is not BackendState.DISCONNECTED:
                # The drives' own reaction to a lost link is a quick stop, which the
                # simulation keeps integrating; the app sees nothing until it reconnects.
                outcome = MotionOutcome.FAULTED if self._outcome is MotionOutcome.RUNNING else None
                self._begin_quick_stop(f"axis {axis}: connection lost (injected)", BackendState.DISCONNECTED, outcome)
                if not self._ramping:
                    self._enabled[:] = False
        return changed

    # -------------------------------------------------------------- internals
    def _require_idle(self, what: str) -> None:
        if self._state is not BackendState.IDLE or self._ramping:
            raise AxisError(f"cannot {what}: backend is {self._state.value}, expected idle (enable the axes first)")

    def _require_enabled(self, idx: np.ndarray, what: str) -> None:
        off = [self.axis_ids[i] for i in idx if not self._enabled[i]]
        if off:
            raise AxisError(f"cannot {what}: axes {off} are not enabled", off[0])

    def _check_trajectory(self, traj: SampledTrajectory, cols: np.ndarray) -> None:
        if not (math.isfinite(traj.rate_hz) and traj.rate_hz > 0):
            raise AxisError(f"trajectory rate {traj.rate_hz!r} Hz must be positive")
        lo = traj.position.min(axis=0)
        hi = traj.position.max(axis=0)
        for c, i in enumerate(cols):
            axis = self.axis_ids[i]
            unit = self.config.axes[axis].unit
            if lo[c] < self._min[i] - 1e-9 or hi[c] > self._max[i] + 1e-9:
                bad = lo[c] if lo[c] < self._min[i] else hi[c]
                raise AxisLimitError(
                    f"axis {axis} setpoint {bad:.4g} {unit} is outside travel {self._min[i]:g}–{self._max[i]:g} "
                    f"{unit} ({self.config.path}); trajectory {traj.name!r} refused, nothing moved",
                    axis,
                )
            vpeak = float(np.max(np.abs(traj.velocity[:, c])))
            if vpeak > self._vmax[i] * (1 + 1e-6):
                raise AxisLimitError(
                    f"axis {axis} setpoint velocity {vpeak:.4g} {unit}/s exceeds max_velocity {self._vmax[i]:g} "
                    f"{unit}/s; trajectory {traj.name!r} refused, nothing moved",
                    axis,
                )
            start = traj.position[0, c]
            tol = max(10.0 * self._inv_counts[i], float(self._window[i]) * 5.0)
            if abs(start - self._x[i]) > tol:
                raise AxisError(
                    f"axis {axis}: trajectory {traj.name!r} starts at {start:.4g} {unit} but the axis is at "
                    f"{self._x[i]:.4g} {unit}; plan from the current position",
                    axis,
                )

    def _start(self, traj: SampledTrajectory, command: _Command, timeout_s: float) -> None:
        self._traj = traj
        self._traj_cols = np.array([self._index[a] for a in traj.axes], dtype=int)
        self._traj_pv = np.stack((traj.position, traj.velocity), axis=1)
        self._traj_t = 0.0
        self._command = command
        self._deadline_s = self._time_s + timeout_s
        self._next_notify_s = self._time_s
        state = BackendState.HOMING if command is _Command.HOME else BackendState.MOVING
        self._set_state(state, MotionOutcome.RUNNING, "")

    def _end_command(self) -> None:
        self._command = _Command.NONE
        self._traj = None
        self._traj_cols = None
        self._traj_pv = None
        self._home_axes = None

    def _begin_quick_stop(self, reason: str, state: BackendState, outcome: MotionOutcome | None) -> None:
        self._end_command()
        # Ramp the demand from the actual motion down to rest, like CiA 402 quick stop.
        self._sp[:] = self._x
        self._sv[:] = np.where(self._enabled, self._v, 0.0)
        self._ramping = bool(np.any(self._sv != 0.0))
        self._set_state(state, outcome, reason)

    def _fault(self, message: str) -> None:
        outcome = MotionOutcome.FAULTED if self._outcome is MotionOutcome.RUNNING else None
        self._begin_quick_stop(message, BackendState.FAULT, outcome)

    def _ramp_time_s(self) -> float:
        return float(np.max(np.abs(self._sv) / self._qs_decel)) if self._ramping else 0.0

    def _done(self) -> bool:
        return self._outcome is not MotionOutcome.RUNNING and not self._ramping

    def _run_fast(self, duration_s: float, until: Callable[[], bool], max_steps: int | None = None) -> None:
        """Advance simulated time by up to ``duration_s`` (and ``max_steps``) until ``until()`` (lock held)."""
        step = self.servo.step_s
        end = self._time_s + duration_s
        # A generous wall-clock guard so a pathological case can never hang a caller.
        wall_end = time.monotonic() + 10.0 * duration_s + 5.0
        k = 0
        while not until() and self._time_s < end - 1e-12:
            before = (self._state, self._outcome)
            self._step_once(min(step, end - self._time_s))
            k += 1
            if self._listeners and (
                (self._state, self._outcome) != before
                or (self._time_s >= self._next_notify_s and self._state is not BackendState.IDLE)
            ):
                self._next_notify_s = self._time_s + self.servo.notify_period_s
                self._notify()
            if max_steps is not None and k >= max_steps:
                break
            if k % 256 == 0 and time.monotonic() > wall_end:
                break

    def step(self, dt_s: float) -> None:
        """Advance the simulation by ``dt_s`` seconds (split into steps of at most ``step_s``)."""
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise AxisError(f"step dt_s {dt_s!r} must be a positive number of seconds")
        notify = False
        with self._lock:
            state_before = (self._state, self._outcome)
            remaining = dt_s
            step = self.servo.step_s
            while remaining > 1e-12:
                h = step if remaining > step else remaining
                self._step_once(h)
                remaining -= h
            if (self._state, self._outcome) != state_before:
                notify = True
            elif self._listeners and self._time_s >= self._next_notify_s and self._state is not BackendState.IDLE:
                self._next_notify_s = self._time_s + self.servo.notify_period_s
                notify = True
        if notify:
            self._notify()

    def _step_once(self, h: float) -> None:
        """One integration step of length ``h`` (lock held). Kept tight: the bench times it."""
        if self._pending_stops:  # a stop from another thread while this one holds the lock
            self._apply_pending_stops()
        if self._scheduled and self._scheduled[0][0] <= self._time_s + 1e-12:
            self._apply_scheduled()
        if self._state is BackendState.DISCONNECTED and not self._ramping:
            self._time_s += h
            return
        if self._watchdog_armed and self._state is not BackendState.FAULT:
            # A trip calls _on_trip, which starts the quick-stop ramp in this very step;
            # step() / wait() notify the listeners of the new state afterwards.
            self._polling = True
            try:
                self.supervisor.poll()
            finally:
                self._polling = False
        c = self._coeffs.get(h)
        if c is None:
            if len(self._coeffs) > 16:
                self._coeffs.clear()
            c = self._coeffs[h] = _discretise(self._omega, self.servo.damping_ratio, h)
        spv = self._spv
        sp, sv = self._sp, self._sv
        # 1. Setpoint generation: trajectory (linear interpolation between samples, as a
        #    CSP drive does), or the quick-stop ramp.
        if self._traj is not None:
            pv = self._traj_pv
            self._traj_t += h
            f = self._traj_t * self._traj.rate_hz
            i = int(f)
            if i >= pv.shape[0] - 1:
                spv[0, self._traj_cols] = pv[-1, 0]
                spv[1, self._traj_cols] = 0.0
            else:
                row = pv[i]
                spv[:, self._traj_cols] = row + (f - i) * (pv[i + 1] - row)
        elif self._ramping:
            speed = np.abs(sv)
            new_speed = np.maximum(speed - self._qs_decel * h, 0.0)
            new_sv = np.sign(sv) * new_speed
            sp += 0.5 * (sv + new_sv) * h
            np.clip(sp, self._min, self._max, out=sp)
            sv[:] = new_sv
        # 2. Servo dynamics (exact discretisation), only for powered, unblocked axes.
        xv = self._xv
        x, v = self._x, self._v
        new = c[0] @ xv + c[1] @ spv
        moving = self._enabled & ~self._blocked
        if moving.all():
            xv[:] = new
        else:
            xv[:, moving] = new[:, moving]
            v[~moving] = 0.0
            off = ~self._enabled
            sp[off] = x[off]
            sv[off] = 0.0
        self._time_s += h
        # The quick stop ends when the demand is at rest and the servo has caught up.
        if (
            self._ramping
            and not sv.any()
            and np.all(np.abs(v) <= self._rest_velocity)
            and np.all(np.abs(sp - x) <= self._window)
        ):
            self._ramping = False
            if self._state is BackendState.DISCONNECTED:
                self._enabled[:] = False
            self._cond.notify_all()
        # 3. Supervision.
        xq = np.round(x * self._counts) * self._inv_counts
        err = np.abs(sp - xq)
        if self._state not in _UNSUPERVISED and (err > self._fe_limit).any():
            i = int(np.argmax(err - self._fe_limit))
            axis = self.axis_ids[i]
            unit = self.config.axes[axis].unit
            self._faults[i] = "following error"
            self._fault(
                f"axis {axis}: following error {err[i]:.4g} {unit} exceeds the limit {self._fe_limit[i]:g} {unit}"
            )
            return
        if self._command is not _Command.NONE:
            self._check_command_end(err)

    def _check_command_end(self, err: np.ndarray) -> None:
        traj = self._traj
        if traj is None:
            return
        cols = self._traj_cols
        if self._time_s > self._deadline_s:
            what = "homing" if self._command is _Command.HOME else "move"
            self._begin_quick_stop(f"{what} timed out", BackendState.QUICK_STOP, MotionOutcome.TIMED_OUT)
            return
        if self._traj_t * traj.rate_hz < traj.position.shape[0] - 1:
            return
        settled = bool(np.all(err[cols] <= self._window[cols]) and np.all(np.abs(self._v[cols]) <= self._window[cols]))
        if settled:
            if self._command is _Command.HOME and self._home_axes is not None:
                self._homed[self._home_axes] = True
            self._end_command()
            self._set_state(BackendState.IDLE, MotionOutcome.SUCCEEDED, "")
        elif self._traj_t > traj.duration_s + self.servo.settle_timeout_s:
            worst = int(cols[np.argmax(err[cols] - self._window[cols])])
            axis = self.axis_ids[worst]
            self._end_command()
            self._set_state(
                BackendState.IDLE,
                MotionOutcome.TIMED_OUT,
                f"axis {axis} did not settle within {self.servo.settle_timeout_s:g} s (error {err[worst]:.3g})",
            )

    # ------------------------------------------------------------ real time
    def start_realtime(self) -> None:
        """Step the simulation in real time on a background (daemon) thread."""
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                return
            self._stop_thread.clear()
            self._switch_clock(wall=True)
            self._thread = threading.Thread(target=self._realtime_loop, name="sim-axes", daemon=True)
            self._thread.start()

    def stop_realtime(self, timeout_s: float = 2.0) -> None:
        """Stop the real-time thread (waits at most ``timeout_s``)."""
        thread = self._thread
        if thread is None:
            return
        self._stop_thread.set()
        thread.join(timeout=timeout_s)
        self._thread = None
        self._switch_clock(wall=False)

    def _realtime_loop(self) -> None:
        period = self.servo.step_s
        last = time.monotonic()
        while not self._stop_thread.wait(period):
            now = time.monotonic()
            # Catch up at most 50 ms at once so a stalled process does not jump far.
            elapsed = min(now - last, 0.05)
            last = now
            try:
                self.step(elapsed)
            except Exception:  # keep the loop alive; the failure is logged for the operator
                log.exception("simulated axes step failed")

    # ------------------------------------------------------------- persistence
    def _fresh(self) -> None:
        self._x[:] = self._fresh_positions
        self._v[:] = 0.0
        self._sp[:] = self._x
        self._sv[:] = 0.0
        self._enabled[:] = False
        self._homed[:] = self._fresh_homed
        self._faults = [None] * len(self.axis_ids)
        self._state = BackendState.DISABLED
        self._outcome = MotionOutcome.NONE

    def _load_state(self, path: Path) -> None:
        if not path.exists():
            self._fresh()
            return
        try:
            raw = json.loads(path.read_text(encoding="utf-8"))
            self._restore(raw)
        except (OSError, ValueError, TypeError, KeyError) as exc:
            self._fresh()
            self.state_note = f"state file {path} was unreadable or corrupt ({exc}); the simulator was reset to home"
            self._message = self.state_note
            log.warning("%s", self.state_note)

    def _restore(self, raw: object) -> None:
        if not isinstance(raw, dict) or raw.get("version") != STATE_FILE_VERSION:
            raise ValueError(f"expected a version {STATE_FILE_VERSION} state object")
        axes = raw["axes"]
        n = len(self.axis_ids)
        x = np.empty(n)
        homed = np.zeros(n, dtype=bool)
        enabled = np.zeros(n, dtype=bool)
        faults: list[str | None] = [None] * n
        for i, a in enumerate(self.axis_ids):
            entry = axes[str(a)]
            pos = entry["position"]
            if isinstance(pos, bool) or not isinstance(pos, int | float) or not math.isfinite(pos):
                raise ValueError(f"axis {a}: position {pos!r} is not a finite number")
            if not self._min[i] - 1e-6 <= pos <= self._max[i] + 1e-6:
                raise ValueError(f"axis {a}: position {pos!r} is outside travel {self._min[i]:g}–{self._max[i]:g}")
            x[i] = pos
            homed[i] = bool(entry["homed"])
            enabled[i] = bool(entry["enabled"])
            fault = entry.get("fault")
            faults[i] = None if fault is None else str(fault)
        state = BackendState(raw["state"])
        message = str(raw.get("message", ""))
        if state in (BackendState.MOVING, BackendState.HOMING):
            # The previous process ended mid-motion (killed): treat it as a quick stop.
            state = BackendState.QUICK_STOP
            message = "the previous session ended during motion; reset before moving"
        if state is BackendState.DISCONNECTED:
            state = BackendState.DISABLED
        self._x[:] = x
        self._v[:] = 0.0
        self._sp[:] = x
        self._sv[:] = 0.0
        self._homed[:] = homed
        self._enabled[:] = enabled if state is not BackendState.DISABLED else False
        self._faults = faults
        self._state = state
        self._outcome = MotionOutcome(raw.get("outcome", "none"))
        self._message = message
        self._time_s = float(raw.get("time_s", 0.0)) if math.isfinite(float(raw.get("time_s", 0.0))) else 0.0

    def _save_state(self, path: Path) -> None:
        data = {
            "version": STATE_FILE_VERSION,
            "state": self._state.value,
            "outcome": self._outcome.value,
            "message": self._message,
            "time_s": self._time_s,
            "axes": {
                str(a): {
                    "position": float(self._quantised()[i]),
                    "homed": bool(self._homed[i]),
                    "enabled": bool(self._enabled[i]),
                    "fault": self._faults[i],
                }
                for i, a in enumerate(self.axis_ids)
            },
        }
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # Write next to the target and rename: a crash never leaves half a file.
            fd, tmp = tempfile.mkstemp(prefix=path.name, suffix=".tmp", dir=path.parent)
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    json.dump(data, f, indent=1)
                    f.flush()
                    os.fsync(f.fileno())
                os.replace(tmp, path)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
        except OSError as exc:
            raise AxisError(f"cannot save the simulator state to {path}: {exc}") from None


def kinematics_listener(kinematics: object, on_poses: Callable[[dict, AxesStatus], None]) -> StatusListener:
    """A listener that turns each status into forward kinematics for a view.

    ``kinematics`` is an :class:`app.kinematics.Kinematics` (anything with
    ``fk(positions) -> {"base_T_<frame>": 4x4}``); ``on_poses(poses, status)`` receives the
    result. Works with any backend: ``backend.subscribe(kinematics_listener(kin, view.update))``.
    Positions the model refuses (e.g. outside the URDF limits) are logged and skipped, so
    a view never shows a pose computed from doubtful data.
    """
    fk = kinematics.fk  # type: ignore[attr-defined]

    def listener(status: AxesStatus) -> None:
        try:
            poses = fk(status.positions())
        except Exception as exc:  # any model error: skip this frame, keep the axes running
            log.warning("forward kinematics skipped for this status: %s", exc)
            return
        on_poses(poses, status)

    return listener
