"""CANopen CiA 402 backend of the real axes (Maxon EPOS4 and other CiA 402 drives).

``create_backend("canopen", ...)`` in :mod:`app.axes` imports this package lazily;
python-canopen and python-can are imported only when the bus is opened.
"""

from app.axes.canopen.backend import CanopenAxes
from app.axes.canopen.bus import BusSettings, open_bus
from app.axes.canopen.cia402 import Cia402State, Command, Controlword, OperationMode, Statusword
from app.axes.canopen.config import CanopenConfig, DriveConfig, MotionMode, PdoUse, load_canopen_config

__all__ = [
    "create_backend",
    "BusSettings",
    "CanopenAxes",
    "CanopenConfig",
    "Cia402State",
    "Command",
    "Controlword",
    "DriveConfig",
    "MotionMode",
    "OperationMode",
    "PdoUse",
    "Statusword",
    "load_canopen_config",
    "open_bus",
]


def create_backend(*, config=None, real: bool = False, **options) -> CanopenAxes:
    """Factory used by :func:`app.axes.create_backend` (``config`` is the AxesConfig).

    Raises
    ------
    ConfigError
        On an option the CANopen backend does not know.
    """
    from app.errors import ConfigError

    allowed = {"canopen_config", "can_interface", "can_channel", "can_bitrate", "can_config", "spin_s"}
    unknown = set(options) - allowed
    if unknown:
        raise ConfigError(f"options {sorted(unknown)} do not apply to the CANopen axes; allowed: {sorted(allowed)}")
    return CanopenAxes(real=real, axes_config=config, **options)
