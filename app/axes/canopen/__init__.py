"""CANopen CiA 402 backend of the real axes (Maxon EPOS4 and other CiA 402 drives).

``create_backend("canopen", ...)`` in :mod:`app.axes` imports this package lazily;
python-canopen and python-can are imported only when the bus is opened.
"""

from app.axes.canopen.backend import CanopenAxes
from app.axes.canopen.bus import BusSettings, open_bus
from app.axes.canopen.cia402 import Cia402State, Command, Controlword, OperationMode, Statusword
from app.axes.canopen.config import CanopenConfig, DriveConfig, MotionMode, PdoUse, load_canopen_config

__all__ = [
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
