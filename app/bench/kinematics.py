"""Kinematics: Pinocchio FK of every frame and the closed-form puncture IK (median and p99, µs)."""

from __future__ import annotations

import numpy as np

from app.bench import Measurement, time_call

SUITE = "kinematics"
#: Issue 2: "puncture IK <= 20 µs".
IK_TARGET_US = 20.0
#: Issue 2: "tip error <= 0.01 mm on reachable targets".
TIP_TARGET_MM = 0.01


def _stats(name: str, seconds: np.ndarray, target_us: float | None = None, note: str = "") -> list[Measurement]:
    us = seconds * 1e6
    return [
        Measurement(SUITE, f"{name} median", float(np.median(us)), "us", target_us, note=note),
        Measurement(SUITE, f"{name} p99", float(np.percentile(us, 99)), "us", None, note=f"n={len(us)}"),
    ]


def run(quick: bool) -> list[Measurement]:
    import pinocchio as pin

    from app.kinematics import Kinematics

    repeat = 2_000 if quick else 20_000
    kin = Kinematics.load()
    model = kin.robot.model
    data = kin.robot.create_data()
    rng = np.random.default_rng(0)
    pose = {1: 40.0, 2: 60.0, 3: 55.0, 4: 20.0}
    positions = {**pose, 5: 20.0, 6: 30.0}
    q = kin.robot.q_from_positions(positions)
    col = kin.needle_column_px()
    first, last = kin.reachable_rows()
    rows = rng.uniform(first, last, size=256)
    counter = iter(range(10**9))

    def ik() -> object:
        return kin.solve_puncture((col, rows[next(counter) & 255]), pose, verify=False)

    def ik_lateral() -> object:
        i = next(counter) & 255
        return kin.solve_puncture((col + 5.0 + (i & 7), rows[i]), pose, correct_lateral=True, verify=False)

    def ik_verified() -> object:
        return kin.solve_puncture((col, rows[next(counter) & 255]), pose)

    out: list[Measurement] = []
    out += _stats(
        "pinocchio framesForwardKinematics (all frames)",
        time_call(lambda: pin.framesForwardKinematics(model, data, q), repeat),
    )
    out += _stats("fk() -> base_T_<frame> dict (all frames)", time_call(lambda: kin.fk(positions), repeat))
    out += _stats("puncture IK, closed form", time_call(ik, repeat), IK_TARGET_US, note="verify=False")
    out += _stats("puncture IK, closed form + lateral correction", time_call(ik_lateral, repeat), IK_TARGET_US)
    out += _stats("puncture IK + Pinocchio FK verification", time_call(ik_verified, repeat // 4))

    # accuracy over random reachable centroids at random poses (FK of the solution vs target)
    n = 200 if quick else 1_000
    worst = 0.0
    for _ in range(n):
        p = {1: rng.uniform(8, 92), 2: rng.uniform(0, 100), 3: rng.uniform(8, 92), 4: rng.uniform(-90, 90)}
        sol = kin.solve_puncture((rng.uniform(0, 69), rng.uniform(first, last)), p, correct_lateral=True)
        tip_mm = kin.fk(sol.positions)["base_T_needle_tip"][:3, 3] * 1e3
        worst = max(worst, float(np.linalg.norm(tip_mm - np.asarray(sol.target_base_mm))))
    out.append(Measurement(SUITE, "puncture IK worst tip error (FK)", worst, "mm", TIP_TARGET_MM, note=f"n={n}"))
    return out
