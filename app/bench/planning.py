"""Ruckig planning: the 4-phase puncture plan, its 1 kHz sampling, a single move."""

from __future__ import annotations

import numpy as np

from app.bench import Measurement, time_call

SUITE = "planning"


def run(quick: bool) -> list[Measurement]:
    from app.config import load_axes_config
    from app.planning import compute_move, load_puncture_config, plan_move, plan_puncture

    axes = load_axes_config()
    puncture = load_puncture_config(axes=axes)
    # A representative puncture: lateral correction on axes 1/3, depth 12 mm, 25 mm insertion.
    current = {1: 50.0, 3: 50.0, 5: 0.0, 6: 0.0}
    targets = {1: 51.5, 3: 49.2, 5: 12.0, 6: 25.0}
    repeat = 300 if quick else 5000
    plan_t = time_call(lambda: plan_puncture(current, targets, axes, puncture), repeat=repeat, warmup=50)
    plan = plan_puncture(current, targets, axes, puncture)
    sample_t = time_call(lambda: plan.sample(1000.0), repeat=30 if quick else 300, warmup=5)
    n_samples = len(plan.sample(1000.0))
    move_t = time_call(lambda: plan_move({5: 0.0, 6: 0.0}, {5: 10.0, 6: 20.0}, axes), repeat=repeat, warmup=50)
    compute_t = time_call(lambda: compute_move({5: 0.0, 6: 0.0}, {5: 10.0, 6: 20.0}, axes), repeat=repeat, warmup=50)
    med = np.median
    return [
        Measurement(
            SUITE,
            "puncture plan, 4 phases, compute (median)",
            float(med(plan_t) * 1e6),
            "us",
            target=100.0,
            note=f"p90 {np.percentile(plan_t, 90) * 1e6:.1f} us; axes 1,3,5,6; {plan.duration_s:.2f} s of motion",
        ),
        Measurement(
            SUITE,
            "puncture plan sampled at 1 kHz (median)",
            float(med(sample_t) * 1e3),
            "ms",
            target=5.0,
            note=f"{n_samples} samples x {len(plan.axes)} axes, p90 {np.percentile(sample_t, 90) * 1e3:.2f} ms",
        ),
        Measurement(
            SUITE,
            "plan_move 5=10 6=20, compute + 250 Hz samples",
            float(med(move_t) * 1e6),
            "us",
            note=f"compute only: {med(compute_t) * 1e6:.1f} us",
        ),
    ]
