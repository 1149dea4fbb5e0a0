"""Axes backends behind one protocol (:class:`app.axes.base.AxesBackend`).

``create_backend("sim", ...)`` gives the :class:`~app.axes.sim.SimulatedAxes`;
``create_backend("canopen", ...)`` imports :mod:`app.axes.canopen` only then (it pulls in
python-can and canopen) and calls its ``create_backend(**options)`` (or, failing that,
``CanopenAxes(**options)``).
"""

from __future__ import annotations

import importlib
from typing import Any

from app.axes.base import AxesBackend, AxesStatus, AxisState, BackendState, MotionOutcome
from app.errors import ConfigError

#: Backend kinds accepted by :func:`create_backend` and ``venibot axes --axes``.
BACKEND_KINDS = ("sim", "canopen")


def create_backend(kind: str, **options: Any) -> AxesBackend:
    """Build an (unconnected) axes backend.

    Parameters
    ----------
    kind : str
        ``"sim"`` or ``"canopen"``.
    **options
        Passed to the backend. For ``"sim"``: ``config`` (AxesConfig), ``servo``,
        ``state_path``, ``homed``, ``initial_positions``. For ``"canopen"``: ``config``,
        ``real`` (must be True to connect), ``can_interface``, ``can_channel``, ``can_bitrate``, ``can_config``,
        ``canopen_config`` (see ``docs/hardware.md``).

    Raises
    ------
    ConfigError
        Unknown kind, or the CANopen backend is not available.
    """
    if kind == "sim":
        from app.axes.sim import SimulatedAxes

        allowed = {"config", "servo", "state_path", "homed", "initial_positions"}
        unknown = set(options) - allowed
        if unknown:
            raise ConfigError(f"options {sorted(unknown)} do not apply to the simulated axes")
        return SimulatedAxes(**options)
    if kind == "canopen":
        try:
            module = importlib.import_module("app.axes.canopen")
        except ImportError as exc:
            raise ConfigError(f"the CANopen backend cannot be loaded: {exc}") from None
        factory = getattr(module, "create_backend", None) or getattr(module, "CanopenAxes", None)
        if factory is None:
            raise ConfigError("app.axes.canopen provides no create_backend(); the CANopen backend is not installed")
        return factory(**options)
    raise ConfigError(f"unknown axes backend {kind!r}; choose one of {list(BACKEND_KINDS)}")


__all__ = [
    "BACKEND_KINDS",
    "AxesBackend",
    "AxesStatus",
    "AxisState",
    "BackendState",
    "MotionOutcome",
    "create_backend",
]
