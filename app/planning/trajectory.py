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
