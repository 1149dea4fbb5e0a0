"""Per-drive CANopen configuration (``resources/canopen.toml``).

Only what is specific to the drives lives here (node id, scaling, direction, homing,
timing, an optional narrower software travel). Travel, velocity, acceleration and jerk
limits come from ``resources/axes.toml`` — the file the URDF and the planner read — so
the real axes can never be configured looser than the twin; a key that would duplicate
them is rejected.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.config import AxesConfig, AxisConfig, load_axes_config, read_toml
from app.errors import ConfigError
from app.paths import resource


class MotionMode(enum.Enum):
    """How trajectories reach the drives."""

    #: Cyclic synchronous position (mode 8): every Ruckig sample is streamed on SYNC.
    CSP = "csp"
    #: Profile position (mode 1): the drive's own profile generator moves to the end
    #: point; the fallback for drives without cyclic modes or without PDOs.
    PP = "pp"


class PdoUse(enum.Enum):
    """Whether process data go over PDOs or SDOs."""

    #: Map the PDOs; fall back to SDO when the drive refuses the mapping.
    AUTO = "auto"
    #: Map the PDOs; a drive that refuses is an error.
    REQUIRED = "required"
    #: Never map; poll and command over SDO (slow: profile position only).
    OFF = "off"


@dataclass(frozen=True, slots=True)
class DriveConfig:
    """One drive: identity, scaling and homing, with the limits it inherits.

    Positions are in the axis unit (mm or deg); ``*_per_unit`` factors convert to the
    drive's units (position: increments per unit; velocity: drive velocity units per
    unit/s; acceleration: drive acceleration units per unit/s^2).
    """

    axis: int
    node_id: int
    counts_per_unit: float
    direction: int
    velocity_per_unit_s: float
    acceleration_per_unit_s2: float
    homing_method: int
    home_offset: float
    homing_speed: float
    homing_acceleration: float
    following_error_limit: float
    min_position: float
    max_position: float
    limits: AxisConfig

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise ValueError(f"axis {self.axis}: node_id must be 1–127, got {self.node_id}")
        if self.direction not in (1, -1):
            raise ValueError(f"axis {self.axis}: direction must be 1 or -1, got {self.direction}")
        if not -128 <= self.homing_method <= 127:
            raise ValueError(f"axis {self.axis}: homing_method must fit 0x6098 (int8), got {self.homing_method}")
        for key in (
            "counts_per_unit",
            "velocity_per_unit_s",
            "acceleration_per_unit_s2",
            "homing_speed",
            "homing_acceleration",
            "following_error_limit",
        ):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"axis {self.axis}: {key} must be a positive number, got {value!r}")
        for key in ("home_offset", "min_position", "max_position"):
            if not math.isfinite(getattr(self, key)):
                raise ValueError(f"axis {self.axis}: {key} must be finite, got {getattr(self, key)!r}")
        lim = self.limits
        if not lim.min_position <= self.min_position < self.max_position <= lim.max_position:
            raise ValueError(
                f"axis {self.axis}: software limits {self.min_position}–{self.max_position} {lim.unit} must lie "
                f"within the travel {lim.min_position}–{lim.max_position} {lim.unit} of axes.toml"
            )
        if self.homing_speed > lim.max_velocity:
            raise ValueError(
                f"axis {self.axis}: homing_speed {self.homing_speed} exceeds max_velocity {lim.max_velocity} (axes.toml)"
            )
        if self.homing_acceleration > lim.max_acceleration:
            raise ValueError(
                f"axis {self.axis}: homing_acceleration {self.homing_acceleration} exceeds max_acceleration "
                f"{lim.max_acceleration} (axes.toml)"
            )

    @property
    def unit(self) -> str:
        return self.limits.unit

    def to_counts(self, position: float) -> int:
        """Axis unit -> drive position increments (int32), honouring direction."""
        return int(round(self.direction * position * self.counts_per_unit))

    def from_counts(self, counts: int) -> float:
        """Drive position increments -> axis unit."""
        return self.direction * counts / self.counts_per_unit

    def velocity_units(self, velocity: float) -> int:
        """|unit/s| -> drive velocity units (uint32)."""
        return max(1, int(round(abs(velocity) * self.velocity_per_unit_s)))

    def acceleration_units(self, acceleration: float) -> int:
        """|unit/s^2| -> drive acceleration units (uint32)."""
        return max(1, int(round(abs(acceleration) * self.acceleration_per_unit_s2)))

    def contains(self, position: float, tolerance: float = 0.0) -> bool:
        """Whether ``position`` lies within the (possibly narrowed) software travel."""
        return self.min_position - tolerance <= position <= self.max_position + tolerance


@dataclass(frozen=True, slots=True)
class CanopenConfig:
    """All drives and the bus timing, as loaded from ``canopen.toml`` + ``axes.toml``."""

    drives: Mapping[int, DriveConfig]
    control_rate_hz: float
    mode: MotionMode = MotionMode.CSP
    pdo: PdoUse = PdoUse.AUTO
    heartbeat_period_ms: int = 50
    heartbeat_timeout_ms: int = 150
    feedback_timeout_ms: int = 100
    sdo_timeout_s: float = 0.3
    state_timeout_s: float = 0.5
    mode_timeout_s: float = 0.5
    homing_order: tuple[int, ...] = ()
    target_tolerance: float = 0.01
    path: str = ""
    axes_path: str = ""

    def __post_init__(self) -> None:
        if not 1 <= self.heartbeat_period_ms <= 65535:
            raise ValueError(f"heartbeat_period_ms must be 1–65535, got {self.heartbeat_period_ms}")
        if self.heartbeat_timeout_ms <= self.heartbeat_period_ms:
            raise ValueError(
                f"heartbeat_timeout_ms {self.heartbeat_timeout_ms} must exceed heartbeat_period_ms "
                f"{self.heartbeat_period_ms} (use 2–3 periods)"
            )
        if not self.feedback_timeout_ms > 0:
            raise ValueError(f"feedback_timeout_ms must be > 0, got {self.feedback_timeout_ms}")
        for key in ("sdo_timeout_s", "state_timeout_s", "mode_timeout_s", "target_tolerance"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{key} must be a positive number, got {value!r}")
        if sorted(self.homing_order) != sorted(self.drives):
            raise ValueError(f"homing_order {list(self.homing_order)} must list each axis {sorted(self.drives)} once")
        ids = [d.node_id for d in self.drives.values()]
        if len(set(ids)) != len(ids):
            raise ValueError(f"node ids must be unique, got {ids}")

    @property
    def period_s(self) -> float:
        """Control (SYNC) period in s."""
        return 1.0 / self.control_rate_hz

    def __getitem__(self, axis: int) -> DriveConfig:
        try:
            return self.drives[axis]
        except KeyError:
            raise ConfigError(f"no drive for axis {axis}; drives are {sorted(self.drives)}", self.path) from None


_TOP_KEYS = {
    "mode",
    "pdo",
    "heartbeat_period_ms",
    "heartbeat_timeout_ms",
    "feedback_timeout_ms",
    "sdo_timeout_s",
    "state_timeout_s",
    "mode_timeout_s",
    "homing_order",
    "target_tolerance",
    "drives",
}
_DRIVE_KEYS = {
    "node_id": int,
    "counts_per_unit": float,
    "direction": int,
    "velocity_per_unit_s": float,
    "acceleration_per_unit_s2": float,
    "homing_method": int,
    "home_offset": float,
    "homing_speed": float,
    "homing_acceleration": float,
    "following_error_limit": float,
    "min_position": float,
    "max_position": float,
}
#: Keys that belong in axes.toml only; repeating them here could silently disagree.
_FORBIDDEN_KEYS = {"max_velocity", "max_acceleration", "max_jerk", "max_effort", "kind", "unit", "joint"}


def _number(value: Any, typ: type, where: str, path: Path) -> Any:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{where} must be a number, got {value!r}", path)
    if typ is int:
        if not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}", path)
        return value
    return float(value)


def load_canopen_config(
    path: str | Path | None = None,
    axes: AxesConfig | None = None,
) -> CanopenConfig:
    """Load and validate ``canopen.toml`` against ``axes.toml``.

    Parameters
    ----------
    path : path-like, optional
        The CANopen config; default the shipped ``resources/canopen.toml``.
    axes : AxesConfig, optional
        Axis limits; default the shipped ``resources/axes.toml``.

    Raises
    ------
    ConfigError
        On a missing or malformed file, an unknown or duplicated key, a wrong type, a
        value out of range, software limits wider than the travel of axes.toml, or a
        limit key (velocity, acceleration, jerk) that belongs in axes.toml.
    """
    path = Path(path) if path is not None else resource("canopen.toml")
    axes = axes if axes is not None else load_axes_config()
    raw = read_toml(path)
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise ConfigError(f"unknown keys {sorted(unknown)}; allowed: {sorted(_TOP_KEYS)}", path)
    table = raw.get("drives")
    if not isinstance(table, dict) or not table:
        raise ConfigError("missing [drives.N] tables (one per axis, N = 1–6)", path)
    drives: dict[int, DriveConfig] = {}
    for key, entry in table.items():
        try:
            axis = int(key)
        except ValueError:
            raise ConfigError(f"drive key {key!r} is not an axis number", path) from None
        limits = axes[axis] if axis in axes.axes else None
        if limits is None:
            raise ConfigError(f"drive {axis} has no axis in {axes.path}; axes are {sorted(axes.axes)}", path)
        if not isinstance(entry, dict):
            raise ConfigError(f"[drives.{axis}] must be a table", path)
        forbidden = set(entry) & _FORBIDDEN_KEYS
        if forbidden:
            raise ConfigError(
                f"drive {axis}: {sorted(forbidden)} come from {axes.path} (shared with the URDF); remove them here",
                path,
            )
        unknown = set(entry) - set(_DRIVE_KEYS)
        if unknown:
            raise ConfigError(f"drive {axis}: unknown keys {sorted(unknown)}; allowed: {sorted(_DRIVE_KEYS)}", path)
        if "node_id" not in entry:
            raise ConfigError(f"drive {axis}: missing key 'node_id'", path)
        values: dict[str, Any] = {
            "counts_per_unit": limits.encoder_counts_per_unit,
            "direction": 1,
            "homing_method": 37,  # CiA 402 method 37: current position is home (no motion)
            "home_offset": limits.home_position,
            "homing_speed": 0.2 * limits.max_velocity,
            "homing_acceleration": 0.5 * limits.max_acceleration,
            "following_error_limit": 2.0,
            "min_position": limits.min_position,
            "max_position": limits.max_position,
        }
        for name, typ in _DRIVE_KEYS.items():
            if name in entry:
                values[name] = _number(entry[name], typ, f"drive {axis}: {name}", path)
        # Default velocity/acceleration scaling: CiA 402 default units, increments per s.
        values.setdefault("velocity_per_unit_s", values["counts_per_unit"])
        values.setdefault("acceleration_per_unit_s2", values["counts_per_unit"])
        try:
            drives[axis] = DriveConfig(axis=axis, limits=limits, **values)
        except ValueError as exc:
            raise ConfigError(str(exc), path) from None
    top: dict[str, Any] = {}
    for name in ("heartbeat_period_ms", "heartbeat_timeout_ms", "feedback_timeout_ms"):
        if name in raw:
            top[name] = _number(raw[name], int, name, path)
    for name in ("sdo_timeout_s", "state_timeout_s", "mode_timeout_s", "target_tolerance"):
        if name in raw:
            top[name] = _number(raw[name], float, name, path)
    for name, enum_type in (("mode", MotionMode), ("pdo", PdoUse)):
        if name in raw:
            try:
                top[name] = enum_type(raw[name])
            except ValueError:
                choices = [m.value for m in enum_type]
                raise ConfigError(f"{name} must be one of {choices}, got {raw[name]!r}", path) from None
    order = raw.get("homing_order", sorted(drives))
    if not isinstance(order, list) or not all(isinstance(a, int) and not isinstance(a, bool) for a in order):
        raise ConfigError(f"homing_order must be a list of axis numbers, got {order!r}", path)
    try:
        return CanopenConfig(
            drives=dict(sorted(drives.items())),
            control_rate_hz=axes.control_rate_hz,
            homing_order=tuple(order),
            path=str(path),
            axes_path=axes.path,
            **top,
        )
    except ValueError as exc:
        raise ConfigError(str(exc), path) from None
