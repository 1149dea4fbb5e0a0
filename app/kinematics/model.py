"""The VeniBot kinematic model: the URDF loaded once into Pinocchio, checked against ``axes.toml``.

Like Pinocchio's model/data split, :class:`RobotModel` is the fixed description; the
per-call workspace is a ``pin.Data`` (:meth:`RobotModel.create_data`). Positions are
given per axis in the axis unit (mm or deg, as in ``axes.toml``); Pinocchio works in SI,
so transforms come back with translations in metres (the unit of the URDF and meshes).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.config import AXIS_IDS, AxesConfig, load_axes_config
from app.errors import KinematicsError, ModelError
from app.paths import ROBOT_MODEL

#: The shipped URDF.
DEFAULT_URDF = ROBOT_MODEL / "venibot.urdf"
#: Frames every VeniBot URDF must define (links), besides the links of the chain.
REQUIRED_FRAMES = ("base_link", "yaw_link", "needle_tip", "probe_face", "us_image", "nir_camera")
#: Relative tolerance when comparing URDF limits with axes.toml.
LIMIT_RTOL = 1e-9
#: Tolerance on measured positions outside travel, in the axis unit (mm or deg): encoders
#: may read a hair beyond a limit at rest; anything further is doubtful data.
POSITION_TOLERANCE = 1e-3


class _CapturedStderr:
    """Capture what C++ code writes on file descriptor 2 (urdfdom reports parse errors there)."""

    def __enter__(self):
        import os
        import sys
        import tempfile

        self.text = ""
        self._file = tempfile.TemporaryFile(mode="w+b")
        try:
            sys.stderr.flush()
            self._saved = os.dup(2)
            os.dup2(self._file.fileno(), 2)
        except (OSError, ValueError):  # no real fd 2 (embedded interpreters): do not capture
            self._saved = None
        return self

    def __exit__(self, *exc_info):
        import os

        if self._saved is not None:
            os.dup2(self._saved, 2)
            os.close(self._saved)
        self._file.seek(0)
        self.text = self._file.read().decode("utf-8", "replace")
        self._file.close()
        return False


def _import_pinocchio():
    try:
        import pinocchio as pin
    except ImportError as exc:  # pragma: no cover - the package is a hard dependency
        raise ModelError(f"Pinocchio is not installed ({exc}); run `pip install pin`") from None
    return pin


@dataclass(frozen=True, slots=True)
class AxisJoint:
    """Where one axis lives in the Pinocchio model."""

    axis: int
    joint: str
    joint_id: int
    idx_q: int


@dataclass(frozen=True, slots=True)
class RobotModel:
    """The loaded robot description.

    Attributes
    ----------
    model : pinocchio.Model
        Kinematic tree (SI units). Do not modify.
    urdf_path : str
        File it was loaded from.
    axes : AxesConfig
        Limits it was checked against.
    axis_joints : Mapping[int, AxisJoint]
        Axis number -> joint id and configuration index.
    frame_ids : Mapping[str, int]
        Link (BODY frame) name -> Pinocchio frame id, for every link of the URDF.
    """

    model: object
    urdf_path: str
    axes: AxesConfig
    axis_joints: Mapping[int, AxisJoint]
    frame_ids: Mapping[str, int]
    _data: object = field(repr=False, compare=False)

    # --- loading ------------------------------------------------------------------------
    @classmethod
    def load(cls, urdf_path: str | Path | None = None, axes: AxesConfig | None = None) -> RobotModel:
        """Load and check a VeniBot URDF (default: ``robot_model/venibot.urdf``).

        Raises
        ------
        ModelError
            If the file is missing or malformed, a joint of ``axes.toml`` or a required
            frame is missing, a joint has the wrong type, or a limit disagrees with
            ``axes.toml``; the message names the file.
        ConfigError
            If ``axes.toml`` itself is invalid.
        """
        pin = _import_pinocchio()
        path = Path(urdf_path) if urdf_path is not None else DEFAULT_URDF
        axes = axes if axes is not None else load_axes_config()
        if not path.is_file():
            raise ModelError("URDF file not found", path)
        try:
            text = path.read_text(encoding="utf-8")
            root = ET.fromstring(text)
        except (OSError, UnicodeDecodeError) as exc:
            raise ModelError(f"cannot read URDF: {exc}", path) from None
        except ET.ParseError as exc:
            raise ModelError(f"malformed URDF (XML): {exc}", path) from None
        if root.tag != "robot":
            raise ModelError(f"not a URDF: root element is <{root.tag}>, expected <robot>", path)
        with _CapturedStderr() as parser_log:
            try:
                model = pin.buildModelFromXML(text)
                error = None
            except (RuntimeError, ValueError, IndexError) as exc:
                model, error = None, str(exc).strip()
        if model is None:
            # urdfdom prints the real cause (link, joint, value) on stderr; put it in the message
            details = "; ".join(
                line.strip().removeprefix("Error:").strip()
                for line in parser_log.text.splitlines()
                if line.strip() and not line.strip().startswith("at line")
            )
            raise ModelError(f"Pinocchio cannot build the model: {details or error}", path)

        axis_joints: dict[int, AxisJoint] = {}
        for axis in AXIS_IDS:
            cfg = axes[axis]
            if not model.existJointName(cfg.joint):
                raise ModelError(f"axis {axis}: joint {cfg.joint!r} (axes.toml) is missing from the URDF", path)
            jid = model.getJointId(cfg.joint)
            joint = model.joints[jid]
            if joint.nq != 1 or joint.nv != 1:
                raise ModelError(f"axis {axis}: joint {cfg.joint!r} has {joint.nq} DoF, expected 1", path)
            short = joint.shortname()
            is_prismatic = short.startswith("JointModelP")
            is_revolute = short.startswith("JointModelR") and "Unbounded" not in short
            if (cfg.kind == "prismatic" and not is_prismatic) or (cfg.kind == "revolute" and not is_revolute):
                raise ModelError(f"axis {axis}: joint {cfg.joint!r} is {short}, axes.toml says {cfg.kind}", path)
            axis_joints[axis] = AxisJoint(axis, cfg.joint, jid, joint.idx_q)
            iq = joint.idx_q
            checks = {
                "lower limit": (float(model.lowerPositionLimit[iq]), cfg.to_si(cfg.min_position)),
                "upper limit": (float(model.upperPositionLimit[iq]), cfg.to_si(cfg.max_position)),
                "velocity": (float(model.velocityLimit[iq]), cfg.to_si(cfg.max_velocity)),
                "effort": (float(model.effortLimit[iq]), cfg.max_effort),
            }
            for what, (got, want) in checks.items():
                if not math.isclose(got, want, rel_tol=LIMIT_RTOL, abs_tol=1e-12):
                    raise ModelError(
                        f"axis {axis} ({cfg.joint}): URDF {what} {got:g} disagrees with axes.toml ({want:g} in SI); "
                        "regenerate the URDF with `python robot_model/generate.py`",
                        path,
                    )
        if model.nq != len(AXIS_IDS):
            raise ModelError(f"the URDF has {model.nq} configuration variables, expected {len(AXIS_IDS)}", path)

        frame_ids = {f.name: i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY}
        missing = [f for f in REQUIRED_FRAMES if f not in frame_ids]
        if missing:
            raise ModelError(f"missing frame(s) {missing}; VeniBot needs links {list(REQUIRED_FRAMES)}", path)
        return cls(model, str(path), axes, axis_joints, frame_ids, model.createData())

    def with_frame_placement(self, frame: str, parent_frame: str, parent_T_frame_m: np.ndarray) -> RobotModel:
        """A copy whose ``frame`` sits at ``parent_T_frame_m`` (4x4, metres) on ``parent_frame``.

        Both frames must hang on the same joint (rigidly attached links). Used to apply
        the probe calibration to ``us_image``.
        """
        pin = _import_pinocchio()
        model = self.model.copy()
        fid, pid = self.frame_id(frame), self.frame_id(parent_frame)
        if model.frames[fid].parentJoint != model.frames[pid].parentJoint:
            raise ModelError(f"frames {frame!r} and {parent_frame!r} are not on the same body", self.urdf_path)
        placement = model.frames[pid].placement * pin.SE3(np.asarray(parent_T_frame_m, dtype=float))
        model.frames[fid].placement = placement
        # Pinocchio also keeps the fixed joint that created the link as a frame; move it too
        # so both names agree.
        prev = model.frames[fid].parentFrame
        if 0 <= prev < len(model.frames) and model.frames[prev].type == pin.FrameType.FIXED_JOINT:
            model.frames[prev].placement = placement
        return RobotModel(model, self.urdf_path, self.axes, self.axis_joints, self.frame_ids, model.createData())

    # --- configuration --------------------------------------------------------------------
    def create_data(self):
        """A fresh Pinocchio workspace (one per thread)."""
        return self.model.createData()

    def frame_id(self, frame: str) -> int:
        """Pinocchio id of link ``frame``; raises :class:`KinematicsError` for an unknown name."""
        try:
            return self.frame_ids[frame]
        except KeyError:
            raise KinematicsError(f"unknown frame {frame!r}; frames are {sorted(self.frame_ids)}") from None

    def home_positions(self) -> dict[int, float]:
        """Home position of every axis (axes.toml), mm or deg."""
        return {a: self.axes[a].home_position for a in AXIS_IDS}

    def q_from_positions(self, positions: Mapping[int, float], check_limits: bool = True) -> np.ndarray:
        """Axis positions (mm/deg, every axis 1–6) -> Pinocchio configuration (SI), shape (6,).

        Raises
        ------
        KinematicsError
            If an axis is missing or unknown, a value is NaN/inf, or (``check_limits``) a
            position lies outside travel.
        """
        if not isinstance(positions, Mapping):
            raise KinematicsError(
                f"positions must map axis -> position (mm/deg), e.g. {{1: 0, ..., 6: 0}}; got {type(positions).__name__}"
            )
        unknown = set(positions) - set(AXIS_IDS)
        if unknown:
            raise KinematicsError(f"unknown axes {sorted(unknown)}; axes are {list(AXIS_IDS)}")
        q = np.empty(self.model.nq)
        for axis in AXIS_IDS:
            if axis not in positions:
                raise KinematicsError(f"axis {axis} position is missing; pass every axis 1–6")
            value = float(positions[axis])
            cfg = self.axes[axis]
            if not math.isfinite(value):
                raise KinematicsError(f"axis {axis} position {value} is not finite")
            if check_limits and not cfg.contains(value, POSITION_TOLERANCE):
                raise KinematicsError(
                    f"axis {axis} position {value:.4f} {cfg.unit} is outside travel "
                    f"{cfg.min_position:g}–{cfg.max_position:g} {cfg.unit} (axes.toml)"
                )
            q[self.axis_joints[axis].idx_q] = cfg.to_si(value)
        return q

    def positions_from_q(self, q: np.ndarray) -> dict[int, float]:
        """Pinocchio configuration (SI, shape (6,)) -> axis positions in mm/deg."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.model.nq,):
            raise KinematicsError(f"configuration has shape {q.shape}, expected ({self.model.nq},)")
        return {a: self.axes[a].from_si(float(q[j.idx_q])) for a, j in self.axis_joints.items()}

    # --- forward kinematics ---------------------------------------------------------------
    def fk(self, positions: Mapping[int, float], data=None) -> dict[str, np.ndarray]:
        """Pose of every link in the base frame.

        Parameters
        ----------
        positions : Mapping[int, float]
            Axis -> position (mm or deg), every axis 1–6.
        data : pinocchio.Data, optional
            Workspace to use (default: the model's own, not thread-safe).

        Returns
        -------
        dict[str, ndarray]
            ``"base_T_<link>"`` -> homogeneous transform, shape (4, 4), translation in metres.
        """
        pin = _import_pinocchio()
        data = self._data if data is None else data
        pin.framesForwardKinematics(self.model, data, self.q_from_positions(positions))
        return {f"base_T_{name}": data.oMf[fid].homogeneous.copy() for name, fid in self.frame_ids.items()}

    def frame_pose(self, positions: Mapping[int, float], frame: str, data=None) -> np.ndarray:
        """``base_T_<frame>``, shape (4, 4), translation in metres."""
        pin = _import_pinocchio()
        data = self._data if data is None else data
        fid = self.frame_id(frame)
        q = self.q_from_positions(positions)
        pin.forwardKinematics(self.model, data, q)
        return pin.updateFramePlacement(self.model, data, fid).homogeneous.copy()

    def frame_pose_q(self, q: np.ndarray, frame_id: int, data=None) -> np.ndarray:
        """Like :meth:`frame_pose` from a raw configuration (SI) and frame id, no checks (hot path)."""
        pin = _import_pinocchio()
        data = self._data if data is None else data
        pin.forwardKinematics(self.model, data, q)
        return pin.updateFramePlacement(self.model, data, frame_id).homogeneous

    # --- geometry -------------------------------------------------------------------------
    def build_geometry(self, kind: str = "visual"):
        """Load the mesh geometry (``"visual"`` or ``"collision"``) as a ``pin.GeometryModel``.

        Mesh URIs ``package://robot_model/...`` resolve against the repository root.

        Raises
        ------
        ModelError
            If a mesh cannot be found or parsed.
        """
        pin = _import_pinocchio()
        types = {"visual": pin.GeometryType.VISUAL, "collision": pin.GeometryType.COLLISION}
        if kind not in types:
            raise KinematicsError(f"geometry kind must be 'visual' or 'collision', got {kind!r}")
        package_dir = str(Path(self.urdf_path).resolve().parent.parent)
        try:
            return pin.buildGeomFromUrdf(self.model, self.urdf_path, types[kind], package_dirs=[package_dir])
        except (RuntimeError, ValueError, OSError) as exc:
            raise ModelError(f"cannot load {kind} geometry: {str(exc).strip()}", self.urdf_path) from None


def load_robot_model(urdf_path: str | Path | None = None, axes_path: str | Path | None = None) -> RobotModel:
    """Convenience: :meth:`RobotModel.load` with an ``axes.toml`` path."""
    return RobotModel.load(urdf_path, load_axes_config(axes_path))


@dataclass(frozen=True, slots=True)
class VisualMesh:
    """One mesh of the robot's visual geometry, for a view.

    Attributes
    ----------
    name : str
        Unique name (Pinocchio's geometry name, e.g. ``"needle_slider_1"``).
    link : str
        Link it belongs to.
    mesh_path : str
        Absolute path of the STL file (metres).
    rgba : tuple[float, float, float, float]
        URDF material colour, 0–1.
    """

    name: str
    link: str
    mesh_path: str
    rgba: tuple[float, float, float, float]


class VisualModel:
    """The robot's meshes and their poses: what a 3-D view needs to draw the robot.

    A view loads each :class:`VisualMesh` once and, on every state change, sets each
    actor's matrix from :meth:`poses` (the mesh data itself never changes).

    Raises
    ------
    ModelError
        If the meshes cannot be loaded.
    """

    def __init__(self, robot: RobotModel):
        self.robot = robot
        self.geometry = robot.build_geometry("visual")
        self._gdata = _import_pinocchio().GeometryData(self.geometry)
        self._data = robot.create_data()
        names = {fid: name for name, fid in robot.frame_ids.items()}
        self.meshes = tuple(
            VisualMesh(
                g.name,
                names.get(g.parentFrame, robot.model.frames[g.parentFrame].name),
                g.meshPath,
                tuple(float(c) for c in g.meshColor),
            )
            for g in self.geometry.geometryObjects
        )

    def poses(self, positions: Mapping[int, float]) -> dict[str, np.ndarray]:
        """Mesh name -> ``base_T_mesh`` (4x4, metres) at the axis positions (mm/deg, every axis)."""
        pin = _import_pinocchio()
        q = self.robot.q_from_positions(positions)
        pin.forwardKinematics(self.robot.model, self._data, q)
        pin.updateGeometryPlacements(self.robot.model, self._data, self.geometry, self._gdata)
        return {m.name: self._gdata.oMg[i].homogeneous.copy() for i, m in enumerate(self.meshes)}
