"""OpenIGTLink: a frame source receiving IMAGE messages, and a publisher for 3D Slicer.

:class:`IgtlSource` (``igtl://HOST[:PORT][?device=NAME]``, default port 18944) connects to
an OpenIGTLink server such as PLUS or 3D Slicer and delivers the IMAGE messages of one
device as frames: the device named in the URI, or else the first IMAGE device seen. It
keeps the names of every device it has received (``devices_seen``, ``status().message``)
and says plainly when images arrive only under other names. A dropped connection turns
the state to CONNECTING and it reconnects with exponential backoff (bounded). With
``?mask_device=NAME`` (``Mask_Reference`` for this project's publisher; ``&mask_label=N`` for the vein's label), the label IMAGEs of that
device become each frame's ground-truth mask, paired by message timestamp, so that ``venibot
segment`` scores and ``venibot record`` keeps them.

:class:`IgtlPublisher` serves (or connects to) OpenIGTLink clients such as 3D Slicer and
publishes the frame as IMAGE ``Image_Reference``, the vein mask as a label IMAGE
``Mask_Reference`` and TRANSFORMs named the PLUS way, ``NeedleTipToProbe`` and
``ProbeToReference`` (4x4, mm).

Messages are encoded and decoded with ``pyigtl``'s message classes. The socket handling is
our own rather than ``pyigtl.OpenIGTLinkClient``/``OpenIGTLinkServer``, because (pyigtl
0.3.4) the client keeps only the latest message per device, polls at 10 ms (at most
~100 frames/s through ``wait_for_message``), retries a refused connection in a tight loop,
does not notice the server closing the connection (``recv`` returning b"" is not treated
as a disconnect), and the server blocks in ``send_message(wait=True)`` while no client is
connected and installs process-wide signal handlers.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import selectors
import socket
import struct
import threading
import time
import urllib.parse
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.errors import PublishError, SourceError, SourceTimeoutError
from app.imaging.source import FRAME_SHAPE, Frame, SourceState
from app.imaging.sources import BaseSource, ImageNormalizer, NonFiniteFrameError, check_mask_label, check_roi

log = logging.getLogger(__name__)

#: IANA-registered OpenIGTLink port, used by PLUS and 3D Slicer.
DEFAULT_PORT = 18944
#: Size of an OpenIGTLink message header, in bytes (protocol v1/v2/v3).
HEADER_SIZE = 58
#: Largest message body accepted, in bytes; anything larger is a protocol error.
MAX_BODY_BYTES = 256 * 1024 * 1024


class IgtlDevice(enum.StrEnum):
    """Device names as PLUS sends them (PLUS ``PlusOpenIGTLinkServer`` defaults)."""

    IMAGE = "Image_Reference"
    MASK = "Mask_Reference"
    NEEDLE_TIP_TO_PROBE = "NeedleTipToProbe"
    PROBE_TO_REFERENCE = "ProbeToReference"


class _ProtocolError(Exception):
    """The byte stream is not OpenIGTLink (bad header, absurd size); the link is reset."""


class _Stopped(Exception):
    """The source is closing."""


#: Message timestamps of a frame and its mask this close are one instant, in s.
PAIRING_TOLERANCE_S = 1e-3


def _same_instant(a: float, b: float) -> bool:
    return abs(a - b) <= PAIRING_TOLERANCE_S


def parse_igtl_uri(uri: str) -> tuple[str, int, dict[str, str]]:
    """Split ``igtl://HOST[:PORT][?key=value...]`` into host, port and options.

    Raises
    ------
    SourceError
        If the scheme is not ``igtl``, the host is empty or the port is not 1–65535.
    """
    parsed = urllib.parse.urlsplit(uri)
    if parsed.scheme.lower() != "igtl":
        raise SourceError(f"{uri}: not an igtl:// URI")
    host = parsed.hostname
    if not host:
        raise SourceError(f"{uri}: no host; write igtl://HOST[:PORT], e.g. igtl://127.0.0.1:{DEFAULT_PORT}")
    try:
        port = parsed.port if parsed.port is not None else DEFAULT_PORT
    except ValueError:
        raise SourceError(f"{uri}: the port must be a number in 1–65535") from None
    if not 1 <= port <= 65535:
        raise SourceError(f"{uri}: port {port} is outside 1–65535")
    options = dict(urllib.parse.parse_qsl(parsed.query, keep_blank_values=True))
    return host, port, options


def _recv_exact(sock: socket.socket, n: int, stop: threading.Event, stall_timeout_s: float, idle_ok: bool):
    """Read exactly ``n`` bytes; ``None`` if idle before the first byte and ``idle_ok``."""
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    last_progress = time.monotonic()
    while got < n:
        if stop.is_set():
            raise _Stopped
        try:
            k = sock.recv_into(view[got:], n - got)
        except TimeoutError:
            if got == 0 and idle_ok:
                return None
            if time.monotonic() - last_progress > stall_timeout_s:
                raise ConnectionError(f"peer stalled for {stall_timeout_s:g} s in the middle of a message") from None
            continue
        if k == 0:
            raise ConnectionError("connection closed by the server")
        got += k
        last_progress = time.monotonic()
    return bytes(buf)


# --------------------------------------------------------------------------------------------
# Source
# --------------------------------------------------------------------------------------------


class IgtlSource(BaseSource):
    """OpenIGTLink client delivering the IMAGE messages of one device as frames.

    Parameters
    ----------
    host : str
    port : int
        Server address (PLUS / 3D Slicer default 18944).
    device : str, optional
        Device name to accept; default the first IMAGE device seen.
    connect_timeout_s : float
        Longest wait of one connection attempt, in s.
    initial_backoff_s, max_backoff_s : float
        Pause after a failed attempt starts at ``initial_backoff_s`` and doubles up to
        ``max_backoff_s``, in s.
    queue_size : int
        Frames kept for a slow reader; older ones are dropped (counted in the status).
    stall_timeout_s : float
        A message that stops arriving half-way for this long resets the link, in s.
    mask_device : str, optional
        Device whose IMAGE messages are label maps (non-zero = vein) of the frames: a frame and
        the mask with the same message timestamp are paired (either may come first). A frame
        waits for its mask at most ``mask_wait_s`` (or until the next frame), then goes on
        without one.
    mask_wait_s : float
        Longest wait of a frame for its mask, in s.
    mask_label : int, optional
        The vein's value in those label maps when they hold several structures; by default
        every non-zero label is vein.
    roi : (x0, y0, x1, y1) or str, optional
        Keep only this region of every image and mask (``?roi=40,60,600,460``): a server that
        sends a grabbed scanner screen (:class:`~app.imaging.sources.ImageNormalizer`).

    Notes
    -----
    ``Frame.timestamp_s`` is the local ``time.monotonic()`` at reception (monotonic
    whatever the sender's clock does); the sender's timestamp is in
    ``meta["igtl_timestamp_s"]``, the device in ``meta["device"]``, the pixel spacing from
    the IMAGE matrix in ``meta["spacing_mm"]`` (i, j) and ``meta["pixel_spacing_mm"]`` (rows,
    columns; not set for 1 x 1, the identity matrix of a sender that gives no spacing), and the
    latest TRANSFORMs received in
    ``meta["transforms"]`` (name -> 4x4 ndarray).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        device: str | None = None,
        connect_timeout_s: float = 1.0,
        initial_backoff_s: float = 0.1,
        max_backoff_s: float = 5.0,
        queue_size: int = 32,
        stall_timeout_s: float = 5.0,
        mask_device: str | None = None,
        mask_wait_s: float = 0.2,
        mask_label: int | None = None,
        uri: str | None = None,
        roi: object = None,
    ):
        uri = uri or f"igtl://{host}:{port}" + (f"?device={device}" if device else "")
        super().__init__(uri)
        for name, value in (
            ("connect_timeout_s", connect_timeout_s),
            ("initial_backoff_s", initial_backoff_s),
            ("max_backoff_s", max_backoff_s),
            ("stall_timeout_s", stall_timeout_s),
            ("mask_wait_s", mask_wait_s),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise SourceError(f"{uri}: {name} must be a positive number of seconds, got {value!r}")
        if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 1:
            raise SourceError(f"{uri}: queue_size must be an integer >= 1, got {queue_size!r}")
        self.host = host
        self.port = int(port)
        self.device = device or None
        self.connect_timeout_s = float(connect_timeout_s)
        self.initial_backoff_s = float(initial_backoff_s)
        self.max_backoff_s = max(float(max_backoff_s), float(initial_backoff_s))
        self.stall_timeout_s = float(stall_timeout_s)
        self._queue: deque[Frame] = deque(maxlen=queue_size)
        self._normalizer = ImageNormalizer(
            uri, channel_order="rgb", mask_label=check_mask_label(uri, mask_label), roi=check_roi(uri, roi)
        )
        self._stop = threading.Event()
        self._first_attempt = threading.Event()
        self._thread: threading.Thread | None = None
        self._connected = False
        self._active_device: str | None = self.device
        self._devices: dict[tuple[str, str], int] = {}
        self._transforms: dict[str, np.ndarray] = {}
        self._received = 0
        self._dropped_queue = 0
        self._bad_messages = 0
        self._first_bad = ""
        self._last_error = ""
        self._connects = 0
        self._mismatch_logged = False
        self.mask_device = mask_device or None
        if self.mask_device is not None and self.mask_device == self.device:
            raise SourceError(f"{uri}: mask_device and device are both {self.device!r}; the masks need their own")
        self.mask_wait_s = float(mask_wait_s)
        self._pending: tuple[Frame, float] | None = None  # a frame waiting for its mask, and until when
        self._masks: deque[tuple[float, np.ndarray]] = deque(maxlen=8)  # masks that came before their frame
        self._paired = 0

    @classmethod
    def from_uri(cls, uri: str, **options: Any) -> IgtlSource:
        """Build from ``igtl://HOST[:PORT][?device=NAME&max_backoff_s=...]``; keywords override."""
        host, port, query = parse_igtl_uri(uri)
        kwargs: dict[str, Any] = {}
        for key, value in query.items():
            if key in ("device", "mask_device"):
                kwargs[key] = value or None
            elif key in ("connect_timeout_s", "initial_backoff_s", "max_backoff_s", "stall_timeout_s", "mask_wait_s"):
                try:
                    kwargs[key] = float(value)
                except ValueError:
                    raise SourceError(f"{uri}: {key}={value!r} is not a number") from None
            elif key == "mask_label":
                kwargs[key] = check_mask_label(uri, value)
            elif key == "roi":
                kwargs[key] = check_roi(uri, value)
            elif key == "queue_size":
                try:
                    kwargs[key] = int(value)
                except ValueError:
                    raise SourceError(f"{uri}: queue_size={value!r} is not an integer") from None
            else:
                raise SourceError(
                    f"{uri}: unknown option {key!r}; known: device, mask_device, mask_wait_s, mask_label, roi, "
                    "connect_timeout_s, "
                    "initial_backoff_s, max_backoff_s, stall_timeout_s, queue_size"
                )
        kwargs.update(options)
        return cls(host=host, port=port, uri=uri, **kwargs)

    # -- observation ---------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        """Whether a TCP connection to the server is up."""
        return self._connected

    @property
    def dropped_frames(self) -> int:
        """Frames dropped because the reader fell more than ``queue_size`` frames behind."""
        return self._dropped_queue

    @property
    def active_device(self) -> str | None:
        """The device whose IMAGE messages become frames (``None`` until one is seen)."""
        return self._active_device

    def devices_seen(self) -> dict[str, dict[str, int]]:
        """Device names received so far: ``{name: {message_type: count}}``."""
        with self._lock:
            out: dict[str, dict[str, int]] = {}
            for (mtype, name), count in sorted(self._devices.items(), key=lambda kv: (kv[0][1], kv[0][0])):
                out.setdefault(name, {})[mtype] = count
            return out

    def image_devices(self) -> list[str]:
        """Names of the devices that sent IMAGE messages."""
        with self._lock:
            return sorted(name for (mtype, name) in self._devices if mtype == "IMAGE")

    def transforms(self) -> dict[str, np.ndarray]:
        """Latest TRANSFORM received per device name (4x4, as sent; PLUS uses mm)."""
        with self._lock:
            return {k: v.copy() for k, v in self._transforms.items()}

    def _mismatch(self) -> str:
        """Why no frame comes although images do, or ''."""
        if self.device is None:
            return ""
        others = [d for d in self.image_devices() if d != self.device]
        if others and ("IMAGE", self.device) not in self._devices:
            return (
                f"no IMAGE from device {self.device!r}, but IMAGE arrives from {others}: "
                f"use igtl://{self.host}:{self.port}?device={others[0]} (names are case-sensitive)"
            )
        return ""

    def _status_message(self) -> str:
        parts = []
        if self._connected:
            parts.append(f"connected to {self.host}:{self.port}")
        else:
            parts.append(
                f"not connected to {self.host}:{self.port}" + (f" ({self._last_error})" if self._last_error else "")
            )
        if self._active_device:
            parts.append(f"device {self._active_device!r}" + ("" if self.device else " (first IMAGE device seen)"))
        else:
            parts.append("waiting for the first IMAGE device")
        if self.mask_device is not None:
            parts.append(f"masks from {self.mask_device!r}: {self._paired} of {self._received} frames paired")
        seen = self.devices_seen()
        if seen:
            listing = ", ".join(f"{name} [{'/'.join(sorted(types))}]" for name, types in seen.items())
            parts.append(f"devices seen: {listing}")
        else:
            parts.append("no devices seen yet")
        mismatch = self._mismatch()
        if mismatch:
            parts.append(mismatch)
        if self._dropped_queue:
            parts.append(f"{self._dropped_queue} frame(s) dropped for a slow reader")
        if self._bad_messages:
            parts.append(f"{self._bad_messages} unreadable message(s) skipped")
        base = super()._status_message()
        if base:
            parts.append(base)
        return "; ".join(parts)

    # -- hooks ---------------------------------------------------------------------------
    def _open(self) -> None:
        self._stop.clear()
        self._first_attempt.clear()
        self._queue.clear()
        self._pending = None
        self._masks.clear()
        self._connected = False
        self._thread = threading.Thread(target=self._run, name=f"igtl-{self.host}:{self.port}", daemon=True)
        self._thread.start()
        # Give the first attempt a moment, so that status() right after open() is meaningful.
        self._first_attempt.wait(min(self.connect_timeout_s, 1.0) + 0.1)

    def _close(self) -> None:
        self._stop.set()
        with self._lock:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=self.connect_timeout_s + 2.0)
            if self._thread.is_alive():
                log.warning("%s: receiver thread did not stop in time", self.uri)
            self._thread = None
        self._connected = False

    def _read(self, timeout_s: float) -> Frame | None:
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while not self._queue:
                if self._state is SourceState.CLOSED:
                    raise SourceError(f"{self.uri}: source is closed")
                now = time.monotonic()
                if self._pending is not None and now >= self._pending[1]:
                    self._release_pending()  # its mask did not come in time: on without one
                    continue
                remaining = deadline - now
                if remaining <= 0:
                    raise SourceTimeoutError(self._no_frame_reason(timeout_s))
                self._cond.wait(min(remaining, self._pending[1] - now) if self._pending else remaining)
            return self._queue.popleft()

    # -- frames and their masks (under self._lock) ---------------------------------------
    def _enqueue(self, frame: Frame) -> None:
        if len(self._queue) == self._queue.maxlen:
            self._dropped_queue += 1
        self._queue.append(frame)
        self._cond.notify_all()

    def _release_pending(self, mask: np.ndarray | None = None) -> None:
        from dataclasses import replace

        frame, _ = self._pending
        self._pending = None
        if mask is not None:
            meta = dict(frame.meta)
            frame = replace(frame, truth=self._normalizer.truth(mask, meta, binary=True), meta=meta)
            self._paired += 1
        self._enqueue(frame)

    def _on_mask(self, name: str, stamp: float, raw: np.ndarray) -> None:
        try:
            mask = self._normalizer.binary_mask(raw)
        except SourceError as exc:
            self._bad(f"mask IMAGE {name!r}: {exc}")
            return
        with self._lock:
            if self._pending is not None and _same_instant(self._pending[0].meta["igtl_timestamp_s"], stamp):
                self._release_pending(mask)
            else:
                self._masks.append((stamp, mask))

    def _no_frame_reason(self, timeout_s: float) -> str:
        head = f"{self.uri}: no frame within {timeout_s:g} s"
        if self._bad_messages:  # messages came, but none could be a frame: that is the news
            head += f" ({self._bad_messages} message(s) refused, the first: {self._first_bad})"
        if not self._connected:
            return f"{head}: not connected ({self._last_error or 'connecting'}); reconnecting with backoff"
        mismatch = self._mismatch()
        if mismatch:
            return f"{head}: {mismatch}"
        seen = self.devices_seen()
        if seen and not self.image_devices():
            return f"{head}: connected, but the server sends no IMAGE, only {sorted(seen)}"
        return f"{head}: connected, no IMAGE message received in that time"

    # -- receiver thread -----------------------------------------------------------------
    def _run(self) -> None:
        backoff_s = self.initial_backoff_s
        while not self._stop.is_set():
            self._set_state(SourceState.CONNECTING, None)
            try:
                sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
            except OSError as exc:
                self._last_error = f"cannot connect: {exc.strerror or exc}; retry in {backoff_s:.1f} s"
                self._first_attempt.set()
                self._set_state(SourceState.CONNECTING, "")
                if self._stop.wait(backoff_s):
                    break
                backoff_s = min(backoff_s * 2.0, self.max_backoff_s)
                continue
            self._connects += 1
            backoff_s = self.initial_backoff_s
            try:
                sock.settimeout(0.1)  # short, so that close() is never kept waiting
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._connected = True
                self._last_error = ""
                self._first_attempt.set()
                self._set_state(SourceState.STREAMING, "")
                log.info("%s: connected", self.uri)
                self._receive_loop(sock)
            except _Stopped:
                break
            except (ConnectionError, OSError, _ProtocolError) as exc:
                self._last_error = f"connection lost: {exc}"
                log.warning("%s: %s; reconnecting", self.uri, self._last_error)
            finally:
                with self._lock:  # state and flag change together, as observers expect
                    self._connected = False
                    if not self._stop.is_set():
                        self._set_state(SourceState.CONNECTING, "")
                with contextlib.suppress(OSError):
                    sock.close()
            if self._stop.wait(backoff_s):
                break
        self._first_attempt.set()

    def _receive_loop(self, sock: socket.socket) -> None:
        from pyigtl.messages import CRC64, MessageBase

        while True:
            header = _recv_exact(sock, HEADER_SIZE, self._stop, self.stall_timeout_s, idle_ok=True)
            if header is None:
                continue
            try:
                fields = MessageBase.parse_header(header)
            except (struct.error, UnicodeDecodeError) as exc:
                raise _ProtocolError(f"bad message header ({exc})") from None
            body_size = int(fields["body_size"])
            if body_size > MAX_BODY_BYTES:
                raise _ProtocolError(f"message body of {body_size} bytes exceeds {MAX_BODY_BYTES}; not OpenIGTLink?")
            body = _recv_exact(sock, body_size, self._stop, self.stall_timeout_s, idle_ok=False) if body_size else b""
            mtype, name = fields["message_type"], fields["device_name"]
            with self._lock:
                key = (mtype, name)
                self._devices[key] = self._devices.get(key, 0) + 1
            (crc_expected,) = struct.unpack(">Q", header[50:58])
            if body and crc_expected and CRC64(body) != crc_expected:
                self._bad(f"{mtype} from {name!r} fails its CRC")
                continue
            if mtype == "IMAGE":
                self._on_image(fields, body)
            elif mtype == "TRANSFORM":
                self._on_transform(fields, body)

    def _bad(self, what: str) -> None:
        with self._lock:
            self._bad_messages += 1
            first = self._bad_messages == 1
            if first:
                self._first_bad = what
        if first:
            log.warning("%s: %s; skipped (further ones are only counted)", self.uri, what)

    def _on_transform(self, fields: dict, body: bytes) -> None:
        from pyigtl.messages import TransformMessage

        msg = TransformMessage()
        try:
            msg.unpack(fields, body)
            matrix = np.asarray(msg.matrix, dtype=np.float64)
        except Exception as exc:  # any decoding failure of a peer's message is skipped
            self._bad(f"TRANSFORM {fields['device_name']!r} unreadable ({exc})")
            return
        if matrix.shape == (4, 4) and np.isfinite(matrix).all():
            with self._lock:
                self._transforms[fields["device_name"]] = matrix

    def _on_image(self, fields: dict, body: bytes) -> None:
        from pyigtl.messages import ImageMessage

        name = fields["device_name"]
        if self.mask_device is not None and name == self.mask_device:
            msg = ImageMessage()
            try:
                msg.unpack(fields, body)
            except Exception as exc:  # noqa: BLE001 - as for frames below
                self._bad(f"mask IMAGE {name!r} unreadable ({type(exc).__name__}: {exc})")
                return
            self._on_mask(name, float(fields["timestamp"]), msg.image)
            return
        with self._lock:
            if self._active_device is None:
                self._active_device = name
                log.info("%s: using IMAGE device %r (first seen)", self.uri, name)
            accept = name == self._active_device
        if not accept:
            if self.device is not None and not self._mismatch_logged:
                self._mismatch_logged = True
                log.warning("%s: %s", self.uri, self._mismatch() or f"IMAGE from other device {name!r} ignored")
            return
        msg = ImageMessage()
        try:
            msg.unpack(fields, body)
            raw = msg.image
        except Exception as exc:  # subvolumes, bad scalar types, truncated voxel data
            self._bad(f"IMAGE {name!r} unreadable ({type(exc).__name__}: {exc})")
            return
        try:
            image, notes = self._normalizer(raw)
        except NonFiniteFrameError:
            with self._lock:
                self._dropped_nonfinite += 1
            return
        except SourceError as exc:
            self._bad(str(exc))
            return
        ijk = np.asarray(msg.ijk_to_world_matrix, dtype=np.float64)
        spacing = [float(np.linalg.norm(ijk[:3, i])) for i in range(3)]
        with self._lock:
            meta = {
                "device": name,
                "igtl_timestamp_s": float(fields["timestamp"]),
                "spacing_mm": (spacing[0], spacing[1]),
                "ijk_to_world": ijk,
                "received_shape": tuple(int(s) for s in np.shape(raw)),
                **notes,
            }
            if (spacing[0], spacing[1]) != (1.0, 1.0) and spacing[0] > 0 and spacing[1] > 0:
                # (rows, columns) = (j, i); 1 x 1 is the identity matrix of a sender that gives none
                meta["pixel_spacing_mm"] = (spacing[1], spacing[0])
            if self._transforms:
                meta["transforms"] = {k: v.copy() for k, v in self._transforms.items()}
            frame = Frame(image=image, timestamp_s=time.monotonic(), index=self._received, meta=meta)
            self._received += 1
            if self.mask_device is None:
                self._enqueue(frame)
                return
            if self._pending is not None:  # the next frame came first: the one before goes on without a mask
                self._release_pending()
            self._pending = (frame, time.monotonic() + self.mask_wait_s)
            early = next((m for t, m in self._masks if _same_instant(t, meta["igtl_timestamp_s"])), None)
            if early is not None:  # its mask came first
                self._masks.clear()
                self._release_pending(early)
            self._cond.notify_all()


# --------------------------------------------------------------------------------------------
# Publisher
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class PublisherStatus:
    """Snapshot of a publisher, for views and logs."""

    mode: str  # "server" | "client"
    address: str  # host:port served or connected to
    running: bool
    clients: int
    messages_queued: int  # handed to the clients' send queues (one per client and message)
    messages_dropped: int
    bytes_sent: int
    message: str = ""


def image_to_probe_mm(width_mm: float, depth_mm: float, shape: tuple[int, int] = FRAME_SHAPE) -> np.ndarray:
    """``probe_T_image``: pixel (col i, row j, 0) -> probe frame in mm.

    Probe x is lateral (0 at the array centre), z is depth from the probe face, y is the
    elevation (slice normal); pixel centres as in the simulator's ``ProbeGeometry``.
    """
    rows, cols = shape
    dx, dz = width_mm / cols, depth_mm / rows
    m = np.eye(4)
    m[:3, 0] = (dx, 0.0, 0.0)
    m[:3, 1] = (0.0, 0.0, dz)
    m[:3, 2] = (0.0, 1.0, 0.0)
    m[:3, 3] = (0.5 * dx - width_mm / 2.0, 0.0, 0.5 * dz)
    return m


def _check_transform(name: str, matrix: Any) -> np.ndarray:
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise PublishError(f"transform {name}: expected a finite 4x4 matrix in mm, got shape {m.shape}")
    if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
        raise PublishError(f"transform {name}: last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    return m


class _Peer:
    __slots__ = ("sock", "addr", "out", "events")

    def __init__(self, sock: socket.socket, addr: str):
        self.sock = sock
        self.addr = addr
        self.out = bytearray()
        self.events = selectors.EVENT_READ


class IgtlPublisher:
    """Publishes frames, masks and transforms to OpenIGTLink clients (3D Slicer as a viewer).

    Parameters
    ----------
    port : int
        Port to serve on (``mode="server"``, 0 = any free port, see :attr:`port`) or to
        connect to (``mode="client"``).
    host : str
        Interface to serve on (default loopback only) or server to connect to.
    mode : {"server", "client"}
        Serve like PLUS (Slicer connects to us), or connect to Slicer's server.
    width_mm, depth_mm : float
        Field of view of the 70x70 image, for the IMAGE pixel spacing (defaults: the
        simulated probe, 14.4 x 24 mm).
    max_backlog_bytes : int
        Data queued per client; a slower client misses messages rather than stalling the app.

    Raises
    ------
    PublishError
        If the port cannot be served (in use, no permission).

    Notes
    -----
    ``publish*`` methods return at once: one I/O thread sends, so a stalled viewer never
    blocks the control loop.
    """

    def __init__(
        self,
        port: int = DEFAULT_PORT,
        host: str = "127.0.0.1",
        mode: str = "server",
        width_mm: float = 14.4,
        depth_mm: float = 24.0,
        max_backlog_bytes: int = 4 * 1024 * 1024,
        max_backoff_s: float = 5.0,
    ):
        if mode not in ("server", "client"):
            raise PublishError(f"publisher mode must be 'server' or 'client', got {mode!r}")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise PublishError(f"port must be an integer in 0–65535, got {port!r}")
        for name, value in (("width_mm", width_mm), ("depth_mm", depth_mm)):
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise PublishError(f"{name} must be a positive number, got {value!r}")
        self.mode = mode
        self.host = host
        self._port = port
        self.probe_T_image = image_to_probe_mm(float(width_mm), float(depth_mm))
        self.max_backlog_bytes = int(max_backlog_bytes)
        self.max_backoff_s = float(max_backoff_s)
        self._lock = threading.Lock()
        self._peers: dict[int, _Peer] = {}
        self._sent = 0
        self._dropped = 0
        self._bytes = 0
        self._message = ""
        self._stop = threading.Event()
        self._sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._listener: socket.socket | None = None
        if mode == "server":
            self._listen()
        self._thread = threading.Thread(target=self._io_loop, name=f"igtl-publish-{mode}", daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            srv.bind((self.host, self._port))
            srv.listen(4)
        except OSError as exc:
            srv.close()
            self._sel.close()
            self._wake_r.close()
            self._wake_w.close()
            raise PublishError(
                f"cannot serve OpenIGTLink on {self.host}:{self._port} ({exc.strerror or exc}); "
                "is PLUS or another publisher using it? choose another port"
            ) from None
        srv.setblocking(False)
        self._port = srv.getsockname()[1]
        self._listener = srv
        self._sel.register(srv, selectors.EVENT_READ, "accept")
        self._message = f"serving on {self.host}:{self._port}"

    @property
    def port(self) -> int:
        """The port served or connected to (the real one when constructed with 0)."""
        return self._port

    # -- publishing ----------------------------------------------------------------------
    def _enqueue(self, data: bytes) -> None:
        with self._lock:
            if not self._peers:
                self._dropped += 1
                return
            for peer in self._peers.values():
                if len(peer.out) + len(data) > self.max_backlog_bytes:
                    self._dropped += 1
                    continue
                peer.out += data
                self._sent += 1
        with contextlib.suppress(OSError):  # BlockingIOError: the I/O thread is awake already
            self._wake_w.send(b"\0")

    def publish_image(
        self,
        image: np.ndarray,
        device: str = IgtlDevice.IMAGE,
        timestamp_s: float | None = None,
        reference_T_probe: np.ndarray | None = None,
    ) -> None:
        """Publish a (70, 70) image as IMAGE ``device`` (uint8, one slice).

        The IMAGE matrix places the pixels in mm: in the probe frame, or in the reference
        frame when ``reference_T_probe`` is given (as PLUS does for ``Image_Reference``).

        Raises
        ------
        PublishError
            If the image is not 2-D, or is not finite.
        """
        from pyigtl import ImageMessage

        a = np.asarray(image)
        if a.ndim != 2 or a.size == 0:
            raise PublishError(f"IMAGE {device}: expected a 2-D image, got shape {a.shape}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise PublishError(f"IMAGE {device}: the image holds NaN/inf; nothing sent")
        if a.dtype not in (np.uint8, np.uint16, np.int16, np.float32):
            a = a.astype(np.uint8) if a.dtype == np.bool_ else a.astype(np.float32)
        ijk = self.probe_T_image if a.shape == FRAME_SHAPE else image_to_probe_mm(14.4, 24.0, a.shape)
        if reference_T_probe is not None:
            ijk = _check_transform(IgtlDevice.PROBE_TO_REFERENCE, reference_T_probe) @ ijk
        # (1, rows, cols): the layout PLUS and Slicer send for a 2-D frame
        msg = ImageMessage(
            np.ascontiguousarray(a[np.newaxis]),
            ijk_to_world_matrix=ijk,
            timestamp=time.time() if timestamp_s is None else timestamp_s,
            device_name=str(device),
        )
        self._enqueue(msg.pack())

    def publish_transform(self, name: str, matrix: np.ndarray, timestamp_s: float | None = None) -> None:
        """Publish a 4x4 transform (mm) as TRANSFORM ``name`` (e.g. ``NeedleTipToProbe``).

        Raises
        ------
        PublishError
            If the matrix is not a finite homogeneous 4x4.
        """
        from pyigtl import TransformMessage

        m = _check_transform(name, matrix)
        msg = TransformMessage(m, timestamp=time.time() if timestamp_s is None else timestamp_s, device_name=str(name))
        self._enqueue(msg.pack())

    def publish(
        self,
        image: np.ndarray | None = None,
        mask: np.ndarray | None = None,
        probe_T_needle_tip: np.ndarray | None = None,
        reference_T_probe: np.ndarray | None = None,
        timestamp_s: float | None = None,
    ) -> None:
        """Publish what the app knows at one instant, PLUS-style.

        Parameters
        ----------
        image : ndarray (70, 70), optional
            Sent as IMAGE ``Image_Reference``.
        mask : ndarray (70, 70), optional
            Vein mask, sent as a label IMAGE ``Mask_Reference`` (uint8, 1 = vein).
        probe_T_needle_tip : ndarray (4, 4), optional
            Sent as TRANSFORM ``NeedleTipToProbe`` (mm).
        reference_T_probe : ndarray (4, 4), optional
            Sent as TRANSFORM ``ProbeToReference`` (mm); also places the images.
        timestamp_s : float, optional
            Message time, s since 1970; default now.

        Raises
        ------
        PublishError
            If an array has the wrong shape or is not finite; nothing is sent then.
        """
        t = time.time() if timestamp_s is None else timestamp_s
        if probe_T_needle_tip is not None:
            _check_transform(IgtlDevice.NEEDLE_TIP_TO_PROBE, probe_T_needle_tip)
        if reference_T_probe is not None:
            _check_transform(IgtlDevice.PROBE_TO_REFERENCE, reference_T_probe)
        if mask is not None:
            m = np.asarray(mask)
            if m.ndim != 2:
                raise PublishError(f"mask: expected a 2-D mask, got shape {m.shape}")
        if reference_T_probe is not None:
            self.publish_transform(IgtlDevice.PROBE_TO_REFERENCE, reference_T_probe, t)
        if probe_T_needle_tip is not None:
            self.publish_transform(IgtlDevice.NEEDLE_TIP_TO_PROBE, probe_T_needle_tip, t)
        if image is not None:
            self.publish_image(image, IgtlDevice.IMAGE, t, reference_T_probe)
        if mask is not None:
            label = (np.nan_to_num(np.asarray(mask, dtype=np.float64)) > 0).astype(np.uint8)
            self.publish_image(label, IgtlDevice.MASK, t, reference_T_probe)

    def publish_frame(self, frame: Frame, **kwargs: Any) -> None:
        """Publish ``frame.image`` and, unless ``mask`` is given, its ground-truth mask."""
        mask = kwargs.pop("mask", None)
        if mask is None and frame.truth is not None:
            mask = frame.truth.mask
        self.publish(image=frame.image, mask=mask, **kwargs)

    # -- I/O thread ----------------------------------------------------------------------
    def _add_peer(self, sock: socket.socket, addr: str) -> None:
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer = _Peer(sock, addr)
        with self._lock:
            self._peers[sock.fileno()] = peer
        self._sel.register(sock, selectors.EVENT_READ, peer)
        log.info("OpenIGTLink publisher: %s connected", addr)

    def _drop_peer(self, peer: _Peer, why: str) -> None:
        with self._lock:
            self._peers.pop(peer.sock.fileno(), None)
        with contextlib.suppress(KeyError, ValueError):
            self._sel.unregister(peer.sock)
        with contextlib.suppress(OSError):
            peer.sock.close()
        log.info("OpenIGTLink publisher: %s disconnected (%s)", peer.addr, why)

    def _connect_client(self) -> bool:
        try:
            sock = socket.create_connection((self.host, self._port), timeout=0.5)
        except OSError as exc:
            self._message = f"cannot connect to {self.host}:{self._port} ({exc.strerror or exc}); retrying"
            return False
        self._add_peer(sock, f"{self.host}:{self._port}")
        self._message = f"connected to {self.host}:{self._port}"
        return True

    def _io_loop(self) -> None:
        backoff_s = 0.1
        next_connect = 0.0
        try:
            while not self._stop.is_set():
                if self.mode == "client" and not self._peers and time.monotonic() >= next_connect:
                    if self._connect_client():
                        backoff_s = 0.1
                    else:
                        next_connect = time.monotonic() + backoff_s
                        backoff_s = min(backoff_s * 2.0, self.max_backoff_s)
                with self._lock:
                    peers = list(self._peers.values())
                for peer in peers:
                    want = selectors.EVENT_READ | (selectors.EVENT_WRITE if peer.out else 0)
                    if want != peer.events:
                        peer.events = want
                        self._sel.modify(peer.sock, want, peer)
                for key, events in self._sel.select(timeout=0.2):
                    if key.data == "wake":
                        try:
                            while self._wake_r.recv(4096):
                                pass
                        except (BlockingIOError, OSError):
                            pass
                    elif key.data == "accept":
                        try:
                            sock, addr = self._listener.accept()
                        except (BlockingIOError, OSError):
                            continue
                        self._add_peer(sock, f"{addr[0]}:{addr[1]}")
                    else:
                        self._service(key.data, events)
        finally:
            with self._lock:
                peers = list(self._peers.values())
            for peer in peers:
                self._drop_peer(peer, "publisher closed")

    def _service(self, peer: _Peer, events: int) -> None:
        if events & selectors.EVENT_READ:
            try:
                data = peer.sock.recv(65536)  # Slicer may send STATUS / GET_ queries: read and ignore
            except (BlockingIOError, InterruptedError):
                data = None
            except OSError as exc:
                self._drop_peer(peer, str(exc))
                return
            if data == b"":
                self._drop_peer(peer, "closed by the client")
                return
        if events & selectors.EVENT_WRITE:
            with self._lock:
                chunk = bytes(peer.out[:262144])
            if not chunk:
                return
            try:
                n = peer.sock.send(chunk)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._drop_peer(peer, str(exc))
                return
            with self._lock:
                del peer.out[:n]
                self._bytes += n

    def status(self) -> PublisherStatus:
        """Snapshot; never raises."""
        with self._lock:
            return PublisherStatus(
                mode=self.mode,
                address=f"{self.host}:{self._port}",
                running=self._thread.is_alive() and not self._stop.is_set(),
                clients=len(self._peers),
                messages_queued=self._sent,
                messages_dropped=self._dropped,
                bytes_sent=self._bytes,
                message=self._message,
            )

    def wait_for_clients(self, n: int = 1, timeout_s: float = 5.0) -> bool:
        """Wait until at least ``n`` clients are connected, at most ``timeout_s``; returns whether they are."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if len(self._peers) >= n:
                return True
            time.sleep(0.01)
        return len(self._peers) >= n

    def flush(self, timeout_s: float = 2.0) -> bool:
        """Wait until every queued byte is sent, at most ``timeout_s``; returns whether it was."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if not any(p.out for p in self._peers.values()):
                    return True
            time.sleep(0.005)
        return False

    def close(self) -> None:
        """Disconnect every client and stop serving; safe to call twice."""
        if self._stop.is_set():
            return
        self._stop.set()
        with contextlib.suppress(OSError):
            self._wake_w.send(b"\0")
        self._thread.join(timeout=2.0)
        if self._listener is not None:
            self._listener.close()
        self._sel.close()
        self._wake_r.close()
        self._wake_w.close()

    def __enter__(self) -> IgtlPublisher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
