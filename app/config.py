"""Typed loading of the TOML configuration under ``resources/``.

Each loader validates every value and raises :class:`~app.errors.ConfigError` naming the
file, the axis and the key; nothing downstream ever sees a half-valid config.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.errors import ConfigError
from app.paths import resource

#: Axis numbers of VeniBot: 1–3 linear (x, z, y), 4 yaw, 5 needle carriage, 6 needle.
AXIS_IDS = (1, 2, 3, 4, 5, 6)


@dataclass(frozen=True, slots=True)
class AxisConfig:
    """Limits and identity of one axis, in its own unit (mm or deg).

    Velocity, acceleration and jerk are unit/s, unit/s^2, unit/s^3.
    """

    axis: int
    joint: str
    kind: str  # "prismatic" | "revolute"
    unit: str  # "mm" | "deg"
    min_position: float
    max_position: float
    home_position: float
    max_velocity: float
    max_acceleration: float
    max_jerk: float
    max_effort: float
    encoder_counts_per_unit: float

    def __post_init__(self) -> None:
        if self.kind not in ("prismatic", "revolute"):
            raise ValueError(f"axis {self.axis}: kind must be 'prismatic' or 'revolute', got {self.kind!r}")
        expected_unit = "mm" if self.kind == "prismatic" else "deg"
        if self.unit != expected_unit:
            raise ValueError(f"axis {self.axis}: a {self.kind} axis has unit {expected_unit!r}, got {self.unit!r}")
        for key in ("min_position", "max_position", "home_position"):
            if not math.isfinite(getattr(self, key)):
                raise ValueError(f"axis {self.axis}: {key} must be finite, got {getattr(self, key)!r}")
        if not self.min_position < self.max_position:
            raise ValueError(
                f"axis {self.axis}: min_position {self.min_position} must be below max_position {self.max_position}"
            )
        if not self.min_position <= self.home_position <= self.max_position:
            raise ValueError(
                f"axis {self.axis}: home_position {self.home_position} is outside "
                f"{self.min_position}–{self.max_position} {self.unit}"
            )
        for key in ("max_velocity", "max_acceleration", "max_jerk", "max_effort", "encoder_counts_per_unit"):
            value = getattr(self, key)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"axis {self.axis}: {key} must be a positive number, got {value!r}")

    def contains(self, position: float, tolerance: float = 0.0) -> bool:
        """Whether ``position`` lies within travel (NaN never does)."""
        return self.min_position - tolerance <= position <= self.max_position + tolerance

    def to_si(self, value: float) -> float:
        """Convert a position-like value from the axis unit to SI (m or rad)."""
        return value * 1e-3 if self.unit == "mm" else math.radians(value)

    def from_si(self, value: float) -> float:
        """Convert a position-like value from SI (m or rad) to the axis unit."""
        return value * 1e3 if self.unit == "mm" else math.degrees(value)


@dataclass(frozen=True, slots=True)
class AxesConfig:
    """All six axes and the control rate, as loaded from ``axes.toml``."""

    axes: Mapping[int, AxisConfig]
    control_rate_hz: float
    path: str

    def __getitem__(self, axis: int) -> AxisConfig:
        try:
            return self.axes[axis]
        except KeyError:
            raise ConfigError(f"no axis {axis}; axes are {sorted(self.axes)}", self.path) from None

    def by_joint(self, joint: str) -> AxisConfig:
        """The axis driving URDF joint ``joint``."""
        for cfg in self.axes.values():
            if cfg.joint == joint:
                return cfg
        raise ConfigError(f"no axis drives joint {joint!r}", self.path)


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, raising :class:`ConfigError` naming the file on any problem."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError("file not found", path) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"malformed TOML: {exc}", path) from None
    except OSError as exc:
        raise ConfigError(f"cannot read: {exc}", path) from None


_AXIS_KEYS = {
    "joint": str,
    "kind": str,
    "unit": str,
    "min_position": float,
    "max_position": float,
    "home_position": float,
    "max_velocity": float,
    "max_acceleration": float,
    "max_jerk": float,
    "max_effort": float,
    "encoder_counts_per_unit": float,
}


def load_axes_config(path: str | Path | None = None) -> AxesConfig:
    """Load and validate ``axes.toml`` (default: the shipped ``resources/axes.toml``).

    Raises
    ------
    ConfigError
        If the file is missing or malformed, an axis is missing, a key is missing or of
        the wrong type, or a value is out of range; the message names file, axis and key.
    """
    path = Path(path) if path is not None else resource("axes.toml")
    raw = read_toml(path)
    rate = raw.get("control_rate_hz", 250.0)
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not (math.isfinite(rate) and rate > 0):
        raise ConfigError(f"control_rate_hz must be a positive number, got {rate!r}", path)
    table = raw.get("axes")
    if not isinstance(table, dict):
        raise ConfigError("missing [axes.N] tables", path)
    axes: dict[int, AxisConfig] = {}
    for key, entry in table.items():
        try:
            axis = int(key)
        except ValueError:
            raise ConfigError(f"axis key {key!r} is not an axis number", path) from None
        if axis not in AXIS_IDS:
            raise ConfigError(f"axis {axis} is not one of {AXIS_IDS}", path)
        if not isinstance(entry, dict):
            raise ConfigError(f"[axes.{axis}] must be a table", path)
        values: dict[str, Any] = {}
        for name, typ in _AXIS_KEYS.items():
            if name not in entry:
                raise ConfigError(f"axis {axis}: missing key {name!r}", path)
            value = entry[name]
            if typ is float:
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ConfigError(f"axis {axis}: {name} must be a number, got {value!r}", path)
                value = float(value)
            elif not isinstance(value, typ):
                raise ConfigError(f"axis {axis}: {name} must be a {typ.__name__}, got {value!r}", path)
            values[name] = value
        unknown = set(entry) - set(_AXIS_KEYS)
        if unknown:
            raise ConfigError(f"axis {axis}: unknown keys {sorted(unknown)}", path)
        try:
            axes[axis] = AxisConfig(axis=axis, **values)
        except ValueError as exc:
            raise ConfigError(str(exc), path) from None
    missing = set(AXIS_IDS) - set(axes)
    if missing:
        raise ConfigError(f"missing axes {sorted(missing)}", path)
    return AxesConfig(axes=dict(sorted(axes.items())), control_rate_hz=float(rate), path=str(path))
