"""Safety supervision shared by every axes backend (simulated and CiA 402).

A :class:`Supervisor` watches what the backend reports — setpoints before they leave,
actual positions, heartbeats, EMCY messages, statusword fault bits — and a watchdog the
app feeds with every fresh segmentation during insertion. The first violation *trips*
it: the trip is latched, every trip listener is called at once in the reporting thread
(the backend's listener sends quick stop to every axis), and :meth:`Supervisor.allow_setpoints`
stays false until :meth:`Supervisor.reset` (the operator's acknowledgement).

Time-based checks (heartbeat timeout, stale segmentation) run in :meth:`Supervisor.poll`,
which the backend calls every control period, so a trip is at most one period late.
"""

from __future__ import annotations

import enum
import math
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

from app.errors import AxisConnectionError, AxisError, AxisFaultError, AxisLimitError
from app.observe import Listeners


class TripCause(enum.Enum):
    """Why supervision stopped the axes."""

    FOLLOWING_ERROR = "following_error"
    HEARTBEAT_LOST = "heartbeat_lost"
    EMCY = "emcy"
    DRIVE_FAULT = "drive_fault"  # statusword fault bit
    SETPOINT_LIMIT = "setpoint_limit"
    STALE_SEGMENTATION = "stale_segmentation"
    BUS_ERROR = "bus_error"  # send failed, adapter gone
    FEEDBACK_LOST = "feedback_lost"  # no fresh position/status from a drive
    NMT_STATE = "nmt_state"  # drive rebooted or left OPERATIONAL
    E_STOP = "e_stop"  # operator / app quick stop
    COMMAND_FAILED = "command_failed"  # enable / home / move failed (timeout, refused)


@dataclass(frozen=True, slots=True)
class Trip:
    """A latched supervision trip.

    Attributes
    ----------
    cause : TripCause
    axis : int | None
        The axis concerned, ``None`` for the whole system (stale segmentation, E-stop).
    message : str
        What happened, the value and the limit.
    time_s : float
        ``time.monotonic()`` of the trip.
    """

    cause: TripCause
    axis: int | None
    message: str
    time_s: float

    def error(self) -> AxisError:
        """The typed error a caller should see for this trip."""
        text = f"{self.message} [supervision: {self.cause.value}; axes quick-stopped, run reset]"
        if self.cause in (TripCause.HEARTBEAT_LOST, TripCause.BUS_ERROR, TripCause.FEEDBACK_LOST):
            return AxisConnectionError(text, self.axis)
        if self.cause is TripCause.SETPOINT_LIMIT:
            return AxisLimitError(text, self.axis)
        return AxisFaultError(text, self.axis)


TripListener = Callable[[Trip], None]


class Supervisor:
    """Latching safety supervisor for a set of axes.

    Parameters
    ----------
    limits : Mapping[int, tuple[float, float]]
        Allowed setpoint range per axis (min, max), in the axis unit.
    following_error_limit : Mapping[int, float]
        Largest allowed |commanded - actual| per axis, in the axis unit.
    heartbeat_timeout_s : float | None
        Largest allowed silence of a monitored axis; ``None`` disables the check.
    clock : callable
        Monotonic clock in s (injectable for tests).
    poll_period_s : float | None
        How often :meth:`poll` is called. A gap between two polls longer than twice this is
        taken for a stall of this process and excused from heartbeat silence
        (:meth:`excuse_host_stall`); ``None`` excuses nothing.
    """

    def __init__(
        self,
        limits: Mapping[int, tuple[float, float]],
        following_error_limit: Mapping[int, float],
        heartbeat_timeout_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        poll_period_s: float | None = None,
    ) -> None:
        for axis, (lo, hi) in limits.items():
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"axis {axis}: limits must be finite with min < max, got {lo}, {hi}")
        for axis, limit in following_error_limit.items():
            if not (math.isfinite(limit) and limit > 0):
                raise ValueError(f"axis {axis}: following error limit must be > 0, got {limit}")
        if heartbeat_timeout_s is not None and not heartbeat_timeout_s > 0:
            raise ValueError(f"heartbeat_timeout_s must be > 0, got {heartbeat_timeout_s}")
        if poll_period_s is not None and not poll_period_s > 0:
            raise ValueError(f"poll_period_s must be > 0, got {poll_period_s}")
        self._poll_period_s = poll_period_s
        self._last_poll_s: float | None = None
        self._limits = dict(limits)
        self._following = dict(following_error_limit)
        self._heartbeat_timeout_s = heartbeat_timeout_s
        self._clock = clock
        self._lock = threading.Lock()
        self._trip: Trip | None = None
        self._listeners: Listeners[Trip] = Listeners("trip")
        self._last_heartbeat: dict[int, float] = {}
        self._segmentation_timeout_s: float | None = None
        self._last_segmentation_s = 0.0

    # -- listeners ---------------------------------------------------------------
    def add_trip_listener(self, listener: TripListener) -> Callable[[], None]:
        """Call ``listener(trip)`` on the first trip after each reset; returns a remover."""
        return self._listeners.add(listener)

    # -- state -------------------------------------------------------------------
    @property
    def tripped(self) -> Trip | None:
        """The latched trip, or ``None``."""
        return self._trip

    def allow_setpoints(self) -> bool:
        """Whether setpoints may be sent (no trip latched)."""
        return self._trip is None

    def raise_if_tripped(self) -> None:
        """Raise the typed error of the latched trip, if any."""
        trip = self._trip
        if trip is not None:
            raise trip.error()

    def reset(self) -> None:
        """Clear the trip (operator acknowledgement); heartbeat clocks restart now."""
        with self._lock:
            self._trip = None
            now = self._clock()
            for axis in self._last_heartbeat:
                self._last_heartbeat[axis] = now
            if self._segmentation_timeout_s is not None:
                self._last_segmentation_s = now

    def trip(self, cause: TripCause, axis: int | None, message: str) -> Trip:
        """Latch a trip (the first one wins) and notify the listeners once.

        Returns the latched trip (which may be an earlier one).
        """
        with self._lock:
            if self._trip is not None:
                return self._trip
            trip = Trip(cause=cause, axis=axis, message=message, time_s=self._clock())
            self._trip = trip
        # Outside the lock: listeners send quick stop and may call back into us; a failing
        # one is logged and does not silence the others.
        self._listeners.notify(trip)
        return trip

    # -- event checks --------------------------------------------------------------
    def check_setpoint(self, axis: int, position: float) -> None:
        """Trip and raise :class:`AxisLimitError` if ``position`` is outside the limits.

        Call before every setpoint leaves the app.
        """
        lo, hi = self._limits[axis]
        if not lo <= position <= hi:  # NaN fails too
            trip = self.trip(
                TripCause.SETPOINT_LIMIT,
                axis,
                f"axis {axis} setpoint {position:.4f} is outside the limits {lo:g}–{hi:g}",
            )
            raise trip.error()

    def check_following_error(self, axis: int, commanded: float, actual: float) -> bool:
        """Trip if |commanded - actual| exceeds the axis limit; returns whether it is ok."""
        limit = self._following.get(axis)
        if limit is None:
            return True
        error = abs(commanded - actual)
        if not error <= limit:
            self.trip(
                TripCause.FOLLOWING_ERROR,
                axis,
                f"axis {axis} following error {error:.3f} exceeds the limit {limit:g} "
                f"(commanded {commanded:.3f}, actual {actual:.3f})",
            )
            return False
        return True

    def emcy(self, axis: int, code: int, description: str = "") -> None:
        """An emergency message arrived (code 0x0000, "error reset", is not a fault)."""
        if code == 0:
            return
        text = f" ({description})" if description else ""
        self.trip(TripCause.EMCY, axis, f"axis {axis} drive sent EMCY 0x{code:04X}{text}")

    def drive_fault(self, axis: int, detail: str) -> None:
        """The drive's statusword shows a fault (or fault reaction)."""
        self.trip(TripCause.DRIVE_FAULT, axis, f"axis {axis} drive fault: {detail}")

    def bus_error(self, axis: int | None, detail: str) -> None:
        """Sending or receiving on the bus failed."""
        self.trip(TripCause.BUS_ERROR, axis, f"CAN bus error: {detail}")

    # -- heartbeat -----------------------------------------------------------------
    def monitor_heartbeats(self, axes: Iterable[int]) -> None:
        """Start expecting heartbeats from ``axes`` (their clocks start now)."""
        now = self._clock()
        with self._lock:
            self._last_heartbeat = {axis: now for axis in axes}

    def stop_heartbeat_monitoring(self) -> None:
        with self._lock:
            self._last_heartbeat = {}

    def heartbeat(self, axis: int, now_s: float | None = None) -> None:
        """A heartbeat from ``axis`` arrived."""
        if axis in self._last_heartbeat:
            self._last_heartbeat[axis] = self._clock() if now_s is None else now_s

    def excuse_host_stall(self, stalled_s: float) -> None:
        """This process could not run for ``stalled_s``: silence meanwhile is no evidence.

        A GC pause or a starved scheduler stops the thread that reads the bus as well as the
        one that polls; heartbeats then wait unread in the bus queue. Each heartbeat clock is
        moved forward by the stall (never past now), so a lost drive is found at most
        ``stalled_s`` later. The segmentation watchdog is not excused. :meth:`poll` calls
        this itself when ``poll_period_s`` is set.
        """
        if not stalled_s > 0:
            return
        now = self._clock()
        with self._lock:
            for axis, last in self._last_heartbeat.items():
                self._last_heartbeat[axis] = min(now, last + stalled_s)

    # -- segmentation watchdog -----------------------------------------------------
    def arm_segmentation_watchdog(self, timeout_s: float) -> None:
        """Require :meth:`feed_segmentation` at least every ``timeout_s`` (insertion)."""
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"segmentation watchdog timeout must be > 0 s, got {timeout_s}")
        with self._lock:
            self._segmentation_timeout_s = timeout_s
            self._last_segmentation_s = self._clock()

    def feed_segmentation(self) -> None:
        """A fresh segmentation arrived."""
        self._last_segmentation_s = self._clock()

    def disarm_segmentation_watchdog(self) -> None:
        with self._lock:
            self._segmentation_timeout_s = None

    @property
    def segmentation_watchdog_timeout_s(self) -> float | None:
        """Timeout of the armed segmentation watchdog in s; ``None`` while disarmed."""
        return self._segmentation_timeout_s

    # -- periodic ------------------------------------------------------------------
    def poll(self, now_s: float | None = None) -> Trip | None:
        """Run the time-based checks; call once per control period. Returns the trip."""
        now = self._clock() if now_s is None else now_s
        period, last = self._poll_period_s, self._last_poll_s
        self._last_poll_s = now
        if period is not None and last is not None and now - last > 2.0 * period:
            self.excuse_host_stall(now - last - period)
        if self._trip is not None:
            return self._trip
        timeout = self._heartbeat_timeout_s
        if timeout is not None:
            for axis, last in list(self._last_heartbeat.items()):
                silent = now - last
                if silent > timeout:
                    return self.trip(
                        TripCause.HEARTBEAT_LOST,
                        axis,
                        f"axis {axis} heartbeat lost: silent for {silent * 1e3:.0f} ms, limit {timeout * 1e3:.0f} ms; "
                        "check the cable, termination and drive power",
                    )
        seg_timeout = self._segmentation_timeout_s
        if seg_timeout is not None:
            age = now - self._last_segmentation_s
            if age > seg_timeout:
                return self.trip(
                    TripCause.STALE_SEGMENTATION,
                    None,
                    f"segmentation is stale during insertion: last result {age * 1e3:.0f} ms ago, "
                    f"limit {seg_timeout * 1e3:.0f} ms",
                )
        return None
