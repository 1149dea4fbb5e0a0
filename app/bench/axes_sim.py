"""Simulated axes: integration steps per second on one core while following a 6-axis move."""

from __future__ import annotations

import time

from app.bench import Measurement

SUITE = "axes_sim"


def _steps_per_second(n_steps: int, use_wait: bool) -> float:
    from app.axes.sim import SimulatedAxes

    sim = SimulatedAxes()
    sim.connect()
    sim.enable()
    # A long move on every axis, so each step interpolates a trajectory and runs the
    # servo model and the supervision (the hot path), not an idle hold.
    sim.move_to({1: 100.0, 2: 100.0, 3: 100.0, 4: 90.0, 5: 50.0, 6: 60.0}, velocity_scale=0.02)
    dt = sim.servo.step_s
    t0 = time.perf_counter()
    if use_wait:
        sim.wait(n_steps * dt)
    else:
        for _ in range(n_steps):
            sim.step(dt)
    elapsed = time.perf_counter() - t0
    state = sim.status().state.value
    sim.close()
    if state != "moving":
        raise RuntimeError(f"bench move ended early ({state}); the figure would not time the follow path")
    return n_steps / elapsed


def run(quick: bool) -> list[Measurement]:
    n = 5_000 if quick else 50_000
    best_step = max(_steps_per_second(n, use_wait=False) for _ in range(3))
    best_fast = max(_steps_per_second(n, use_wait=True) for _ in range(3))
    return [
        Measurement(
            SUITE,
            "sim steps per second, step(1 ms) calls",
            best_step,
            "steps/s",
            target=10_000.0,
            lower_is_better=False,
            note=f"best of 3 runs of {n} steps, 6 axes following a move",
        ),
        Measurement(
            SUITE,
            "sim steps per second, as-fast-as-possible wait()",
            best_fast,
            "steps/s",
            target=10_000.0,
            lower_is_better=False,
            note=f"best of 3 runs of {n} steps",
        ),
    ]
