"""Opening the CAN bus the python-can way.

``can.Bus(**kwargs)`` merges, in this order of precedence, the keyword arguments, then
``can.rc``, then the environment (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``,
``CAN_CONFIG`` as JSON), then the config files ``~/.canrc`` / ``~/.can`` /
``/etc/can.conf`` (python-can ``can.util.load_config``). We therefore pass only the
options the user actually gave, so socketcan, PCAN, Kvaser, IXXAT, socketcand and
``virtual`` all work without code changes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.errors import AxisConnectionError, ConfigError


@dataclass(frozen=True, slots=True)
class BusSettings:
    """What the user gave on the command line; ``None`` means "from python-can's config".

    Attributes
    ----------
    interface : str | None
        python-can interface name (``socketcan``, ``pcan``, ``kvaser``, ``ixxat``,
        ``socketcand``, ``virtual``, ...).
    channel : str | None
        Interface-specific channel (``can0``, ``PCAN_USBBUS1``, ``0``, ...).
    bitrate : int | None
        Bit rate in bit/s (EPOS4 default 1 Mbit/s).
    config_path : str | None
        A python-can config file to read instead of the default locations.
    """

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    config_path: str | None = None

    def __post_init__(self) -> None:
        if self.bitrate is not None and (
            isinstance(self.bitrate, bool)
            or not isinstance(self.bitrate, int)
            or not 10_000 <= self.bitrate <= 1_000_000
        ):
            raise ConfigError(f"CAN bit rate must be an integer 10000–1000000 bit/s, got {self.bitrate!r}")
        if self.config_path is not None and not Path(self.config_path).is_file():
            raise ConfigError("python-can config file not found (--can-config)", self.config_path)

    def overrides(self) -> dict[str, Any]:
        """Only the options that were given, as ``can.Bus`` keyword arguments."""
        out: dict[str, Any] = {}
        if self.interface is not None:
            out["interface"] = self.interface
        if self.channel is not None:
            out["channel"] = self.channel
        if self.bitrate is not None:
            out["bitrate"] = self.bitrate
        return out


def resolve_bus_config(settings: BusSettings) -> dict[str, Any]:
    """The complete python-can configuration the bus will be opened with.

    Raises
    ------
    AxisConnectionError
        If no interface is configured anywhere or it is not a python-can interface.
    """
    import can

    try:
        cfg = can.util.load_config(path=settings.config_path, config=settings.overrides())
    except (can.CanInterfaceNotImplementedError, ValueError) as exc:
        if '"None"' in str(exc):  # python-can found no interface in any source
            raise AxisConnectionError(
                "no CAN interface configured: give --can-interface (e.g. socketcan, pcan, kvaser, ixxat, virtual) "
                "or set CAN_INTERFACE / a python-can config file (~/.canrc)"
            ) from None
        raise AxisConnectionError(
            f"cannot configure the CAN bus: {exc}; give --can-interface (e.g. socketcan, pcan, kvaser, ixxat, "
            "virtual) or set CAN_INTERFACE / a python-can config file"
        ) from None
    if not cfg.get("interface"):
        raise AxisConnectionError(
            "no CAN interface configured: give --can-interface or set CAN_INTERFACE / ~/.canrc (python-can)"
        )
    bitrate = cfg.get("bitrate")
    if bitrate is not None and (not isinstance(bitrate, int | float) or not math.isfinite(bitrate) or bitrate <= 0):
        raise AxisConnectionError(f"CAN bit rate {bitrate!r} from the python-can configuration is invalid")
    return cfg


def open_bus(settings: BusSettings) -> Any:
    """Open the bus; returns a ``can.BusABC``.

    Raises
    ------
    AxisConnectionError
        If the interface cannot be opened (adapter missing, driver not installed,
        channel busy); the message names the interface and channel.
    """
    import can

    cfg = resolve_bus_config(settings)
    try:
        # ignore_config: cfg is already the merged configuration; reading it again
        # would let a stale ~/.canrc override what load_config resolved from path.
        return can.Bus(ignore_config=True, **cfg)
    except (can.CanError, OSError, ImportError, ValueError, TypeError) as exc:
        raise AxisConnectionError(
            f"cannot open CAN interface {cfg.get('interface')!r} channel {cfg.get('channel')!r}: {exc}; "
            "check the adapter, its driver and the channel name"
        ) from None


def describe(bus: Any) -> str:
    """One line naming the open bus, for status and logs."""
    return f"{type(bus).__name__} {getattr(bus, 'channel_info', '')}".strip()
