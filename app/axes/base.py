"""The small protocol every axes backend follows (simulated, CANopen CiA 402).

Long commands (home, follow) return at once; the caller polls :meth:`AxesBackend.status`
or blocks in :meth:`AxesBackend.wait`, which returns a :class:`MotionOutcome` — the
pattern of nav2's ``goToPose`` / ``isTaskComplete`` / ``getResult``. Views observe
state through :meth:`AxesBackend.subscribe`.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from app.planning.trajectory import SampledTrajectory


class BackendState(enum.Enum):
    """Overall state of an axes backend."""

    DISCONNECTED = "disconnected"
    DISABLED = "disabled"  # connected, power stage off
    IDLE = "idle"  # enabled, holding position
    HOMING = "homing"
    MOVING = "moving"
    QUICK_STOP = "quick_stop"  # stopped by quick stop / E-stop; needs reset
    FAULT = "fault"  # a drive fault or supervision trip; needs reset


class MotionOutcome(enum.Enum):
    """Result of the last long command (home or follow)."""

    NONE = "none"  # no command issued yet
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    STOPPED = "stopped"  # quick stop / E-stop before completion
    FAULTED = "faulted"
    TIMED_OUT = "timed_out"


@dataclass(frozen=True, slots=True)
class AxisState:
    """Snapshot of one axis, in its unit (mm or deg)."""

    axis: int
    position: float
    velocity: float = 0.0
    following_error: float = 0.0
    enabled: bool = False
    homed: bool = False
    fault: str | None = None


@dataclass(frozen=True, slots=True)
class AxesStatus:
    """Snapshot of the whole backend, safe to hand to a view or print as JSON."""

    backend: str
    state: BackendState
    outcome: MotionOutcome
    axes: Mapping[int, AxisState] = field(default_factory=dict)
    time_s: float = 0.0
    message: str = ""  # human-readable cause of the last stop or fault

    def positions(self) -> dict[int, float]:
        """Actual position of every axis."""
        return {a: s.position for a, s in self.axes.items()}

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "backend": self.backend,
            "state": self.state.value,
            "outcome": self.outcome.value,
            "time_s": self.time_s,
            "message": self.message,
            "axes": {
                str(a): {
                    "position": s.position,
                    "velocity": s.velocity,
                    "following_error": s.following_error,
                    "enabled": s.enabled,
                    "homed": s.homed,
                    "fault": s.fault,
                }
                for a, s in self.axes.items()
            },
        }


StatusListener = Callable[[AxesStatus], None]


@runtime_checkable
class AxesBackend(Protocol):
    """What the app needs from a set of axes, simulated or real.

    Every command validates against the axis limits before anything moves and raises
    :class:`~app.errors.AxisLimitError` otherwise. ``quick_stop`` must work from every
    state and never raise.
    """

    name: str

    def connect(self) -> None:
        """Open the link to the drives; state becomes DISABLED."""

    def close(self) -> None:
        """Stop everything and release the link; safe to call twice."""

    def enable(self, axes: Iterable[int] | None = None) -> None:
        """Power the axes (all by default); state becomes IDLE."""

    def disable(self, axes: Iterable[int] | None = None) -> None:
        """Remove power from the axes (all by default)."""

    def home(self, axes: Iterable[int] | None = None, timeout_s: float = 30.0) -> None:
        """Start homing; returns at once (outcome RUNNING)."""

    def follow(self, trajectory: SampledTrajectory) -> None:
        """Start following a sampled trajectory; returns at once (outcome RUNNING).

        The trajectory must start at the current positions and stay within limits.
        """

    def wait(self, timeout_s: float) -> MotionOutcome:
        """Block until the current command ends or ``timeout_s`` passes."""

    def status(self) -> AxesStatus:
        """Current snapshot."""

    def quick_stop(self, reason: str = "quick stop") -> None:
        """Decelerate every axis to rest now (E-stop); state becomes QUICK_STOP."""

    def reset(self) -> None:
        """Clear faults and quick stop after the operator's acknowledgement; state DISABLED."""

    def subscribe(self, listener: StatusListener) -> Callable[[], None]:
        """Call ``listener`` on every state change; returns an unsubscribe function."""

    # -- supervision (app.axes.supervision.Supervisor in every backend) -------------------
    def arm_segmentation_watchdog(self, timeout_s: float) -> None:
        """Require :meth:`feed_segmentation` at least every ``timeout_s`` s (insertion).

        A stale segmentation while armed quick-stops every axis, latches a FAULT naming
        the cause and refuses motion until :meth:`reset`. Stays armed across a reset
        until :meth:`disarm_segmentation_watchdog`.
        """

    def feed_segmentation(self) -> None:
        """A fresh segmentation arrived; call once per segmented frame. Any thread."""

    def disarm_segmentation_watchdog(self) -> None:
        """Stop requiring fresh segmentations (insertion over)."""

    def raise_if_faulted(self) -> None:
        """Raise the typed :class:`~app.errors.AxisError` (axis and cause) of the latched
        fault, quick stop or timeout of the last command, if any; return otherwise."""
