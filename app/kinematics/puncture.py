"""Closed-form puncture inverse kinematics and the pixel <-> base-frame chain.

Derivation (all in the frame ``Y`` of the yaw joint, in mm): axes 5 and 6 are prismatic
and nothing rotates after axis 4, so the needle tip is affine in them,
``tip(q5, q6) = t0 + q5 e5 + q6 d``. ``e5`` and ``d`` span the needle plane (normal
``n = e5 x d / |e5 x d|``). A target ``t`` is reachable by axes 5/6 alone iff
``n . (t - t0) = 0``; then ``[q5, q6]`` solve the 2x2 Gram system
``G [q5, q6] = [e5 . r, d . r]`` with ``r = t - t0``, i.e. ``q5 = k5 . r``,
``q6 = k6 . r`` with ``k5``, ``k6`` precomputed from ``G^-1``. An image pixel maps to
``Y`` affinely (probe calibration), and ``Y`` to the base by
``base_T_Y = [M Rot(a, q4), p0 + q1 u1 + q2 u2 + q3 u3]``. Off the needle plane, moving
axes 1 and 3 by ``dq = off (g1, g3) / (g1^2 + g3^2)``, ``g_k = (M Rot n) . u_k``, puts the
plane through the (fixed) world target. ``t0, e5, d, M, a, u_k`` are read from the
Pinocchio model at load time, so the solver follows the URDF; only plain floats and
``math`` are used per call.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from app.config import AXIS_IDS
from app.errors import KinematicsError, ModelError, UnreachableError
from app.kinematics.model import POSITION_TOLERANCE, RobotModel
from app.kinematics.probe import ProbeCalibration, load_probe_calibration

#: Required accuracy of the needle tip on every reachable target, mm (issue 2).
TIP_TOLERANCE_MM = 0.01
#: Default distance from the needle plane still solved without moving axes 1/3, mm; the
#: tip then misses the centroid by at most this much (kept below TIP_TOLERANCE_MM).
LATERAL_TOLERANCE_MM = 0.005
#: Axes of the positioning unit, and the two moved by the lateral correction.
POSITIONING_AXES = (1, 2, 3, 4)
LATERAL_AXES = (1, 3)
#: Targets this close beyond a limit (floating-point noise, mm or deg) are put on the limit.
LIMIT_SNAP = 1e-9


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


@dataclass(frozen=True, slots=True)
class PunctureSolution:
    """Motor targets that put the needle tip on a vein centroid.

    Attributes
    ----------
    centroid_px : tuple[float, float]
        The target pixel (col, row) it was solved for.
    axis5_mm, axis6_mm : float
        Targets of motor 5 (needle carriage) and motor 6 (needle), mm.
    positions : Mapping[int, float]
        The whole configuration at the solution, axis -> mm/deg (axes 1–4 as given, or
        corrected when ``corrected``; 5 and 6 as above). FK of it puts the tip on the target.
    target_base_mm : tuple[float, float, float]
        The centroid in the base frame, mm.
    depth_mm : float
        Depth of the centroid below the probe face along the beam, mm.
    lateral_offset_mm : float
        Signed distance of the centroid from the needle plane (along the plane normal
        ``yaw x``) at the given pose, mm.
    corrected : bool
        Whether axes 1 and 3 were moved to remove the lateral offset.
    tip_error_mm : float | None
        Distance between Pinocchio's FK tip and the target, mm; ``None`` until verified.
    """

    centroid_px: tuple[float, float]
    axis5_mm: float
    axis6_mm: float
    positions: Mapping[int, float]
    target_base_mm: tuple[float, float, float]
    depth_mm: float
    lateral_offset_mm: float
    corrected: bool = False
    tip_error_mm: float | None = None

    def __post_init__(self) -> None:
        t = self.target_base_mm
        fin = math.isfinite
        if not (
            fin(self.axis5_mm)
            and fin(self.axis6_mm)
            and fin(t[0])
            and fin(t[1])
            and fin(t[2])
            and fin(self.depth_mm)
            and fin(self.lateral_offset_mm)
        ):
            raise KinematicsError(f"puncture solution is not finite: {self!r}")

    @property
    def targets_mm(self) -> dict[int, float]:
        """The axes that must move and their targets: {5, 6}, plus {1, 3} when corrected."""
        out = {5: self.axis5_mm, 6: self.axis6_mm}
        if self.corrected:
            out = {1: self.positions[1], 3: self.positions[3], **out}
        return out

    @property
    def verified(self) -> bool:
        """Whether FK confirmed the tip within :data:`TIP_TOLERANCE_MM`."""
        return self.tip_error_mm is not None and self.tip_error_mm <= TIP_TOLERANCE_MM

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return {
            "centroid_px": list(self.centroid_px),
            "targets_mm": {str(a): v for a, v in self.targets_mm.items()},
            "positions": {str(a): v for a, v in self.positions.items()},
            "target_base_mm": list(self.target_base_mm),
            "depth_mm": self.depth_mm,
            "lateral_offset_mm": self.lateral_offset_mm,
            "corrected": self.corrected,
            "tip_error_mm": self.tip_error_mm,
        }


def _vec(a) -> tuple[float, float, float]:
    return float(a[0]), float(a[1]), float(a[2])


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@dataclass(frozen=True, slots=True)
class _Geometry:
    """Constants of the closed form, mm, extracted from the model (see module docstring)."""

    p0: tuple[float, float, float]  # yaw-joint origin at q1..q3 = 0, base, mm
    u: tuple[tuple[float, float, float], ...]  # base directions of axes 1, 2, 3 (per mm)
    m: tuple[tuple[float, float, float], ...]  # base_R_Y at q4 = 0, row-major
    a: tuple[float, float, float]  # yaw axis in Y
    t0: tuple[float, float, float]  # tip at q5 = q6 = 0, Y, mm
    n: tuple[float, float, float]  # needle-plane normal, Y
    k5: tuple[float, float, float]
    k6: tuple[float, float, float]
    img_o: tuple[float, float, float]  # us_image origin in Y, mm
    img_cx: tuple[float, float, float]  # us_image x per pixel column, in Y, mm/px
    img_cy: tuple[float, float, float]  # us_image y per pixel row, in Y, mm/px
    face_o: tuple[float, float, float]  # probe_face origin in Y, mm
    face_z: tuple[float, float, float]  # beam direction in Y


class Kinematics:
    """VeniBot's kinematics: FK of every frame, the probe chain and the puncture IK.

    Load once (:meth:`load`) and reuse; the object is immutable apart from the Pinocchio
    workspace used by :meth:`fk` and :meth:`verify` (not thread-safe: one per thread).

    Attributes
    ----------
    robot : RobotModel
        The model, with ``us_image`` placed by the probe calibration.
    probe : ProbeCalibration
        Pixel geometry and its pose on ``probe_face``.
    lateral_tolerance_mm : float
        Largest distance from the needle plane solved without moving axes 1/3.
    """

    def __init__(self, robot: RobotModel, probe: ProbeCalibration, lateral_tolerance_mm: float = LATERAL_TOLERANCE_MM):
        if not (math.isfinite(lateral_tolerance_mm) and 0 <= lateral_tolerance_mm < TIP_TOLERANCE_MM):
            raise KinematicsError(
                f"lateral_tolerance_mm must be in [0, {TIP_TOLERANCE_MM}) mm, got {lateral_tolerance_mm!r}"
            )
        face_T_img_m = probe.probe_face_T_us_image.copy()
        face_T_img_m[:3, 3] *= 1e-3
        self.robot = robot.with_frame_placement("us_image", "probe_face", face_T_img_m)
        self.probe = probe
        self.lateral_tolerance_mm = float(lateral_tolerance_mm)
        self._g = self._extract_geometry()
        self._limits = {a: (self.robot.axes[a].min_position, self.robot.axes[a].max_position) for a in AXIS_IDS}
        self._tip_fid = self.robot.frame_id("needle_tip")
        self._data = self.robot.create_data()
        self._precompute()
        self._self_check()

    @classmethod
    def load(
        cls,
        urdf_path: str | Path | None = None,
        axes_path: str | Path | None = None,
        probe_path: str | Path | None = None,
        lateral_tolerance_mm: float = LATERAL_TOLERANCE_MM,
    ) -> Kinematics:
        """Load the URDF, ``axes.toml`` and ``probe.toml`` (defaults: the shipped files).

        Raises
        ------
        ModelError, ConfigError
            If a file is missing, malformed or inconsistent (the message names it).
        """
        from app.config import load_axes_config

        robot = RobotModel.load(urdf_path, load_axes_config(axes_path))
        return cls(robot, load_probe_calibration(probe_path), lateral_tolerance_mm)

    # --- model constants ------------------------------------------------------------------
    def _extract_geometry(self) -> _Geometry:
        import pinocchio as pin

        r = self.robot
        model, data = r.model, r.create_data()
        path = r.urdf_path
        j = {a: r.axis_joints[a].joint_id for a in AXIS_IDS}
        for a in (1, 2, 3, 5, 6):
            if r.axes[a].kind != "prismatic":
                raise ModelError(f"the closed-form puncture IK needs axis {a} prismatic", path)
        if r.axes[4].kind != "revolute":
            raise ModelError("the closed-form puncture IK needs axis 4 revolute", path)
        ancestors = set(model.supports[j[4]])
        if not all(j[a] in ancestors for a in (1, 2, 3)):
            raise ModelError("axes 1–3 must all lie between the base and axis 4 (positioning unit)", path)
        if model.parents[j[5]] != j[4] or model.parents[j[6]] != j[5]:
            raise ModelError("axis 5 must hang on axis 4 and axis 6 on axis 5 (puncturing unit)", path)
        fids = {name: r.frame_id(name) for name in ("needle_tip", "probe_face", "us_image")}
        for name, fid in fids.items():
            if model.frames[fid].parentJoint not in (j[4], j[6]):
                raise ModelError(f"frame {name!r} must be rigid on the yaw link or the needle", path)
        if model.frames[fids["needle_tip"]].parentJoint != j[6]:
            raise ModelError("frame 'needle_tip' must ride on axis 6", path)
        if model.frames[fids["probe_face"]].parentJoint != j[4]:
            raise ModelError("frame 'probe_face' must be rigid on the yaw link (axis 4)", path)

        def q_of(**si: float) -> np.ndarray:
            q = pin.neutral(model)
            for key, value in si.items():
                q[r.axis_joints[int(key[1:])].idx_q] = value
            return q

        def placements(q: np.ndarray):
            pin.framesForwardKinematics(model, data, q)
            base_T_y = data.oMi[j[4]]
            yinv = base_T_y.inverse()
            return base_T_y, {name: yinv * data.oMf[fid] for name, fid in fids.items()}

        base_T_y0, y_T = placements(q_of())
        p0 = base_T_y0.translation * 1e3
        m = base_T_y0.rotation.copy()
        step = 0.01  # m: exact for prismatic joints, large enough to keep rounding small
        u = []
        for a in (1, 2, 3):
            bt, _ = placements(q_of(**{f"a{a}": step}))
            if not np.allclose(bt.rotation, m, atol=1e-12):
                raise ModelError(f"axis {a} rotates the yaw link; the closed form needs pure translation", path)
            u.append((bt.translation * 1e3 - p0) / (step * 1e3))
        bt, _ = placements(q_of(a4=0.5))
        rot = m.T @ bt.rotation
        axis_angle = pin.log3(rot)
        angle = float(np.linalg.norm(axis_angle))
        if not math.isclose(angle, 0.5, rel_tol=1e-9):
            raise ModelError(f"axis 4 rotates by {angle} rad for 0.5 rad; expected a plain revolute joint", path)
        a_axis = axis_angle / angle
        t0 = y_T["needle_tip"].translation * 1e3
        _, y5 = placements(q_of(a5=step))
        _, y6 = placements(q_of(a6=step))
        e5 = (y5["needle_tip"].translation * 1e3 - t0) / (step * 1e3)
        d = (y6["needle_tip"].translation * 1e3 - t0) / (step * 1e3)
        for name in ("probe_face", "us_image"):
            if not np.allclose(y6[name].homogeneous, y_T[name].homogeneous, atol=1e-12):
                raise ModelError(f"frame {name!r} moves with axis 6; it must be rigid on the yaw link", path)
        normal = np.cross(e5, d)
        if np.linalg.norm(normal) < 1e-6:
            raise ModelError("axes 5 and 6 are parallel; they cannot span the needle plane", path)
        normal /= np.linalg.norm(normal)
        img = y_T["us_image"]
        if normal @ img.rotation[:, 0] < 0:  # orient n along increasing image columns
            normal = -normal
        gram_inv = np.linalg.inv(np.array([[e5 @ e5, e5 @ d], [e5 @ d, d @ d]]))
        k5 = gram_inv[0, 0] * e5 + gram_inv[0, 1] * d
        k6 = gram_inv[1, 0] * e5 + gram_inv[1, 1] * d
        face = y_T["probe_face"]
        rot_img = img.rotation
        return _Geometry(
            p0=_vec(p0),
            u=tuple(_vec(x) for x in u),
            m=tuple(_vec(row) for row in m),
            a=_vec(a_axis),
            t0=_vec(t0),
            n=_vec(normal),
            k5=_vec(k5),
            k6=_vec(k6),
            img_o=_vec(img.translation * 1e3),
            img_cx=_vec(rot_img[:, 0] * self.probe.mm_per_px_x),
            img_cy=_vec(rot_img[:, 1] * self.probe.mm_per_px_y),
            face_o=_vec(face.translation * 1e3),
            face_z=_vec(face.rotation[:, 2]),
        )

    def _precompute(self) -> None:
        """Flatten the constants for the per-call code (locals and tuples are fastest in CPython)."""
        g = self._g
        m = np.array(g.m)
        a = np.array(g.a)
        skew = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        # M Rot(a, th) = A + cos(th) B + sin(th) C  (Rodrigues, multiplied out)
        big_a = m @ np.outer(a, a)
        self._rot_abc = (
            tuple(float(x) for x in big_a.ravel()),
            tuple(float(x) for x in (m - big_a).ravel()),
            tuple(float(x) for x in (m @ skew).ravel()),
        )
        tol = POSITION_TOLERANCE
        self._pose_bounds = tuple((lo - tol, hi + tol) for lo, hi in (self._limits[a] for a in POSITIONING_AXES))
        self._pixel_max = (float(self.probe.width_px - 1), float(self.probe.height_px - 1))

    def _self_check(self) -> None:
        """Compare the closed form with Pinocchio at a few configurations; a mismatch is a model error."""
        rng = np.random.default_rng(0)
        for _ in range(5):
            pos = {a: float(rng.uniform(*self._limits[a])) for a in AXIS_IDS}
            tip = self.robot.frame_pose(pos, "needle_tip", self._data)[:3, 3] * 1e3
            p, r = self._pose(pos[1], pos[2], pos[3], pos[4])
            q5, q6, _, _, _ = self._solve_y(self._to_y(p, r, _vec(tip)), pos[1], pos[3], r, False, str, check=False)
            if abs(q5 - pos[5]) > 1e-6 or abs(q6 - pos[6]) > 1e-6:
                raise ModelError(
                    f"closed-form IK disagrees with Pinocchio (axis 5 {q5:.6f} vs {pos[5]:.6f} mm, "
                    f"axis 6 {q6:.6f} vs {pos[6]:.6f} mm)",
                    self.robot.urdf_path,
                )

    # --- hot path helpers (plain floats) --------------------------------------------------
    def _pose(self, q1: float, q2: float, q3: float, q4_deg: float):
        """Yaw-joint frame in the base: position p (mm) and rotation r (row-major 9-tuple)."""
        g = self._g
        p0, (u1, u2, u3) = g.p0, g.u
        p = (
            p0[0] + q1 * u1[0] + q2 * u2[0] + q3 * u3[0],
            p0[1] + q1 * u1[1] + q2 * u2[1] + q3 * u3[1],
            p0[2] + q1 * u1[2] + q2 * u2[2] + q3 * u3[2],
        )
        th = math.radians(q4_deg)
        c, s = math.cos(th), math.sin(th)
        a, b, k = self._rot_abc
        r = (
            a[0] + c * b[0] + s * k[0],
            a[1] + c * b[1] + s * k[1],
            a[2] + c * b[2] + s * k[2],
            a[3] + c * b[3] + s * k[3],
            a[4] + c * b[4] + s * k[4],
            a[5] + c * b[5] + s * k[5],
            a[6] + c * b[6] + s * k[6],
            a[7] + c * b[7] + s * k[7],
            a[8] + c * b[8] + s * k[8],
        )
        return p, r

    @staticmethod
    def _to_y(p, r, point_base):
        dx, dy, dz = point_base[0] - p[0], point_base[1] - p[1], point_base[2] - p[2]
        return (
            r[0] * dx + r[3] * dy + r[6] * dz,
            r[1] * dx + r[4] * dy + r[7] * dz,
            r[2] * dx + r[5] * dy + r[8] * dz,
        )

    @staticmethod
    def _to_base(p, r, t):
        x, y, z = t
        return (
            p[0] + r[0] * x + r[1] * y + r[2] * z,
            p[1] + r[3] * x + r[4] * y + r[5] * z,
            p[2] + r[6] * x + r[7] * y + r[8] * z,
        )

    def _pixel_to_y(self, col: float, row: float):
        g = self._g
        o, cx, cy = g.img_o, g.img_cx, g.img_cy
        return (o[0] + col * cx[0] + row * cy[0], o[1] + col * cx[1] + row * cy[1], o[2] + col * cx[2] + row * cy[2])

    def _check_axis(self, axis: int, value: float, what: str) -> float:
        """``value`` if within travel (rounding noise up to LIMIT_SNAP is snapped onto the limit)."""
        lo, hi = self._limits[axis]
        if lo <= value <= hi:
            return value
        if lo - LIMIT_SNAP <= value < lo:
            return lo
        if hi < value <= hi + LIMIT_SNAP:
            return hi
        unit = self.robot.axes[axis].unit
        raise UnreachableError(
            f"axis {axis} target {value:.3f} {unit} is outside travel {lo:g}–{hi:g} {unit} (axes.toml) "
            f"for {what}; choose a target the needle can reach or reposition the robot",
            reason="axis_limit",
            axis=axis,
        )

    def _solve_y(self, t_y, q1: float, q3: float, r, correct_lateral: bool, label, check: bool = True):
        """Core: target in Y (mm), rotation r of the pose -> (q5, q6, off, q1', q3').

        ``label()`` describes the target; it is only called to build an error message.
        """
        g = self._g
        t0, n = g.t0, g.n
        rx, ry, rz = t_y[0] - t0[0], t_y[1] - t0[1], t_y[2] - t0[2]
        off = n[0] * rx + n[1] * ry + n[2] * rz
        tol = self.lateral_tolerance_mm
        if check and (off > tol or off < -tol):
            dq1, dq3, n_base = self._lateral_correction(r, off)
            if not correct_lateral:
                raise UnreachableError(
                    f"{label()} is {off:+.3f} mm off the needle plane (tolerance {tol} mm along "
                    f"n = ({n_base[0]:+.3f}, {n_base[1]:+.3f}, {n_base[2]:+.3f}) in base); axes 5/6 alone cannot "
                    f"reach it: move axis 1 by {dq1:+.3f} mm and axis 3 by {dq3:+.3f} mm "
                    f"(to {q1 + dq1:.3f} / {q3 + dq3:.3f} mm), or pass correct_lateral=True (CLI: --correct-lateral)",
                    reason="lateral_offset",
                )
            q1 = self._check_axis(1, q1 + dq1, label() + " (lateral correction)")
            q3 = self._check_axis(3, q3 + dq3, label() + " (lateral correction)")
            # the world target stays put; in Y it moves by -R^T (dq1 u1 + dq3 u3)
            u1, u3 = g.u[0], g.u[2]
            shift = self._to_y(
                (0.0, 0.0, 0.0), r, (dq1 * u1[0] + dq3 * u3[0], dq1 * u1[1] + dq3 * u3[1], dq1 * u1[2] + dq3 * u3[2])
            )
            rx, ry, rz = rx - shift[0], ry - shift[1], rz - shift[2]
        k5, k6 = g.k5, g.k6
        q5 = k5[0] * rx + k5[1] * ry + k5[2] * rz
        q6 = k6[0] * rx + k6[1] * ry + k6[2] * rz
        if check:
            lo5, hi5 = self._limits[5]
            if not lo5 <= q5 <= hi5:
                q5 = self._check_axis(5, q5, label())
            lo6, hi6 = self._limits[6]
            if not lo6 <= q6 <= hi6:
                q6 = self._check_axis(6, q6, label())
        return q5, q6, off, q1, q3

    def _lateral_correction(self, r, off: float):
        """Axis-1/3 moves (mm) that shift the needle plane by ``off`` along its normal, and the normal (base)."""
        g = self._g
        n = g.n
        n_base = (
            r[0] * n[0] + r[1] * n[1] + r[2] * n[2],
            r[3] * n[0] + r[4] * n[1] + r[5] * n[2],
            r[6] * n[0] + r[7] * n[1] + r[8] * n[2],
        )
        g1, g3 = _dot(n_base, g.u[0]), _dot(n_base, g.u[2])
        norm2 = g1 * g1 + g3 * g3
        if norm2 < 1e-9:
            raise UnreachableError(
                "the needle plane is horizontal at this pose: axes 1 and 3 cannot move it onto the target",
                reason="lateral_offset",
            )
        return off * g1 / norm2, off * g3 / norm2, n_base

    def _check_pose(self, positioning: Mapping[int, float]) -> tuple[float, float, float, float]:
        """Axes 1–4 of the current pose as floats; raises on missing, NaN or out-of-travel values."""
        if not isinstance(positioning, dict) and not isinstance(positioning, Mapping):
            # a sequence would be indexed from 0 and silently shift every axis by one
            raise KinematicsError(
                f"positioning must map axis -> position, e.g. {{1: 50, 2: 60, 3: 50, 4: 0}}; got {type(positioning).__name__}"
            )
        try:
            q1, q2, q3, q4 = (
                float(positioning[1]),
                float(positioning[2]),
                float(positioning[3]),
                float(positioning[4]),
            )
        except KeyError as exc:
            raise KinematicsError(
                f"positioning pose lacks axis {exc.args[0]}; pass axes 1–4 (mm, mm, mm, deg)"
            ) from None
        except (TypeError, ValueError):
            raise KinematicsError(
                f"positioning pose {dict(positioning)!r} holds a value that is not a number"
            ) from None
        (l1, h1), (l2, h2), (l3, h3), (l4, h4) = self._pose_bounds
        if l1 <= q1 <= h1 and l2 <= q2 <= h2 and l3 <= q3 <= h3 and l4 <= q4 <= h4:
            return q1, q2, q3, q4
        for axis, value, (lo, hi) in zip(POSITIONING_AXES, (q1, q2, q3, q4), self._pose_bounds, strict=True):
            if not math.isfinite(value):
                raise KinematicsError(
                    f"axis {axis} current position {value} is not finite; refusing to plan on doubtful data"
                )
            if not lo <= value <= hi:
                unit = self.robot.axes[axis].unit
                a_lo, a_hi = self._limits[axis]
                raise KinematicsError(
                    f"axis {axis} current position {value:.4f} {unit} is outside travel {a_lo:g}–{a_hi:g} {unit} "
                    "(axes.toml); check the drive before planning"
                )
        raise KinematicsError(f"positioning pose {(q1, q2, q3, q4)} is invalid")  # pragma: no cover

    def _depth(self, t_y) -> float:
        g = self._g
        return _dot(g.face_z, (t_y[0] - g.face_o[0], t_y[1] - g.face_o[1], t_y[2] - g.face_o[2]))

    # --- public API -----------------------------------------------------------------------
    def solve_puncture(
        self,
        centroid_px: tuple[float, float],
        positioning: Mapping[int, float],
        correct_lateral: bool = False,
        verify: bool = True,
    ) -> PunctureSolution:
        """Motor-5/6 targets that put the needle tip on the vein centroid.

        Parameters
        ----------
        centroid_px : tuple[float, float]
            Vein centroid (x = col, y = row) in pixels of the ultrasound frame.
        positioning : Mapping[int, float]
            Current pose of the positioning unit: axes 1–3 in mm, axis 4 in deg (other
            keys, e.g. 5 and 6, are ignored, so ``AxesStatus.positions()`` can be passed).
        correct_lateral : bool
            If the centroid lies off the needle plane, also move axes 1 and 3 to bring the
            plane onto it (the world target stays fixed); otherwise raise.
        verify : bool
            Check the solution with Pinocchio FK (fills ``tip_error_mm``); the closed form
            alone is what the bench times.

        Raises
        ------
        KinematicsError
            NaN/inf input, or a positioning pose outside travel (doubtful data), or the FK
            check misses the target by more than :data:`TIP_TOLERANCE_MM`.
        UnreachableError
            ``reason`` ``"outside_image"``, ``"lateral_offset"`` (the message gives the
            axis-1/3 correction) or ``"axis_limit"`` (``axis`` names the axis).
        """
        try:
            col, row = float(centroid_px[0]), float(centroid_px[1])
        except (TypeError, ValueError, IndexError, KeyError):
            raise KinematicsError(f"centroid_px must be (col, row) numbers, got {centroid_px!r}") from None
        col_max, row_max = self._pixel_max
        if not (0.0 <= col <= col_max and 0.0 <= row <= row_max):
            self.probe.check_pixel(col, row)  # raises with the cause (NaN or outside the image)
        q1, q2, q3, q4 = self._check_pose(positioning)
        t_y = self._pixel_to_y(col, row)
        p, r = self._pose(q1, q2, q3, q4)
        q5, q6, off, q1c, q3c = self._solve_y(
            t_y, q1, q3, r, correct_lateral, lambda: f"centroid (col={col:.2f}, row={row:.2f})"
        )
        sol = PunctureSolution(
            (col, row),
            q5,
            q6,
            {1: q1c, 2: q2, 3: q3c, 4: q4, 5: q5, 6: q6},
            self._to_base(p, r, t_y),
            self._depth(t_y),
            off,
            q1c != q1 or q3c != q3,
        )
        return self.verify(sol) if verify else sol

    def solve_point(
        self, target_base_mm, positioning: Mapping[int, float], correct_lateral: bool = False, verify: bool = True
    ) -> PunctureSolution:
        """Like :meth:`solve_puncture` for a point in the base frame (mm, shape (3,)).

        ``centroid_px`` of the result is the point's pixel (which may lie outside the image).
        """
        try:
            point = _vec(np.asarray(target_base_mm, dtype=float).reshape(3))
        except (TypeError, ValueError):
            raise KinematicsError(f"target_base_mm must be 3 numbers (mm), got {target_base_mm!r}") from None
        if not _finite(*point):
            raise KinematicsError(f"target {point} is not finite")
        q1, q2, q3, q4 = self._check_pose(positioning)
        p, r = self._pose(q1, q2, q3, q4)
        t_y = self._to_y(p, r, point)
        q5, q6, off, q1c, q3c = self._solve_y(t_y, q1, q3, r, correct_lateral, lambda: f"target {point} mm")
        col, row, _ = self.base_mm_to_pixel(point, positioning)
        positions = {1: q1c, 2: q2, 3: q3c, 4: q4, 5: q5, 6: q6}
        sol = PunctureSolution((col, row), q5, q6, positions, point, self._depth(t_y), off, q1c != q1 or q3c != q3)
        return self.verify(sol) if verify else sol

    def verify(self, solution: PunctureSolution) -> PunctureSolution:
        """Check a solution with Pinocchio FK; returns it with ``tip_error_mm`` filled.

        Raises
        ------
        KinematicsError
            If the FK tip misses the target by more than :data:`TIP_TOLERANCE_MM`; the robot
            must not move on such a solution.
        """
        q = self.robot.q_from_positions(solution.positions)
        tip = self.robot.frame_pose_q(q, self._tip_fid, self._data)[:3, 3] * 1e3
        err = float(np.linalg.norm(tip - np.asarray(solution.target_base_mm)))
        if not err <= TIP_TOLERANCE_MM:
            raise KinematicsError(
                f"Pinocchio FK puts the needle tip {err:.4f} mm from the target (limit {TIP_TOLERANCE_MM} mm); "
                "the model and the closed form disagree: do not move, check the URDF and probe.toml"
            )
        return replace(solution, tip_error_mm=err)

    def fk(self, positions: Mapping[int, float]) -> dict[str, np.ndarray]:
        """``base_T_<frame>`` (4x4, metres) of every link and named frame; see :meth:`RobotModel.fk`."""
        return self.robot.fk(positions, self._data)

    def needle_column_px(self, row: float = 0.0) -> float:
        """Image column where the needle plane cuts the image at ``row`` (constant for a vertical plane).

        Raises
        ------
        KinematicsError
            If the needle plane is parallel to the image columns.
        """
        g = self._g
        o = g.img_o
        ncx = _dot(g.n, g.img_cx)
        if abs(ncx) < 1e-12:
            raise KinematicsError("the needle plane does not cross the image columns")
        rel = (o[0] - g.t0[0], o[1] - g.t0[1], o[2] - g.t0[2])
        return -(_dot(g.n, rel) + row * _dot(g.n, g.img_cy)) / ncx

    def reachable_rows(self, col: float | None = None) -> tuple[float, float]:
        """Rows on column ``col`` (default: the needle column) that axes 5/6 can reach, (first, last).

        Lateral offset is ignored (as with ``correct_lateral=True`` at yaw 0).

        Raises
        ------
        UnreachableError
            If no row of the column is reachable.
        """
        g = self._g
        col = self.needle_column_px() if col is None else col
        lo, hi = 0.0, float(self.probe.height_px - 1)
        base = self._pixel_to_y(col, 0.0)
        r0 = (base[0] - g.t0[0], base[1] - g.t0[1], base[2] - g.t0[2])
        for axis, k in ((5, g.k5), (6, g.k6)):
            q_at0, slope = _dot(k, r0), _dot(k, g.img_cy)
            amin, amax = self._limits[axis]
            if abs(slope) < 1e-12:
                if not amin <= q_at0 <= amax:
                    lo, hi = 1.0, 0.0
                continue
            a, b = (amin - q_at0) / slope, (amax - q_at0) / slope
            lo, hi = max(lo, min(a, b)), min(hi, max(a, b))
        if lo > hi:
            raise UnreachableError(f"no row of column {col:.2f} is reachable by axes 5/6", reason="axis_limit")
        return lo, hi

    # --- pixel <-> frames -----------------------------------------------------------------
    def pixel_to_probe_mm(self, col: float, row: float) -> np.ndarray:
        """Pixel -> point in ``probe_face``, shape (3,), mm (see :class:`ProbeCalibration`)."""
        return self.probe.pixel_to_probe_mm(col, row)

    def pixel_to_base_mm(self, col: float, row: float, positions: Mapping[int, float]) -> np.ndarray:
        """Pixel -> point in the base frame, shape (3,), mm, at the pose ``positions`` (axes 1–4 used)."""
        if not _finite(col, row):
            raise KinematicsError(f"pixel (col={col}, row={row}) is not finite")
        p, r = self._pose(*self._check_pose(positions))
        return np.array(self._to_base(p, r, self._pixel_to_y(col, row)))

    def base_mm_to_pixel(self, point_mm, positions: Mapping[int, float]) -> tuple[float, float, float]:
        """Point in the base frame (mm, shape (3,)) -> (col, row, elevation_mm) at the pose ``positions``.

        ``elevation_mm`` is the distance from the image plane (0 for a point in it).
        """
        point = np.asarray(point_mm, dtype=float).reshape(3)
        if not np.all(np.isfinite(point)):
            raise KinematicsError(f"point {point} is not finite")
        p, r = self._pose(*self._check_pose(positions))
        t_y = np.array(self._to_y(p, r, _vec(point)))
        g = self._g
        rel = t_y - np.array(g.img_o)
        cx, cy = np.array(g.img_cx), np.array(g.img_cy)
        col = float(rel @ cx) / float(cx @ cx)
        row = float(rel @ cy) / float(cy @ cy)
        normal = np.cross(cx, cy)
        return col, row, float(rel @ normal / np.linalg.norm(normal))
