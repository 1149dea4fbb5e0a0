"""Exception hierarchy of VeniBot Twin.

Every error the core raises derives from :class:`VenibotError`; the CLI maps it to a
single line and a non-zero exit code, the GUI shows the message. Messages say what
happened, the value and the limit, and what to do.
"""

from __future__ import annotations


class VenibotError(Exception):
    """Base class of every error raised by VeniBot Twin."""


class ConfigError(VenibotError):
    """A configuration or model file is missing, malformed or inconsistent.

    Attributes
    ----------
    path : str | None
        The offending file, when known.
    """

    def __init__(self, message: str, path: object | None = None):
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


class ModelError(ConfigError):
    """The robot description (URDF) cannot be loaded or disagrees with the config."""


class KinematicsError(VenibotError):
    """A kinematic query cannot be answered (bad input, unknown frame)."""


class UnreachableError(KinematicsError):
    """A target cannot be reached within the joint limits or the image.

    Attributes
    ----------
    reason : str
        Short machine-readable cause, e.g. ``"outside_image"``, ``"axis_limit"``,
        ``"lateral_offset"``.
    axis : int | None
        The axis whose limit is violated, if any.
    """

    def __init__(self, message: str, reason: str, axis: int | None = None):
        self.reason = reason
        self.axis = axis
        super().__init__(message)


class PlanningError(VenibotError):
    """A trajectory cannot be planned (limits, NaN, Ruckig failure)."""


class SourceError(VenibotError):
    """A frame source cannot be opened or read (bad URI, corrupt file, lost link)."""


class SourceTimeoutError(SourceError):
    """No frame came within ``timeout_s``, but the source may still deliver one later.

    Raised by ``read()`` of a live source that is (re)connecting or silent, or of a paused
    replay; ``status()`` says which. Callers that poll catch this and read again.
    """


class PublishError(VenibotError):
    """Data cannot be published to an OpenIGTLink peer (bad array, port in use)."""


class RecordingError(VenibotError):
    """A recording cannot be written or read."""


class SegmentationError(VenibotError):
    """Segmentation cannot run (bad input the model cannot take)."""


class WeightsError(SegmentationError):
    """A weights file is missing, tampered with, or of the wrong architecture."""


class AxisError(VenibotError):
    """An axis backend failed; the axes are left stopped.

    Attributes
    ----------
    axis : int | None
        The axis concerned (1–6), or ``None`` for the whole backend.
    """

    def __init__(self, message: str, axis: int | None = None):
        self.axis = axis
        super().__init__(message)


class AxisLimitError(AxisError):
    """A command would take an axis outside its limits; nothing was sent."""


class AxisFaultError(AxisError):
    """A drive reported a fault, or supervision tripped; the axes are quick-stopped."""


class AxisTimeoutError(AxisError):
    """A drive did not answer or reach a state within its timeout."""


class AxisConnectionError(AxisError):
    """The bus or the drive connection is lost or cannot be opened."""
