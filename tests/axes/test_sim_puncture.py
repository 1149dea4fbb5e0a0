"""The simulated axes follow a puncture plan; Pinocchio FK of what they reach puts the tip on the vein."""

from __future__ import annotations

import numpy as np
import pytest

from app.axes.base import MotionOutcome
from app.axes.sim import SimulatedAxes, kinematics_listener
from app.config import load_axes_config
from app.planning import PuncturePhase, load_puncture_config, plan_puncture

AXES = load_axes_config()


@pytest.fixture(scope="module")
def kin():
    from app.kinematics import Kinematics

    return Kinematics.load()


def test_sim_follows_each_phase_and_the_needle_tip_reaches_the_centroid(kin):
    pose = {1: 47.0, 2: 60.0, 3: 52.0, 4: 10.0}
    sim = SimulatedAxes(AXES, initial_positions=pose)
    sim.connect()
    sim.enable()
    tips = []
    sim.subscribe(kinematics_listener(kin, lambda poses, status: tips.append(poses["base_T_needle_tip"][:3, 3] * 1e3)))
    first, last = kin.reachable_rows()
    centroid = (30.0, 0.5 * (first + last))  # off the needle plane: axes 1/3 correct it
    sol = kin.solve_puncture(centroid, sim.status().positions(), correct_lateral=True)
    assert sol.corrected
    plan = plan_puncture(sim.status().positions(), sol, AXES, load_puncture_config(axes=AXES))
    reached_tip = None
    for phase, traj in zip(plan.phases, plan.sample_phases(), strict=True):
        sim.follow(traj)
        assert sim.wait(traj.duration_s + 5.0) is MotionOutcome.SUCCEEDED, sim.status().message
        if phase.name == PuncturePhase.INSERT.value:
            reached_tip = kin.fk(sim.status().positions())["base_T_needle_tip"][:3, 3] * 1e3
    err = float(np.linalg.norm(reached_tip - np.asarray(sol.target_base_mm)))
    assert err <= 0.01, err
    # the listener streamed poses the whole time, and the needle ended retracted
    assert len(tips) > 50
    assert sim.status().axes[6].position == pytest.approx(0.0, abs=0.002)
    sim.close()
