"""The one small interface every frame source follows (sim:, files, igtl://, camera:).

A source is opened, iterated for :class:`Frame` values, and closed; it is also a context
manager. ``read()`` returns the next frame or ``None`` at the end of a finite source;
``status()`` says what the source is doing, for the GUI and the CLI, without raising.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

#: Size of an ultrasound frame as the robot's scanner delivers it, in pixels (rows, cols).
FRAME_SHAPE = (70, 70)


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """What a simulator knows about a frame.

    Attributes
    ----------
    mask : ndarray, shape (70, 70), uint8 in {0, 1}
        Vein lumen mask (1 = vein).
    centroid_px : tuple[float, float] | None
        Vein centroid (x = column, y = row) in image pixels, ``None`` if no vein is visible.
    centroid_base_m : tuple[float, float, float] | None
        The same point in the robot base frame, in m, when the source knows the robot pose.
    """

    mask: np.ndarray
    centroid_px: tuple[float, float] | None
    centroid_base_m: tuple[float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class Frame:
    """One ultrasound frame.

    Attributes
    ----------
    image : ndarray, shape (70, 70), uint8
        Grey B-mode image, rows = depth (row 0 at the probe face), columns = lateral.
    timestamp_s : float
        Acquisition time (source clock, monotonic within a source), in s.
    index : int
        Frame number within the source, from 0.
    truth : GroundTruth | None
        Ground truth, when the source has it (simulator, labelled files).
    meta : dict
        Source-specific extras (device name, original size, volunteer id, ...).
    """

    image: np.ndarray
    timestamp_s: float
    index: int
    truth: GroundTruth | None = None
    meta: dict = field(default_factory=dict)


class SourceState(enum.Enum):
    """What a source is doing."""

    CLOSED = "closed"
    CONNECTING = "connecting"  # opening, or reconnecting with backoff
    STREAMING = "streaming"
    PAUSED = "paused"
    ENDED = "ended"  # a finite source reached its last frame
    ERROR = "error"  # see SourceStatus.message; reading raises SourceError


@dataclass(frozen=True, slots=True)
class SourceStatus:
    """Snapshot of a source, for views and logs."""

    uri: str
    state: SourceState
    frames_read: int = 0
    fps: float = 0.0
    message: str = ""


@runtime_checkable
class FrameSource(Protocol):
    """A stream of ultrasound frames."""

    uri: str

    def open(self) -> None:
        """Open the source; raises SourceError if it cannot be opened."""

    def close(self) -> None:
        """Release the source; safe to call twice."""

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """Next frame, or ``None`` when a finite source has ended.

        Raises SourceError on a corrupt file or a lost link that cannot be recovered
        within ``timeout_s``; never blocks longer than ``timeout_s``.
        """

    def status(self) -> SourceStatus:
        """Current status; never raises."""

    def __iter__(self): ...

    def __enter__(self): ...

    def __exit__(self, *exc) -> None: ...
