"""The puncture plan: approach, insert, dwell, retract — each one Ruckig trajectory.

The plan is computed from the current axis state and the targets of the puncture IK
(motor 5 depth, motor 6 insertion, optionally lateral axes 1/3). Every phase drives the
same set of axes (the ones that do not move in a phase hold their position), so the four
phases concatenate into one :class:`SampledTrajectory` for a follower.

Example
-------
>>> from app.config import load_axes_config
>>> from app.planning import load_puncture_config, plan_puncture
>>> axes = load_axes_config()
>>> plan = plan_puncture({5: 0.0, 6: 0.0}, {5: 12.0, 6: 25.0}, axes, load_puncture_config(axes=axes))
>>> [p.name for p in plan.phases]
['approach', 'insert', 'dwell', 'retract']
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.config import AxesConfig, load_axes_config, read_toml
from app.errors import ConfigError, PlanningError
from app.paths import resource
from app.planning.move import (
    AxisLimits,
    MotionState,
    PlannedMove,
    _check_rate,
    _default_limits,
    _state_and_target,
    axis_limits,
    kinematic_lists,
    solve,
)
from app.planning.sampling import end_exactly_at, sample_sequence
from app.planning.trajectory import SampledTrajectory

#: Depth axis (motor 5) and needle axis (motor 6).
DEPTH_AXIS = 5
NEEDLE_AXIS = 6
#: Axes the approach may also move when the IK asks for a lateral correction.
POSITIONING_AXES = (1, 2, 3, 4)


class PuncturePhase(enum.Enum):
    """The named phases of a puncture, in order."""

    APPROACH = "approach"
    INSERT = "insert"
    DWELL = "dwell"
    RETRACT = "retract"


@dataclass(frozen=True, slots=True)
class PunctureConfig:
    """Parameters of the puncture plan (``resources/puncture.toml``), validated."""

    approach_velocity_scale: float
    insertion_velocity_mm_s: float
    insertion_acceleration_mm_s2: float
    insertion_jerk_mm_s3: float
    dwell_s: float
    retract_position_mm: float
    retract_velocity_mm_s: float
    retracted_tolerance_mm: float
    path: str = ""

    def __post_init__(self) -> None:
        for key in (
            "approach_velocity_scale",
            "insertion_velocity_mm_s",
            "insertion_acceleration_mm_s2",
            "insertion_jerk_mm_s3",
            "retract_velocity_mm_s",
            "retracted_tolerance_mm",
        ):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{key} must be a positive number, got {value!r}", self.path or None)
        if self.approach_velocity_scale > 1.0:
            raise ConfigError(
                f"approach_velocity_scale must be in (0, 1], got {self.approach_velocity_scale!r}", self.path or None
            )
        if not (math.isfinite(self.dwell_s) and 0.0 <= self.dwell_s <= 60.0):
            raise ConfigError(f"dwell_s must be within 0–60 s, got {self.dwell_s!r}", self.path or None)
        if not math.isfinite(self.retract_position_mm):
            raise ConfigError(
                f"retract_position_mm must be finite, got {self.retract_position_mm!r}", self.path or None
            )

    def check_against(self, axes: AxesConfig) -> None:
        """Raise :class:`ConfigError` if a value exceeds motor 6's limits in ``axes.toml``."""
        needle = axes[NEEDLE_AXIS]
        where = self.path or None
        for key, cap_key in (
            ("insertion_velocity_mm_s", "max_velocity"),
            ("insertion_acceleration_mm_s2", "max_acceleration"),
            ("insertion_jerk_mm_s3", "max_jerk"),
            ("retract_velocity_mm_s", "max_velocity"),
        ):
            value, cap = getattr(self, key), getattr(needle, cap_key)
            if value > cap:
                raise ConfigError(
                    f"{key} = {value:g} exceeds motor {NEEDLE_AXIS}'s {cap_key} {cap:g} in {axes.path}; lower it",
                    where,
                )
        if not needle.contains(self.retract_position_mm):
            raise ConfigError(
                f"retract_position_mm = {self.retract_position_mm:g} is outside motor {NEEDLE_AXIS}'s travel "
                f"{needle.min_position:g}–{needle.max_position:g} mm ({axes.path})",
                where,
            )


_PUNCTURE_KEYS = (
    "approach_velocity_scale",
    "insertion_velocity_mm_s",
    "insertion_acceleration_mm_s2",
    "insertion_jerk_mm_s3",
    "dwell_s",
    "retract_position_mm",
    "retract_velocity_mm_s",
    "retracted_tolerance_mm",
)


def load_puncture_config(path: str | Path | None = None, axes: AxesConfig | None = None) -> PunctureConfig:
    """Load ``puncture.toml`` (default: the shipped one) and check it against ``axes``.

    Raises
    ------
    ConfigError
        Missing/malformed file, a missing, unknown or non-numeric key, a value out of
        range, or a limit above motor 6's; the message names the file and the key.
    """
    path = Path(path) if path is not None else resource("puncture.toml")
    raw = read_toml(path)
    table = raw.get("puncture")
    if not isinstance(table, dict):
        raise ConfigError("missing [puncture] table", path)
    unknown = set(table) - set(_PUNCTURE_KEYS)
    if unknown:
        raise ConfigError(f"unknown keys {sorted(unknown)} in [puncture]; expected {list(_PUNCTURE_KEYS)}", path)
    values: dict[str, float] = {}
    for key in _PUNCTURE_KEYS:
        if key not in table:
            raise ConfigError(f"[puncture] is missing key {key!r}", path)
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{key} must be a number, got {value!r}", path)
        values[key] = float(value)
    cfg = PunctureConfig(**values, path=str(path))
    cfg.check_against(axes if axes is not None else load_axes_config())
    return cfg


def puncture_targets(solution: object) -> dict[int, float]:
    """Axis targets of a puncture IK solution, or of a plain ``{axis: position}`` mapping.

    A solution object is read through ``axis_targets()`` (a mapping axis -> position in the
    axis unit), or through ``targets`` / ``targets_mm`` attributes holding such a mapping.

    Raises
    ------
    PlanningError
        If no targets can be read, or motors 5 and 6 are missing.
    """
    if isinstance(solution, Mapping):
        raw = solution
    else:
        getter = getattr(solution, "axis_targets", None)
        raw = getter() if callable(getter) else getattr(solution, "targets", getattr(solution, "targets_mm", None))
        if not isinstance(raw, Mapping):
            raise PlanningError(f"cannot read axis targets from {type(solution).__name__}; pass {{axis: position}}")
    try:
        targets = {int(a): v for a, v in raw.items()}
    except (TypeError, ValueError):
        raise PlanningError(f"puncture target axes {list(raw)} must be axis numbers") from None
    for axis in (DEPTH_AXIS, NEEDLE_AXIS):
        if axis not in targets:
            raise PlanningError(f"puncture targets lack motor {axis}; got axes {sorted(targets)}")
    extra = set(targets) - {DEPTH_AXIS, NEEDLE_AXIS, *POSITIONING_AXES}
    if extra:
        raise PlanningError(f"puncture targets name unknown axes {sorted(extra)}")
    return targets


@dataclass(frozen=True, slots=True)
class PuncturePlan:
    """The four phases of one puncture, each a Ruckig trajectory (unsampled).

    Attributes
    ----------
    phases : tuple[PlannedMove, ...]
        approach, insert, dwell, retract, in that order; all over the same ``axes``.
    axes : tuple[int, ...]
        Axes driven by the plan.
    targets : Mapping[int, float]
        Puncture targets (the state at the end of ``insert``), axis unit.
    rate_hz : float
        Control rate the phase durations are discretised for.
    """

    phases: tuple[PlannedMove, ...]
    axes: tuple[int, ...]
    targets: Mapping[int, float]
    rate_hz: float

    @property
    def duration_s(self) -> float:
        """Total duration, in s (sum of Ruckig's phase durations)."""
        return sum(p.duration_s for p in self.phases)

    def phase(self, which: PuncturePhase | str) -> PlannedMove:
        """The phase named ``which``."""
        name = which.value if isinstance(which, PuncturePhase) else str(which)
        for p in self.phases:
            if p.name == name:
                return p
        raise PlanningError(f"no phase {name!r}; phases are {[p.name for p in self.phases]}")

    def phase_start_times_s(self) -> dict[str, float]:
        """Start time of each phase from the start of the plan, in s."""
        out: dict[str, float] = {}
        t = 0.0
        for p in self.phases:
            out[p.name] = t
            t += p.duration_s
        return out

    def sample_phases(self, rate_hz: float | None = None) -> tuple[SampledTrajectory, ...]:
        """Each phase sampled on its own (each starts at t = 0)."""
        return tuple(p.sample(rate_hz) for p in self.phases)

    def sample(self, rate_hz: float | None = None) -> SampledTrajectory:
        """The whole plan as one trajectory at ``rate_hz`` (default: the planning rate).

        The samples lie on the grid ``i / rate_hz`` from the start of the plan; the last
        one is exactly the end of ``retract``, at rest. With the planning rate (or a
        multiple of it) every phase boundary is a sample, at exactly that phase's target.
        """
        rate = self.rate_hz if rate_hz is None else _check_rate(rate_hz)
        parts = [(p.trajectory, p.duration_s) for p in self.phases]
        time_s, pos, vel, acc, jerk = sample_sequence(parts, rate, len(self.axes))
        end_exactly_at(self.phases[-1].target, pos, vel, acc, jerk)
        return SampledTrajectory(
            axes=self.axes,
            time_s=time_s,
            position=pos,
            velocity=vel,
            acceleration=acc,
            jerk=jerk,
            rate_hz=rate,
            duration_s=float(time_s[-1]),
            name="puncture",
        )


_APPROACH = PuncturePhase.APPROACH.value
_INSERT = PuncturePhase.INSERT.value
_DWELL = PuncturePhase.DWELL.value
_RETRACT = PuncturePhase.RETRACT.value

_Limits = tuple[list[AxisLimits], tuple[list[float], list[float], list[float]]]
# Phase limits depend only on the (frozen) configs and the axis set; building them is a
# third of the plan's time, so they are cached. Entries keep their configs alive so an
# id() is never reused while cached.
_limits_cache: dict[tuple, tuple[AxesConfig, PunctureConfig, tuple[_Limits, _Limits, _Limits]]] = {}


def _phase_limits(
    axes_config: AxesConfig, puncture: PunctureConfig, axes: tuple[int, ...]
) -> tuple[_Limits, _Limits, _Limits]:
    """Limits of (approach and dwell, insert, retract), each with Ruckig's lists."""
    key = (id(axes_config), id(puncture), axes)
    hit = _limits_cache.get(key)
    if hit is not None and hit[0] is axes_config and hit[1] is puncture:
        return hit[2]
    scale = puncture.approach_velocity_scale
    base = [_default_limits(axes_config, a) if scale == 1.0 else axis_limits(axes_config, a, scale) for a in axes]
    n = axes.index(NEEDLE_AXIS)
    needle_cfg = axes_config[NEEDLE_AXIS]
    insert = list(base)
    insert[n] = AxisLimits(
        max_velocity=puncture.insertion_velocity_mm_s,
        max_acceleration=puncture.insertion_acceleration_mm_s2,
        max_jerk=puncture.insertion_jerk_mm_s3,
        min_position=needle_cfg.min_position,
        max_position=needle_cfg.max_position,
    )
    back = list(base)
    back[n] = AxisLimits(
        max_velocity=puncture.retract_velocity_mm_s,
        max_acceleration=needle_cfg.max_acceleration,
        max_jerk=needle_cfg.max_jerk,
        min_position=needle_cfg.min_position,
        max_position=needle_cfg.max_position,
    )
    value = tuple((lims, kinematic_lists(lims)) for lims in (base, insert, back))
    if len(_limits_cache) > 64:
        _limits_cache.clear()
    _limits_cache[key] = (axes_config, puncture, value)
    return value


def plan_puncture(
    current: Mapping[int, float | MotionState],
    solution: object,
    axes_config: AxesConfig | None = None,
    puncture: PunctureConfig | None = None,
    *,
    rate_hz: float | None = None,
) -> PuncturePlan:
    """Plan approach, insert, dwell and retract from the current state.

    Parameters
    ----------
    current : Mapping[int, float | MotionState]
        Current state of (at least) every axis the plan drives.
    solution : Mapping[int, float] or puncture IK solution
        Targets: motor 5 depth and motor 6 insertion (mm), optionally positioning axes.
    axes_config, puncture : optional
        Axis limits and puncture parameters (defaults: the shipped TOML files).
    rate_hz : float, optional
        Control rate (default: ``control_rate_hz`` of ``axes_config``).

    Raises
    ------
    PlanningError
        NaN/inf or out-of-travel inputs, the needle not retracted at the start, an
        insertion target not beyond the retract position, or a Ruckig failure.
    """
    axes_config = axes_config if axes_config is not None else load_axes_config()
    if puncture is None:
        puncture = load_puncture_config(axes=axes_config)
    rate = _check_rate(axes_config.control_rate_hz if rate_hz is None else rate_hz)
    targets = puncture_targets(solution)
    axes = tuple(sorted(targets))
    k = len(axes)
    start = [0.0] * k
    v0 = [0.0] * k
    a0 = [0.0] * k
    goal = [0.0] * k
    for i, axis in enumerate(axes):
        cfg = axes_config.axes.get(axis)
        if cfg is None:
            raise PlanningError(f"axis {axis} is not configured ({axes_config.path})")
        start[i], v0[i], a0[i], target = _state_and_target(axis, cfg.unit, current, targets)
        if not cfg.contains(target):
            raise PlanningError(
                f"axis {axis} target {target:.4g} {cfg.unit} is outside travel "
                f"{cfg.min_position:g}–{cfg.max_position:g} {cfg.unit} ({axes_config.path}); no motion planned"
            )
        tol = 1.0 / cfg.encoder_counts_per_unit
        if not cfg.contains(start[i], tol):
            raise PlanningError(
                f"axis {axis} is at {start[i]:.4g} {cfg.unit}, outside travel "
                f"{cfg.min_position:g}–{cfg.max_position:g} {cfg.unit}; jog it back before planning"
            )
        start[i] = min(max(start[i], cfg.min_position), cfg.max_position)
        goal[i] = target

    n = axes.index(NEEDLE_AXIS)
    retract = puncture.retract_position_mm
    if abs(start[n] - retract) > puncture.retracted_tolerance_mm or v0[n] != 0.0:
        raise PlanningError(
            f"motor {NEEDLE_AXIS} is at {start[n]:.4g} mm, not retracted to {retract:g} ± "
            f"{puncture.retracted_tolerance_mm:g} mm at rest; retract the needle before a puncture"
        )
    if goal[n] <= retract:
        raise PlanningError(
            f"motor {NEEDLE_AXIS} insertion target {goal[n]:.4g} mm is not beyond the retract position {retract:g} mm"
        )
    base, insert_limits, retract_limits = _phase_limits(axes_config, puncture, axes)
    zeros = [0.0] * k
    approach_goal = list(goal)
    approach_goal[n] = retract
    approach = solve(axes, start, v0, a0, approach_goal, base[0], rate, None, _APPROACH, base[1])
    insert = solve(axes, approach_goal, zeros, zeros, goal, insert_limits[0], rate, None, _INSERT, insert_limits[1])
    dwell = solve(axes, goal, zeros, zeros, goal, base[0], rate, puncture.dwell_s, _DWELL, base[1])
    retract_goal = list(goal)
    retract_goal[n] = retract
    back = solve(axes, goal, zeros, zeros, retract_goal, retract_limits[0], rate, None, _RETRACT, retract_limits[1])
    return PuncturePlan(
        phases=(approach, insert, dwell, back),
        axes=axes,
        targets=dict(zip(axes, goal, strict=True)),
        rate_hz=rate,
    )


def tip_positions(plan: PuncturePlan) -> np.ndarray:
    """Axis positions at the end of ``insert`` (needle tip on the target), shape (K,)."""
    return np.asarray(plan.phase(PuncturePhase.INSERT).target)
