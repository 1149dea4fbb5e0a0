"""Ruckig planning: the 4-phase puncture plan, its 1 kHz sampling, a single move."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from app.bench import Measurement, time_call

SUITE = "planning"

#: Batches per figure; the reported value is the median of the best batch, so that other
#: processes on a shared machine inflate it as little as possible (notes give the rest).
BATCHES = 5


def _best_batch(fn: Callable[[], object], repeat: int, warmup: int) -> tuple[float, float, float]:
    """(median of the best batch, median of all calls, p90 of all calls), in seconds."""
    batches = [time_call(fn, repeat=repeat, warmup=warmup) for _ in range(BATCHES)]
    every = np.concatenate(batches)
    return (
        float(min(np.median(b) for b in batches)),
        float(np.median(every)),
        float(np.percentile(every, 90)),
    )


def run(quick: bool) -> list[Measurement]:
    from app.config import load_axes_config
    from app.planning import compute_move, load_puncture_config, plan_move, plan_puncture

    axes = load_axes_config()
    puncture = load_puncture_config(axes=axes)
    # A representative puncture: lateral correction on axes 1/3, depth 12 mm, 25 mm insertion.
    current = {1: 50.0, 3: 50.0, 5: 0.0, 6: 0.0}
    targets = {1: 51.5, 3: 49.2, 5: 12.0, 6: 25.0}
    repeat = 100 if quick else 1000
    plan_best, plan_med, plan_p90 = _best_batch(lambda: plan_puncture(current, targets, axes, puncture), repeat, 50)
    plan = plan_puncture(current, targets, axes, puncture)
    s_best, s_med, s_p90 = _best_batch(lambda: plan.sample(1000.0), 10 if quick else 60, 3)
    whole = plan.sample(1000.0)
    m_best, m_med, _ = _best_batch(lambda: plan_move({5: 0.0, 6: 0.0}, {5: 10.0, 6: 20.0}, axes), repeat, 50)
    c_best, _, _ = _best_batch(lambda: compute_move({5: 0.0, 6: 0.0}, {5: 10.0, 6: 20.0}, axes), repeat, 50)
    batches = f"median of the best of {BATCHES} batches"
    return [
        Measurement(
            SUITE,
            "puncture plan, 4 phases, compute",
            plan_best * 1e6,
            "us",
            target=100.0,
            note=f"{batches}; all calls: median {plan_med * 1e6:.1f}, p90 {plan_p90 * 1e6:.1f} us; "
            f"axes 1,3,5,6; {plan.duration_s:.2f} s of motion",
        ),
        Measurement(
            SUITE,
            "puncture plan sampled at 1 kHz",
            s_best * 1e3,
            "ms",
            target=5.0,
            note=f"{batches}; all calls: median {s_med * 1e3:.2f}, p90 {s_p90 * 1e3:.2f} ms; "
            f"{len(whole)} samples x {len(plan.axes)} axes",
        ),
        Measurement(
            SUITE,
            "plan_move 5=10 6=20, compute + 250 Hz samples",
            m_best * 1e6,
            "us",
            note=f"{batches}; all calls median {m_med * 1e6:.1f} us; compute only {c_best * 1e6:.1f} us",
        ),
    ]
