"""VeniBot kinematics: the URDF in Pinocchio, the probe calibration and the puncture IK.

Typical use::

    from app.kinematics import Kinematics

    kin = Kinematics.load()                      # URDF + axes.toml + probe.toml, once
    poses = kin.fk({1: 50, 2: 60, 3: 50, 4: 0, 5: 0, 6: 0})   # {"base_T_needle_tip": 4x4 (m), ...}
    sol = kin.solve_puncture((kin.needle_column_px(), 20.0), {1: 50, 2: 60, 3: 50, 4: 0})
    sol.targets_mm                               # {5: ..., 6: ...} in mm, FK-verified
"""

from app.kinematics.model import DEFAULT_URDF, REQUIRED_FRAMES, RobotModel, VisualMesh, VisualModel, load_robot_model
from app.kinematics.probe import ProbeCalibration, load_probe_calibration
from app.kinematics.puncture import LATERAL_TOLERANCE_MM, TIP_TOLERANCE_MM, Kinematics, PunctureSolution

__all__ = [
    "DEFAULT_URDF",
    "LATERAL_TOLERANCE_MM",
    "REQUIRED_FRAMES",
    "TIP_TOLERANCE_MM",
    "Kinematics",
    "ProbeCalibration",
    "PunctureSolution",
    "RobotModel",
    "VisualMesh",
    "VisualModel",
    "load_probe_calibration",
    "load_robot_model",
]
