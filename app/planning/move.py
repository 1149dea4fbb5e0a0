"""Time-synchronised, jerk-limited multi-axis moves planned with Ruckig.

Ruckig has no units; this module is the boundary. Every value going in and coming out is
in the axis unit of ``resources/axes.toml`` (mm for prismatic axes, deg for revolute
ones) and its time derivatives (unit/s, unit/s^2, unit/s^3), times in s. Inputs are
validated before Ruckig sees them: a NaN, an unknown axis or a target outside travel
raises :class:`~app.errors.PlanningError` naming the axis, the value and the limit, and
no trajectory is produced.

Example
-------
>>> from app.config import load_axes_config
>>> from app.planning import plan_move
>>> traj = plan_move({5: 0.0, 6: 0.0}, {5: 10.0, 6: 20.0}, load_axes_config())
>>> traj.final_position
{5: 10.0, 6: 20.0}
"""

from __future__ import annotations

import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import ruckig

from app.config import AxesConfig, load_axes_config
from app.errors import PlanningError
from app.planning.sampling import end_exactly_at, sample_ruckig
from app.planning.trajectory import SampledTrajectory

#: Rates the drives accept for cyclic synchronous position streaming, in Hz.
SUPPORTED_RATES_HZ = (250.0, 500.0, 1000.0)


@dataclass(frozen=True, slots=True)
class MotionState:
    """Kinematic state of one axis, in its unit (mm or deg) and derivatives."""

    position: float
    velocity: float = 0.0
    acceleration: float = 0.0


@dataclass(frozen=True, slots=True)
class AxisLimits:
    """Kinematic limits of one axis for one move, in its unit and derivatives.

    ``min_position``/``max_position`` are the travel the move must stay within.
    """

    max_velocity: float
    max_acceleration: float
    max_jerk: float
    min_position: float
    max_position: float

    def __post_init__(self) -> None:
        for key in ("max_velocity", "max_acceleration", "max_jerk"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise PlanningError(f"{key} must be a positive finite number, got {value!r}")
        if not (
            math.isfinite(self.min_position)
            and math.isfinite(self.max_position)
            and self.min_position < self.max_position
        ):
            raise PlanningError(f"travel {self.min_position!r}–{self.max_position!r} is not a finite interval")


def axis_limits(config: AxesConfig, axis: int, velocity_scale: float = 1.0) -> AxisLimits:
    """Limits of ``axis`` from ``axes.toml``, with the velocity scaled by ``velocity_scale`` (0, 1]."""
    if not (math.isfinite(velocity_scale) and 0.0 < velocity_scale <= 1.0):
        raise PlanningError(f"velocity_scale must be in (0, 1], got {velocity_scale!r}")
    cfg = config.axes.get(axis)
    if cfg is None:
        raise PlanningError(f"no axis {axis}; axes are {sorted(config.axes)} ({config.path})")
    return AxisLimits(
        max_velocity=cfg.max_velocity * velocity_scale,
        max_acceleration=cfg.max_acceleration,
        max_jerk=cfg.max_jerk,
        min_position=cfg.min_position,
        max_position=cfg.max_position,
    )


@dataclass(frozen=True, slots=True)
class PlannedMove:
    """One Ruckig trajectory over several axes, not yet sampled.

    Attributes
    ----------
    axes : tuple[int, ...]
        Axis numbers, in the order of Ruckig's degrees of freedom.
    start, target : tuple[float, ...]
        Start and target positions per axis (axis unit).
    limits : tuple[AxisLimits, ...]
        Limits the move was planned with, per axis.
    duration_s : float
        Ruckig's duration (a multiple of ``1 / rate_hz``: the plan is discretised on the
        control grid so every sample falls on a control period).
    rate_hz : float
        Control rate the duration was discretised for.
    trajectory : ruckig.Trajectory
        The Ruckig result; treat as read-only.
    name : str
        Phase or command name.
    """

    axes: tuple[int, ...]
    start: tuple[float, ...]
    target: tuple[float, ...]
    limits: tuple[AxisLimits, ...]
    duration_s: float
    rate_hz: float
    trajectory: ruckig.Trajectory
    name: str = "move"

    def sample(self, rate_hz: float | None = None) -> SampledTrajectory:
        """Sample at ``rate_hz`` (default: the planning rate); the last sample is the target.

        Returns
        -------
        SampledTrajectory
            ``N = ceil(duration_s * rate_hz) + 1`` samples; arrays of shape (N, K).
        """
        rate = self.rate_hz if rate_hz is None else _check_rate(rate_hz)
        time_s, pos, vel, acc, jerk = sample_ruckig(self.trajectory, self.duration_s, rate, len(self.axes))
        end_exactly_at(self.target, pos, vel, acc, jerk)
        return SampledTrajectory(
            axes=self.axes,
            time_s=time_s,
            position=pos,
            velocity=vel,
            acceleration=acc,
            jerk=jerk,
            rate_hz=rate,
            duration_s=self.duration_s,
            name=self.name,
        )


def _check_rate(rate_hz: float) -> float:
    if (
        isinstance(rate_hz, bool)
        or not isinstance(rate_hz, int | float)
        or not (math.isfinite(rate_hz) and rate_hz > 0)
    ):
        raise PlanningError(f"control rate must be a positive number of Hz, got {rate_hz!r}")
    if rate_hz > 10_000.0:
        raise PlanningError(f"control rate {rate_hz} Hz is above 10 kHz; the drives stream at 250–1000 Hz")
    return float(rate_hz)


# Ruckig instances hold scratch state during calculate(); one per thread and DoF count
# avoids both sharing them across threads and paying the constructor on every plan.
_local = threading.local()


def _ruckig(dofs: int, rate_hz: float) -> ruckig.Ruckig:
    cache = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = {}
    key = (dofs, rate_hz)
    otg = cache.get(key)
    if otg is None:
        otg = cache[key] = ruckig.Ruckig(dofs, 1.0 / rate_hz)
    return otg


def _state_and_target(
    axis: int, unit: str, current: Mapping[int, float | MotionState], targets: Mapping[int, float]
) -> tuple[float, float, float, float]:
    """Current position, velocity, acceleration and the finite target of ``axis``.

    Raises
    ------
    PlanningError
        If the axis has no current state, or its target is not a finite number.
    """
    if axis not in current:
        raise PlanningError(f"axis {axis}: no current state given; read the axes before planning")
    p, v, a = _as_state(axis, current[axis])
    try:
        target = float(targets[axis])
    except (TypeError, ValueError):
        raise PlanningError(f"axis {axis}: target {targets[axis]!r} is not a number") from None
    if not math.isfinite(target):
        raise PlanningError(f"axis {axis}: target {target!r} {unit} is not a finite number")
    return p, v, a, target


def _as_state(axis: int, value: float | MotionState) -> tuple[float, float, float]:
    if isinstance(value, MotionState):
        p, v, a = value.position, value.velocity, value.acceleration
    else:
        p, v, a = value, 0.0, 0.0
    try:
        p, v, a = float(p), float(v), float(a)
    except (TypeError, ValueError):
        raise PlanningError(f"axis {axis}: current state {value!r} is not a number") from None
    if not (math.isfinite(p) and math.isfinite(v) and math.isfinite(a)):
        raise PlanningError(
            f"axis {axis}: current state position={p!r}, velocity={v!r}, acceleration={a!r} is not finite; "
            "read the axes again before planning"
        )
    return p, v, a


def compute_move(
    current: Mapping[int, float | MotionState],
    targets: Mapping[int, float],
    config: AxesConfig | None = None,
    *,
    rate_hz: float | None = None,
    limits: Mapping[int, AxisLimits] | None = None,
    velocity_scale: float = 1.0,
    minimum_duration_s: float | None = None,
    name: str = "move",
) -> PlannedMove:
    """Plan a time-synchronised jerk-limited move of the axes in ``targets``.

    Parameters
    ----------
    current : Mapping[int, float | MotionState]
        Current state per axis (a float is a position at rest); must hold every axis of
        ``targets``. Extra axes are ignored.
    targets : Mapping[int, float]
        Target position per axis, in the axis unit; the move ends at rest there.
    config : AxesConfig, optional
        Axis limits (default: the shipped ``axes.toml``).
    rate_hz : float, optional
        Control rate the duration is discretised for (default ``config.control_rate_hz``).
    limits : Mapping[int, AxisLimits], optional
        Per-axis limits replacing the config's (e.g. a slower insertion); they must not
        exceed the config's.
    velocity_scale : float
        Scale in (0, 1] of the config's velocity limits (ignored for axes in ``limits``).
    minimum_duration_s : float, optional
        Lower bound of the duration (e.g. a dwell that holds position).
    name : str
        Name of the move, carried into the samples.

    Raises
    ------
    PlanningError
        NaN/inf input, unknown axis, a start or target outside travel, limits above the
        config's, or a Ruckig failure. Nothing is planned.
    """
    config = config if config is not None else load_axes_config()
    rate = _check_rate(config.control_rate_hz if rate_hz is None else rate_hz)
    if not targets:
        raise PlanningError("no target axes given; nothing to plan")
    try:
        targets = {int(a): v for a, v in targets.items()}
    except (TypeError, ValueError):
        raise PlanningError(f"target axes {list(targets)} must be axis numbers") from None
    axes = tuple(sorted(targets))
    k = len(axes)
    p0 = [0.0] * k
    v0 = [0.0] * k
    a0 = [0.0] * k
    pt = [0.0] * k
    lims: list[AxisLimits] = []
    for i, axis in enumerate(axes):
        cfg = config.axes.get(axis)
        if cfg is None:
            raise PlanningError(f"axis {axis} is not configured; axes are {sorted(config.axes)} ({config.path})")
        p0[i], v0[i], a0[i], target = _state_and_target(axis, cfg.unit, current, targets)
        lim = limits.get(axis) if limits is not None else None
        if lim is None:
            lim = _default_limits(config, axis) if velocity_scale == 1.0 else axis_limits(config, axis, velocity_scale)
        else:
            for key, cap in (
                ("max_velocity", cfg.max_velocity),
                ("max_acceleration", cfg.max_acceleration),
                ("max_jerk", cfg.max_jerk),
            ):
                if getattr(lim, key) > cap * (1 + 1e-12):
                    raise PlanningError(
                        f"axis {axis}: {key} {getattr(lim, key):g} exceeds the axis limit {cap:g} ({config.path})"
                    )
            if lim.min_position < cfg.min_position or lim.max_position > cfg.max_position:
                raise PlanningError(
                    f"axis {axis}: travel {lim.min_position:g}–{lim.max_position:g} {cfg.unit} exceeds the axis "
                    f"travel {cfg.min_position:g}–{cfg.max_position:g} {cfg.unit} ({config.path})"
                )
        if not lim.min_position <= target <= lim.max_position:
            raise PlanningError(
                f"axis {axis} target {target:.4g} {cfg.unit} is outside travel "
                f"{lim.min_position:g}–{lim.max_position:g} {cfg.unit} ({config.path}); choose a target within it"
            )
        # A hair of tolerance: a follower quantised to encoder counts may read a count
        # beyond a limit it legitimately sits on.
        tol = 1.0 / cfg.encoder_counts_per_unit
        if not lim.min_position - tol <= p0[i] <= lim.max_position + tol:
            raise PlanningError(
                f"axis {axis} is at {p0[i]:.4g} {cfg.unit}, outside travel {lim.min_position:g}–{lim.max_position:g} "
                f"{cfg.unit}; jog it back within travel before planning"
            )
        p0[i] = min(max(p0[i], lim.min_position), lim.max_position)
        pt[i] = target
        lims.append(lim)

    return solve(axes, p0, v0, a0, pt, lims, rate, minimum_duration_s, name)


def _default_limits(config: AxesConfig, axis: int) -> AxisLimits:
    # AxesConfig is frozen, so its limits can be built once per config object; keeping the
    # config in the entry pins its id while cached.
    entry = _limits_cache.get(id(config))
    if entry is None or entry[0] is not config:
        if len(_limits_cache) > 32:
            _limits_cache.clear()
        entry = _limits_cache[id(config)] = (config, {a: axis_limits(config, a) for a in config.axes})
    return entry[1][axis]


_limits_cache: dict[int, tuple[AxesConfig, dict[int, AxisLimits]]] = {}


def kinematic_lists(lims: list[AxisLimits] | tuple[AxisLimits, ...]) -> tuple[list[float], list[float], list[float]]:
    """Velocity, acceleration and jerk limits as Ruckig's per-DoF lists."""
    return (
        [lim.max_velocity for lim in lims],
        [lim.max_acceleration for lim in lims],
        [lim.max_jerk for lim in lims],
    )


def solve(
    axes: tuple[int, ...],
    p0: list[float],
    v0: list[float],
    a0: list[float],
    pt: list[float],
    lims: list[AxisLimits],
    rate_hz: float,
    minimum_duration_s: float | None = None,
    name: str = "move",
    kinematic_limits: tuple[list[float], list[float], list[float]] | None = None,
) -> PlannedMove:
    """Run Ruckig on inputs already validated by :func:`compute_move` (no checks repeated).

    ``kinematic_limits`` optionally gives the (velocity, acceleration, jerk) lists of
    ``lims`` precomputed, which callers planning many moves reuse.

    Raises
    ------
    PlanningError
        If Ruckig fails, or a move starting in motion would overshoot the travel.
    """
    k = len(axes)
    inp = ruckig.InputParameter(k)
    inp.current_position = p0
    inp.current_velocity = v0
    inp.current_acceleration = a0
    inp.target_position = pt
    if kinematic_limits is None:
        kinematic_limits = kinematic_lists(lims)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = kinematic_limits
    inp.duration_discretization = _DISCRETE
    if minimum_duration_s is not None:
        if not (math.isfinite(minimum_duration_s) and minimum_duration_s >= 0):
            raise PlanningError(f"minimum duration {minimum_duration_s!r} s must be a finite number >= 0")
        inp.minimum_duration = float(minimum_duration_s)
    traj = ruckig.Trajectory(k)
    try:
        result = _ruckig(k, rate_hz).calculate(inp, traj)
    except ruckig.RuckigError as exc:  # raised for invalid input despite our checks
        raise PlanningError(
            f"Ruckig rejected move {name!r} on axes {axes}: {str(exc).strip().splitlines()[0]}"
        ) from None
    if result != _WORKING and result != _FINISHED:
        raise PlanningError(f"Ruckig failed to plan move {name!r} on axes {axes}: {result}")
    duration = traj.duration
    if not (duration >= 0.0 and math.isfinite(duration)):
        raise PlanningError(f"Ruckig returned duration {duration!r} s for move {name!r}")
    if any(v0) or any(a0):
        # From rest to rest a jerk-limited profile is monotonic; with an initial velocity
        # it may overshoot, so check the position extrema against the travel.
        for i, ext in enumerate(traj.position_extrema):
            lim = lims[i]
            if ext.min < lim.min_position - 1e-9 or ext.max > lim.max_position + 1e-9:
                raise PlanningError(
                    f"axis {axes[i]}: the move from velocity {v0[i]:.4g} overshoots to "
                    f"{ext.min:.4g}–{ext.max:.4g}, outside travel {lim.min_position:g}–{lim.max_position:g}; "
                    "stop the axis first"
                )
    return PlannedMove(
        axes=axes,
        start=tuple(p0),
        target=tuple(pt),
        limits=tuple(lims),
        duration_s=duration,
        rate_hz=rate_hz,
        trajectory=traj,
        name=name,
    )


_WORKING = ruckig.Result.Working
_FINISHED = ruckig.Result.Finished
_DISCRETE = ruckig.DurationDiscretization.Discrete


def plan_move(
    current: Mapping[int, float | MotionState],
    targets: Mapping[int, float],
    config: AxesConfig | None = None,
    *,
    rate_hz: float | None = None,
    velocity_scale: float = 1.0,
    name: str = "move",
) -> SampledTrajectory:
    """Plan and sample a move (see :func:`compute_move`) at the control rate.

    Returns
    -------
    SampledTrajectory
        Samples at ``rate_hz`` (default ``control_rate_hz`` of the config); the last
        sample is exactly at the targets, at rest.

    Raises
    ------
    PlanningError
        As :func:`compute_move`.
    """
    move = compute_move(current, targets, config, rate_hz=rate_hz, velocity_scale=velocity_scale, name=name)
    return move.sample()


def check_limits(traj: SampledTrajectory, config: AxesConfig, tolerance: float = 1e-9) -> None:
    """Raise :class:`PlanningError` if any sample of ``traj`` leaves an axis's travel.

    Followers call this before streaming a trajectory they did not plan themselves.
    """
    for col, axis in enumerate(traj.axes):
        cfg = config.axes.get(axis)
        if cfg is None:
            raise PlanningError(f"trajectory {traj.name!r} drives axis {axis}, which is not configured")
        column = traj.position[:, col]
        lo, hi = float(np.min(column)), float(np.max(column))
        if lo < cfg.min_position - tolerance or hi > cfg.max_position + tolerance:
            raise PlanningError(
                f"trajectory {traj.name!r}: axis {axis} spans {lo:.4g}–{hi:.4g} {cfg.unit}, outside travel "
                f"{cfg.min_position:g}–{cfg.max_position:g} {cfg.unit}"
            )
