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
    return sample_sequence([(trajectory, duration_s)], rate_hz, dofs)


def sample_sequence(
    parts: list[tuple[ruckig.Trajectory, float]], rate_hz: float, dofs: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample Ruckig trajectories played back to back (each starting where the last ends).

    The pieces of all parts are put on one time line, so the whole sequence is evaluated
    in a single vectorised pass per axis on a uniform grid ``i / rate_hz``, ending exactly
    at the total duration.

    Returns
    -------
    time_s : ndarray, shape (N,)
    position, velocity, acceleration, jerk : ndarray, shape (N, dofs)
    """
    total = 0.0
    offsets = []
    for _, duration in parts:
        offsets.append(total)
        total += duration
    times = sample_times(total, rate_hz)
    n = times.shape[0]
    # Rows per axis (contiguous), transposed to (N, dofs) at the end: a column-wise write
    # into (N, dofs) is strided and measurably slower.
    out = np.empty((4, dofs, n))
    sections = []
    for traj, _ in parts:
        profiles = traj.profiles
        if len(profiles) != 1:
            # Waypoint trajectories (several sections) are not planned by this app.
            raise ValueError(f"expected a single-section trajectory, got {len(profiles)} sections")
        sections.append(profiles[0])
    for dof in range(dofs):
        pieces = []
        for k, section in enumerate(sections):
            seg = _segments(section[dof])
            if seg is None:
                break
            starts = seg[0] + offsets[k]
            if k + 1 < len(parts):
                # Ruckig's pieces sum to its duration up to rounding; clamp them so the
                # time line stays sorted and the next part takes over at its start.
                np.minimum(starts, offsets[k + 1], out=starts)
            pieces.append((starts, *seg[1:]))
        else:
            starts, p0, v0, a0, j0 = (np.concatenate(c) for c in zip(*pieces, strict=True))
            # Sample i lies in the last piece whose start is <= t_i (at a shared start the
            # later piece, i.e. the next part, wins). The grid is sorted, so counting the
            # samples of each piece is cheaper than searching for every sample.
            first = np.searchsorted(times, starts, side="left")
            idx = np.repeat(np.arange(starts.shape[0]), np.diff(np.append(first, n)))
            dt = times - starts[idx]
            jj = j0[idx]
            aa = a0[idx]
            vv = v0[idx]
            out[0, dof] = p0[idx] + dt * (vv + dt * (aa * 0.5 + dt * jj * (1.0 / 6.0)))
            out[1, dof] = vv + dt * (aa + dt * jj * 0.5)
            out[2, dof] = aa + dt * jj
            out[3, dof] = jj
            continue
        _sample_with_at_time(parts, offsets, times, dof, out)
    # (N, dofs) views of the per-axis rows (Fortran order): a transposing copy would cost
    # more than the whole evaluation.
    return times, out[0].T, out[1].T, out[2].T, out[3].T


def _sample_with_at_time(parts, offsets, times, dof: int, out: np.ndarray) -> None:
    """Slow path for profiles :func:`_segments` does not model: ``at_time`` per sample."""
    bounds = np.asarray(offsets[1:])
    for i, t in enumerate(times):
        k = int(np.searchsorted(bounds, t, side="right"))
        traj, _ = parts[k]
        p, v, a = traj.at_time(float(t - offsets[k]))
        out[0, dof, i], out[1, dof, i], out[2, dof, i] = p[dof], v[dof], a[dof]
    out[3, dof] = np.gradient(out[2, dof], times) if times.shape[0] > 1 else 0.0


def end_exactly_at(target, pos, vel, acc, jerk) -> None:
    """Make the last sample the exact end state: at ``target``, at rest.

    Ruckig lands on the target to ~1e-14; followers and "reached" checks must compare
    against the very number the caller asked for.
    """
    pos[-1] = target
    vel[-1] = 0.0
    acc[-1] = 0.0
    jerk[-1] = 0.0
