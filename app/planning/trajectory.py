"""Sampled multi-axis trajectories: what the planner produces and backends follow."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.errors import PlanningError


@dataclass(frozen=True, slots=True)
class SampledTrajectory:
    """A time-synchronised trajectory sampled at a fixed rate.

    Attributes
    ----------
    axes : tuple[int, ...]
        Axis numbers, one per column (K axes).
    time_s : ndarray, shape (N,), float64
        Sample times from the start of the trajectory, ``time_s[i] = i / rate_hz``
        (the last sample is the end state, at ``duration_s``).
    position, velocity, acceleration, jerk : ndarray, shape (N, K), float64
        Per-axis samples in the axis unit (mm or deg) and its time derivatives.
    rate_hz : float
        Sampling rate.
    duration_s : float
        Duration reported by the planner (Ruckig), in s.
    name : str
        Phase or command name, e.g. ``"insert"``.
    """

    axes: tuple[int, ...]
    time_s: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    rate_hz: float
    duration_s: float
    name: str = ""

    def __post_init__(self) -> None:
        n = self.time_s.shape[0]
        k = len(self.axes)
        if self.time_s.ndim != 1 or n == 0:
            raise PlanningError(f"trajectory {self.name!r}: time_s must be a non-empty 1-D array")
        for field in ("position", "velocity", "acceleration", "jerk"):
            arr = getattr(self, field)
            if arr.shape != (n, k):
                raise PlanningError(f"trajectory {self.name!r}: {field} has shape {arr.shape}, expected {(n, k)}")
            if not np.all(np.isfinite(arr)):
                raise PlanningError(f"trajectory {self.name!r}: {field} contains NaN or inf")

    @property
    def final_position(self) -> dict[int, float]:
        """Target reached at the end, per axis."""
        return {a: float(p) for a, p in zip(self.axes, self.position[-1], strict=True)}

    @property
    def initial_position(self) -> dict[int, float]:
        """Start position, per axis."""
        return {a: float(p) for a, p in zip(self.axes, self.position[0], strict=True)}

    def __len__(self) -> int:
        return int(self.time_s.shape[0])


def concatenate(parts: tuple[SampledTrajectory, ...] | list[SampledTrajectory], name: str = "") -> SampledTrajectory:
    """Join trajectories end to start into one (e.g. the phases of a puncture).

    Each part must start where the previous one ends (same axes, same rate); the
    duplicate joining sample is dropped and times are offset by the previous durations.

    Raises
    ------
    PlanningError
        If ``parts`` is empty, or the axes, rates or joining positions disagree.
    """
    if not parts:
        raise PlanningError("nothing to concatenate")
    first = parts[0]
    times = [first.time_s]
    cols = {f: [getattr(first, f)] for f in ("position", "velocity", "acceleration", "jerk")}
    offset = first.duration_s
    for prev, part in zip(parts[:-1], parts[1:], strict=True):
        if part.axes != first.axes or part.rate_hz != first.rate_hz:
            raise PlanningError(
                f"cannot join {part.name!r} (axes {part.axes}, {part.rate_hz} Hz) to {first.name!r} "
                f"(axes {first.axes}, {first.rate_hz} Hz)"
            )
        gap = np.max(np.abs(part.position[0] - prev.position[-1])) if len(part) else 0.0
        if gap > 1e-9:
            raise PlanningError(f"{part.name!r} starts {gap:.3g} away from the end of {prev.name!r}")
        times.append(part.time_s[1:] + offset)
        for f, chunks in cols.items():
            chunks.append(getattr(part, f)[1:])
        offset += part.duration_s
    return SampledTrajectory(
        axes=first.axes,
        time_s=np.concatenate(times),
        position=np.concatenate(cols["position"]),
        velocity=np.concatenate(cols["velocity"]),
        acceleration=np.concatenate(cols["acceleration"]),
        jerk=np.concatenate(cols["jerk"]),
        rate_hz=first.rate_hz,
        duration_s=offset,
        name=name,
    )
