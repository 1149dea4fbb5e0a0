"""Vectorised sampling of Ruckig trajectories.

A Ruckig profile is piecewise constant in jerk: an optional two-step brake pre-profile,
seven jerk-constant phases and, after the end, a hold at the final state. Calling
``Trajectory.at_time`` once per sample costs a Python round trip each; reading the
breakpoints once and evaluating the cubic pieces with numpy samples a whole
trajectory in one pass (tests compare both).
"""

from __future__ import annotations

import math

import numpy as np
import ruckig


def sample_times(duration_s: float, rate_hz: float) -> np.ndarray:
    """Sample times ``i / rate_hz`` from 0, ending exactly at ``duration_s``.

    Returns
    -------
    ndarray, shape (N,), float64
        ``N = ceil(duration_s * rate_hz) + 1`` (within 1e-9 of a period, the duration is
        taken to be on the grid and its last sample is moved onto it).
    """
    periods = duration_s * rate_hz
    n = math.floor(periods + 1e-6)
    times = np.arange(n + 1, dtype=np.float64) / rate_hz
    if duration_s - times[-1] > 1e-6 / rate_hz:
        times = np.append(times, duration_s)
    else:
        times[-1] = duration_s
    return times


def _segments(profile: ruckig.Profile) -> tuple[np.ndarray, ...] | None:
    """Start time, p, v, a, j of every jerk-constant piece of one DoF, then the final hold.

    Returns ``None`` for a profile this sampler does not model (a post-profile for a
    target acceleration outside limits), so the caller falls back to ``at_time``.
    """
    accel = profile.accel
    if accel.duration > 0.0:
        return None
    t: list[float] = []
    p: list[float] = []
    v: list[float] = []
    a: list[float] = []
    j: list[float] = []
    brake = profile.brake
    if brake.duration > 0.0:
        bt = brake.t
        for i in range(2):
            if bt[i] > 0.0:
                t.append(bt[i])
                p.append(brake.p[i])
                v.append(brake.v[i])
                a.append(brake.a[i])
                j.append(brake.j[i])
    t.extend(profile.t)
    pp, vv, aa = profile.p, profile.v, profile.a
    p.extend(pp[:7])
    v.extend(vv[:7])
    a.extend(aa[:7])
    j.extend(profile.j)
    # Hold at the end state (Ruckig's "keep constant acceleration", which is zero here
    # because every move ends at rest).
    t.append(math.inf)
    p.append(pp[7])
    v.append(vv[7])
    a.append(aa[7])
    j.append(0.0)
    durations = np.asarray(t)
    starts = np.concatenate(([0.0], np.cumsum(durations[:-1])))
    return starts, np.asarray(p), np.asarray(v), np.asarray(a), np.asarray(j)


def sample_ruckig(
    trajectory: ruckig.Trajectory, duration_s: float, rate_hz: float, dofs: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample a Ruckig trajectory at ``rate_hz``.

    Returns
    -------
    time_s : ndarray, shape (N,)
    position, velocity, acceleration, jerk : ndarray, shape (N, dofs)
        In the units the trajectory was planned in.
    """
    times = sample_times(duration_s, rate_hz)
    n = times.shape[0]
    pos = np.empty((n, dofs))
    vel = np.empty((n, dofs))
    acc = np.empty((n, dofs))
    jerk = np.empty((n, dofs))
    sections = trajectory.profiles
    if len(sections) != 1:
        # Waypoint trajectories (several sections) are not planned by this app.
        raise ValueError(f"expected a single-section trajectory, got {len(sections)} sections")
    for dof, profile in enumerate(sections[0]):
        seg = _segments(profile)
        if seg is None:
            for i, t in enumerate(times):
                pi, vi, ai = trajectory.at_time(float(t))
                pos[i, dof], vel[i, dof], acc[i, dof] = pi[dof], vi[dof], ai[dof]
            jerk[:, dof] = np.gradient(acc[:, dof], times) if n > 1 else 0.0
            continue
        starts, p0, v0, a0, j0 = seg
        idx = np.searchsorted(starts, times, side="right") - 1
        dt = times - starts[idx]
        jj = j0[idx]
        aa = a0[idx]
        vv = v0[idx]
        pos[:, dof] = p0[idx] + dt * (vv + dt * (aa * 0.5 + dt * jj * (1.0 / 6.0)))
        vel[:, dof] = vv + dt * (aa + dt * jj * 0.5)
        acc[:, dof] = aa + dt * jj
        jerk[:, dof] = jj
    return times, pos, vel, acc, jerk
