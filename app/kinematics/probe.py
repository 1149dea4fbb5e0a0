"""Ultrasound probe calibration: image pixels <-> millimetres in ``us_image`` and ``probe_face``.

The calibration is a value (:class:`ProbeCalibration`) loaded from ``resources/probe.toml``.
It knows nothing about the robot; :class:`app.kinematics.Kinematics` chains it with the
forward kinematics to reach the base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.config import read_toml
from app.errors import ConfigError, KinematicsError
from app.paths import resource


def rpy_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """URDF roll-pitch-yaw to a rotation matrix ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``, shape (3, 3)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@dataclass(frozen=True, slots=True)
class ProbeCalibration:
    """Geometry of the B-mode image and its pose on the probe.

    Attributes
    ----------
    width_px, height_px : int
        Frame size (columns, rows), e.g. 70 x 70.
    width_mm, height_mm : float
        Extent covered by the frame laterally and axially, edge to edge, in mm
        (14.4 and 24.0 for the ST-1C transducer).
    translation_mm : tuple[float, float, float]
        Origin of ``us_image`` (centre of pixel (0, 0)) in ``probe_face``, in mm.
    rpy_deg : tuple[float, float, float]
        Orientation of ``us_image`` in ``probe_face`` as URDF roll-pitch-yaw, in degrees.
    path : str
        File it was loaded from ("" when built in code).
    """

    width_px: int
    height_px: int
    width_mm: float
    height_mm: float
    translation_mm: tuple[float, float, float]
    rpy_deg: tuple[float, float, float]
    path: str = ""

    def __post_init__(self) -> None:
        for key in ("width_px", "height_px"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 2:
                raise ValueError(f"{key} must be an integer >= 2, got {value!r}")
        for key in ("width_mm", "height_mm"):
            value = getattr(self, key)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (math.isfinite(value) and value > 0)
            ):
                raise ValueError(f"{key} must be a positive number of mm, got {value!r}")
        for key in ("translation_mm", "rpy_deg"):
            value = getattr(self, key)
            if len(value) != 3 or not all(
                not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v) for v in value
            ):
                raise ValueError(f"{key} must be 3 finite numbers, got {value!r}")

    @classmethod
    def centred(cls, width_px: int = 70, height_px: int = 70, width_mm: float = 14.4, height_mm: float = 24.0):
        """The default placement: image top edge on the face, centred laterally.

        ``us_image`` x is the face's x (lateral), y is the face's z (beam), so the rotation is
        +90 deg about x; the origin is the centre of pixel (0, 0).
        """
        sx, sy = width_mm / width_px, height_mm / height_px
        return cls(
            width_px=width_px,
            height_px=height_px,
            width_mm=float(width_mm),
            height_mm=float(height_mm),
            translation_mm=(-width_mm / 2 + sx / 2, 0.0, sy / 2),
            rpy_deg=(90.0, 0.0, 0.0),
        )

    @property
    def mm_per_px_x(self) -> float:
        """Lateral pixel pitch (along columns), mm/px."""
        return self.width_mm / self.width_px

    @property
    def mm_per_px_y(self) -> float:
        """Axial pixel pitch (along rows, depth), mm/px."""
        return self.height_mm / self.height_px

    @property
    def probe_face_T_us_image(self) -> np.ndarray:
        """Pose of ``us_image`` in ``probe_face``, shape (4, 4), translation in mm."""
        out = np.eye(4)
        out[:3, :3] = rpy_to_matrix(*(math.radians(a) for a in self.rpy_deg))
        out[:3, 3] = self.translation_mm
        return out

    def contains(self, col: float, row: float) -> bool:
        """Whether (col, row) lies within the pixel centres ``[0, width-1] x [0, height-1]`` (NaN never does)."""
        return 0.0 <= col <= self.width_px - 1 and 0.0 <= row <= self.height_px - 1

    def check_pixel(self, col: float, row: float) -> None:
        """Raise unless (col, row) is a finite pixel inside the image.

        Raises
        ------
        KinematicsError
            If col or row is NaN/inf.
        UnreachableError
            ``reason="outside_image"`` if the pixel lies outside the frame.
        """
        from app.errors import UnreachableError

        if not (math.isfinite(col) and math.isfinite(row)):
            raise KinematicsError(f"pixel (col={col}, row={row}) is not finite; pass a real centroid")
        if not self.contains(col, row):
            raise UnreachableError(
                f"pixel (col={col:.3f}, row={row:.3f}) is outside the {self.width_px} x {self.height_px} image "
                f"(col 0–{self.width_px - 1}, row 0–{self.height_px - 1}); pick a target inside the frame",
                reason="outside_image",
            )

    def pixel_to_image_mm(self, col: float, row: float) -> tuple[float, float]:
        """Pixel (col, row) -> (x_mm, y_mm) in ``us_image`` (y = depth below the first row centre)."""
        return col * self.mm_per_px_x, row * self.mm_per_px_y

    def image_mm_to_pixel(self, x_mm: float, y_mm: float) -> tuple[float, float]:
        """(x_mm, y_mm) in ``us_image`` -> pixel (col, row)."""
        return x_mm / self.mm_per_px_x, y_mm / self.mm_per_px_y

    def pixel_to_probe_mm(self, col: float, row: float) -> np.ndarray:
        """Pixel (col, row) -> point in ``probe_face``, shape (3,), mm. Does not check the image bounds."""
        x_mm, y_mm = self.pixel_to_image_mm(col, row)
        t = self.probe_face_T_us_image
        return t[:3, :3] @ np.array([x_mm, y_mm, 0.0]) + t[:3, 3]

    def probe_mm_to_pixel(self, point_mm: np.ndarray) -> tuple[float, float, float]:
        """Point in ``probe_face`` (mm, shape (3,)) -> (col, row, elevation_mm).

        ``elevation_mm`` is the distance from the image plane along ``us_image`` z; a point
        in the plane gives 0.
        """
        t = self.probe_face_T_us_image
        local = t[:3, :3].T @ (np.asarray(point_mm, dtype=float) - t[:3, 3])
        col, row = self.image_mm_to_pixel(float(local[0]), float(local[1]))
        return col, row, float(local[2])


def load_probe_calibration(path: str | Path | None = None) -> ProbeCalibration:
    """Load ``probe.toml`` (default: the shipped ``resources/probe.toml``).

    Raises
    ------
    ConfigError
        If the file is missing or malformed or a value is invalid; the message names the file and key.
    """
    path = Path(path) if path is not None else resource("probe.toml")
    raw = read_toml(path)
    image = raw.get("image")
    if not isinstance(image, dict):
        raise ConfigError("missing [image] table (width_px, height_px, width_mm, height_mm)", path)
    keys = ("width_px", "height_px", "width_mm", "height_mm")
    missing = [k for k in keys if k not in image]
    if missing:
        raise ConfigError(f"[image] is missing {missing}", path)
    unknown = set(image) - set(keys)
    if unknown:
        raise ConfigError(f"[image] has unknown keys {sorted(unknown)}", path)
    try:
        cal = ProbeCalibration.centred(**{k: image[k] for k in keys})
    except (ValueError, TypeError, ZeroDivisionError) as exc:
        raise ConfigError(f"[image]: {exc}", path) from None
    pose = raw.get("probe_face_T_us_image")
    if pose is None:
        translation, rpy = cal.translation_mm, cal.rpy_deg
    else:
        if not isinstance(pose, dict) or set(pose) != {"translation_mm", "rpy_deg"}:
            raise ConfigError("[probe_face_T_us_image] must hold exactly translation_mm and rpy_deg", path)
        translation, rpy = pose["translation_mm"], pose["rpy_deg"]
        if not isinstance(translation, list) or not isinstance(rpy, list):
            raise ConfigError("[probe_face_T_us_image] translation_mm and rpy_deg must be arrays of 3 numbers", path)
    try:
        return ProbeCalibration(
            width_px=cal.width_px,
            height_px=cal.height_px,
            width_mm=cal.width_mm,
            height_mm=cal.height_mm,
            translation_mm=tuple(float(v) if not isinstance(v, bool) else v for v in translation),
            rpy_deg=tuple(float(v) if not isinstance(v, bool) else v for v in rpy),
            path=str(path),
        )
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"[probe_face_T_us_image]: {exc}", path) from None
