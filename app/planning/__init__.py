"""Jerk-limited trajectories (Ruckig), in the axis units of ``axes.toml`` (mm, deg) and s."""

from app.planning.move import (
    AxisLimits,
    MotionState,
    PlannedMove,
    axis_limits,
    check_limits,
    compute_move,
    plan_move,
)
from app.planning.puncture import (
    PunctureConfig,
    PuncturePhase,
    PuncturePlan,
    load_puncture_config,
    plan_puncture,
    puncture_targets,
)
from app.planning.trajectory import SampledTrajectory, concatenate

__all__ = [
    "AxisLimits",
    "MotionState",
    "PlannedMove",
    "PunctureConfig",
    "PuncturePhase",
    "PuncturePlan",
    "SampledTrajectory",
    "axis_limits",
    "check_limits",
    "compute_move",
    "concatenate",
    "load_puncture_config",
    "plan_move",
    "plan_puncture",
    "puncture_targets",
]
