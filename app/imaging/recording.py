"""Session recording: frames, masks, centroids, axis states, commands and events on one timeline.

A recording is an append-only folder (format in ``docs/recording-format.md``)::

    SESSION/
      manifest.json     format, version, record layout, start time; rewritten at close
      frames.bin        fixed-size binary records (image, masks, centroids, times, CRC-32)
      axes.jsonl        one JSON object per line: {"t_s": ..., "status": {...}}
      commands.jsonl    {"t_s": ..., "kind": ..., "payload": {...}}
      events.jsonl      {"t_s": ..., "kind": ..., "message": ..., "data": {...}}

Every stream is only ever appended to and a background thread flushes and fsyncs all of
them every ``flush_interval_s`` (0.5 s), so a crash or ``kill -9`` loses at most the last
half second. Readers use every complete, CRC-valid record and every complete line and
ignore a torn tail, so a recording killed mid-write still replays up to its last flush.

:class:`SessionRecorder` writes; :class:`RecordingReader` reads (and can read a recording
that is still being written); :class:`RecordingSource` replays it as a frame source, with
the axis state nearest in time and the latest command attached to each frame.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import enum
import json
import logging
import math
import os
import threading
import time
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import RecordingError, SourceError
from app.imaging.source import FRAME_SHAPE, Frame, GroundTruth
from app.imaging.sources import FrameReader, RawItem, ReplaySource

log = logging.getLogger(__name__)

#: Name of the manifest that marks a folder as a recording.
MANIFEST_NAME = "manifest.json"
#: ``format`` field of the manifest.
FORMAT_NAME = "venibot-recording"
#: Version of the layout described in docs/recording-format.md.
FORMAT_VERSION = 1
#: Binary frame stream.
FRAMES_NAME = "frames.bin"
#: JSON-lines streams, by kind.
STREAM_NAMES = {"axes": "axes.jsonl", "commands": "commands.jsonl", "events": "events.jsonl"}
#: First field of every frame record ("VBRF" little-endian), to spot garbage quickly.
RECORD_MAGIC = 0x46524256
#: Longest time data may sit in buffers before it is flushed and fsynced, in s.
DEFAULT_FLUSH_INTERVAL_S = 0.5


class RecordFlag(enum.IntFlag):
    """Which optional fields of a frame record are present (``flags`` field)."""

    TRUTH_MASK = 1
    TRUTH_CENTROID = 2
    TRUTH_BASE = 4
    MASK = 8  # the app's mask (segmentation output)
    CENTROID = 16  # the app's centroid estimate


#: One frame record: little-endian, packed, fixed size (see docs/recording-format.md).
RECORD_DTYPE = np.dtype(
    [
        ("magic", "<u4"),
        ("flags", "<u4"),
        ("index", "<i8"),  # Frame.index in the source
        ("t_s", "<f8"),  # recording clock, s since the recorder started
        ("timestamp_s", "<f8"),  # Frame.timestamp_s (source clock)
        ("truth_centroid_px", "<f8", (2,)),  # x = column, y = row
        ("truth_centroid_base_m", "<f8", (3,)),
        ("centroid_px", "<f8", (2,)),
        ("image", "u1", FRAME_SHAPE),
        ("truth_mask", "u1", FRAME_SHAPE),
        ("mask", "u1", FRAME_SHAPE),
        ("crc32", "<u4"),  # zlib.crc32 of every preceding byte of the record
    ]
)
RECORD_SIZE = RECORD_DTYPE.itemsize
_CRC_SPAN = RECORD_SIZE - 4


def _now_iso() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds")


def jsonable(value: Any) -> Any:
    """Convert ``value`` to plain JSON types (numpy, enums, dataclasses, non-finite -> None)."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, enum.Enum):
        return jsonable(value.value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if hasattr(value, "to_dict") and callable(value.to_dict):
        return jsonable(value.to_dict())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple | set | frozenset):
        return [jsonable(v) for v in value]
    return str(value)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_json_atomic(path: Path, data: Mapping[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8") as f:
        json.dump(data, f, indent=2)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RecorderStatus:
    """Snapshot of a recorder, for views."""

    path: str
    recording: bool
    frames: int
    axes_samples: int
    commands: int
    events: int
    bytes_written: int
    elapsed_s: float
    error: str = ""


class SessionRecorder:
    """Writes a session recording incrementally (see the module docstring for the layout).

    Parameters
    ----------
    path : str or Path
        Folder to create; it must not exist, or be empty.
    source_uri : str
        The frame source, stored in the manifest.
    notes : str
        Free text for the manifest (operator, scenario, ...).
    flush_interval_s : float
        Longest time data stays in buffers, in s (0 < value <= 1); a crash loses at most this.

    Raises
    ------
    RecordingError
        If the folder exists and is not empty, or cannot be written.

    Notes
    -----
    All ``record_*`` methods are thread-safe and take ``t_s`` on the recording clock (s
    since the recorder started, ``time.monotonic`` based) unless given explicitly — a
    rehearsal running on simulated time passes its own.
    """

    def __init__(
        self,
        path: str | Path,
        source_uri: str = "",
        notes: str = "",
        flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S,
    ):
        if not (isinstance(flush_interval_s, int | float) and 0 < flush_interval_s <= 1.0):
            raise RecordingError(f"flush_interval_s must be in (0, 1] s, got {flush_interval_s!r}")
        self.path = Path(path)
        self.flush_interval_s = float(flush_interval_s)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise RecordingError(f"{self.path}: already exists and is not an empty folder; choose another output")
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._counts = {"frames": 0, "axes": 0, "commands": 0, "events": 0}
        self._bytes = 0
        self._error = ""
        self._closed = False
        self._dirty = False
        self._last_t_s = 0.0
        self._record = np.zeros(1, dtype=RECORD_DTYPE)
        self._manifest: dict[str, Any] = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "created": _now_iso(),
            "started_unix_s": time.time(),
            "source_uri": source_uri,
            "notes": notes,
            "frame_shape": list(FRAME_SHAPE),
            "record_size": RECORD_SIZE,
            "record_fields": [[name, str(RECORD_DTYPE.fields[name][0])] for name in RECORD_DTYPE.names],
            "flush_interval_s": self.flush_interval_s,
            "complete": False,
        }
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            _write_json_atomic(self.path / MANIFEST_NAME, self._manifest)
            self._frames_file = (self.path / FRAMES_NAME).open("ab")
            self._streams = {k: (self.path / name).open("a", encoding="utf-8") for k, name in STREAM_NAMES.items()}
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot create the recording: {exc}") from None
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="recorder-flush", daemon=True)
        self._flusher.start()

    # -- time ----------------------------------------------------------------------------
    def elapsed_s(self) -> float:
        """Seconds on the recording clock."""
        return time.monotonic() - self._t0

    def _stamp(self, t_s: float | None) -> float:
        if t_s is None:
            return self.elapsed_s()
        if isinstance(t_s, bool) or not isinstance(t_s, int | float) or not math.isfinite(t_s):
            raise RecordingError(f"{self.path}: t_s must be a finite number of seconds, got {t_s!r}")
        return float(t_s)

    def _check_writable(self) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: the recorder is closed")
        if self._error:
            raise RecordingError(f"{self.path}: recording stopped after an error: {self._error}")

    # -- writing -------------------------------------------------------------------------
    def record_frame(
        self,
        frame: Frame,
        mask: np.ndarray | None = None,
        centroid_px: tuple[float, float] | None = None,
        t_s: float | None = None,
        axes: Any = None,
    ) -> None:
        """Append one frame, its ground truth and the app's own mask / centroid.

        Parameters
        ----------
        frame : Frame
            The frame as the source delivered it ((70, 70) uint8).
        mask : ndarray, shape (70, 70), optional
            The app's vein mask (segmentation output), nonzero = vein.
        centroid_px : (x, y), optional
            The app's vein centroid estimate, in pixels.
        t_s : float, optional
            Time on the recording clock; default now.
        axes : AxesStatus or mapping, optional
            The axes snapshot taken with this frame, recorded at the same ``t_s``.

        Raises
        ------
        RecordingError
            On a frame of the wrong shape or type, a non-finite value, or a write error.
        """
        t = self._stamp(t_s)
        if axes is not None:
            self.record_axes(axes, t_s=t)
        image = np.asarray(frame.image)
        if image.shape != FRAME_SHAPE or image.dtype != np.uint8:
            raise RecordingError(
                f"{self.path}: frame {frame.index} image is {image.dtype} {image.shape}; "
                f"the recorder takes {FRAME_SHAPE} uint8 frames"
            )
        if not math.isfinite(frame.timestamp_s):
            raise RecordingError(f"{self.path}: frame {frame.index} timestamp {frame.timestamp_s!r} is not finite")
        with self._lock:
            self._check_writable()
            rec = self._record
            rec.fill(0)
            r = rec[0]
            flags = RecordFlag(0)
            r["magic"] = RECORD_MAGIC
            r["index"] = int(frame.index)
            r["t_s"] = t
            r["timestamp_s"] = float(frame.timestamp_s)
            r["image"] = image
            truth = frame.truth
            if truth is not None:
                if truth.mask is not None:
                    r["truth_mask"] = self._check_mask(truth.mask, "truth mask", frame.index)
                    flags |= RecordFlag.TRUTH_MASK
                if truth.centroid_px is not None:
                    r["truth_centroid_px"] = self._check_point(truth.centroid_px, 2, "truth centroid_px", frame.index)
                    flags |= RecordFlag.TRUTH_CENTROID
                if truth.centroid_base_m is not None:
                    r["truth_centroid_base_m"] = self._check_point(
                        truth.centroid_base_m, 3, "truth centroid_base_m", frame.index
                    )
                    flags |= RecordFlag.TRUTH_BASE
            if mask is not None:
                r["mask"] = self._check_mask(mask, "mask", frame.index)
                flags |= RecordFlag.MASK
            if centroid_px is not None:
                r["centroid_px"] = self._check_point(centroid_px, 2, "centroid_px", frame.index)
                flags |= RecordFlag.CENTROID
            r["flags"] = int(flags)
            data = rec.tobytes()
            r["crc32"] = zlib.crc32(data[:_CRC_SPAN])
            self._write_frames(rec.tobytes())
            self._counts["frames"] += 1
            self._last_t_s = max(self._last_t_s, t)

    def _check_mask(self, mask: Any, what: str, index: int) -> np.ndarray:
        m = np.asarray(mask)
        if m.shape != FRAME_SHAPE:
            raise RecordingError(f"{self.path}: frame {index} {what} has shape {m.shape}, expected {FRAME_SHAPE}")
        if m.dtype.kind == "f" and not np.isfinite(m).all():
            raise RecordingError(f"{self.path}: frame {index} {what} holds NaN/inf")
        return (m > 0).astype(np.uint8)

    def _check_point(self, point: Any, n: int, what: str, index: int) -> np.ndarray:
        p = np.asarray(point, dtype=np.float64).reshape(-1)
        if p.shape != (n,) or not np.isfinite(p).all():
            raise RecordingError(f"{self.path}: frame {index} {what} must be {n} finite numbers, got {point!r}")
        return p

    def _write_frames(self, data: bytes) -> None:
        try:
            self._frames_file.write(data)
        except OSError as exc:
            self._error = str(exc)
            raise RecordingError(f"{self.path}: cannot write {FRAMES_NAME}: {exc}") from None
        self._bytes += len(data)
        self._dirty = True

    def _write_line(self, stream: str, entry: Mapping[str, Any]) -> None:
        try:
            line = json.dumps(jsonable(entry), allow_nan=False, separators=(",", ":"))
        except (TypeError, ValueError) as exc:
            raise RecordingError(f"{self.path}: cannot encode a {stream} entry as JSON: {exc}") from None
        with self._lock:
            self._check_writable()
            try:
                self._streams[stream].write(line + "\n")
            except OSError as exc:
                self._error = str(exc)
                raise RecordingError(f"{self.path}: cannot write {STREAM_NAMES[stream]}: {exc}") from None
            self._bytes += len(line) + 1
            self._counts[stream] += 1
            self._dirty = True
            self._last_t_s = max(self._last_t_s, float(entry["t_s"]))

    def record_axes(self, status: Any, t_s: float | None = None) -> None:
        """Append an axes snapshot (``AxesStatus`` or a mapping, e.g. ``{axis: position}``)."""
        self._write_line("axes", {"t_s": self._stamp(t_s), "status": status})

    def follow_axes(self, backend: Any) -> Callable[[], None]:
        """Record every state change of an axes backend (``backend.subscribe``).

        State changes only: sample positions during motion with ``record_axes`` or the
        ``axes=`` argument of ``record_frame``. Returns the unsubscribe function.
        """
        subscribe = getattr(backend, "subscribe", None)
        if not callable(subscribe):
            raise RecordingError(f"{self.path}: {type(backend).__name__} has no subscribe(listener)")

        def on_status(status: Any) -> None:
            try:
                self.record_axes(status)
            except RecordingError as exc:  # a listener must not raise into the backend's thread
                log.error("%s", exc)

        return subscribe(on_status)

    def record_command(self, kind: str, payload: Any = None, t_s: float | None = None) -> None:
        """Append a command sent to the axes (``kind`` e.g. ``"follow"``, ``payload`` its targets)."""
        if not isinstance(kind, str) or not kind:
            raise RecordingError(f"{self.path}: command kind must be a non-empty string, got {kind!r}")
        self._write_line("commands", {"t_s": self._stamp(t_s), "kind": kind, "payload": payload})

    def record_event(self, kind: str, message: str = "", data: Any = None, t_s: float | None = None) -> None:
        """Append an event (``kind`` e.g. ``"state"``, ``"fault"``, ``"estop"``)."""
        if not isinstance(kind, str) or not kind:
            raise RecordingError(f"{self.path}: event kind must be a non-empty string, got {kind!r}")
        self._write_line("events", {"t_s": self._stamp(t_s), "kind": kind, "message": message, "data": data})

    # -- durability ----------------------------------------------------------------------
    def flush(self) -> None:
        """Push everything to the OS and fsync it (the flusher does this every interval)."""
        with self._lock:
            if self._closed:
                return
            files = [self._frames_file, *self._streams.values()]
            try:
                for f in files:
                    f.flush()
            except OSError as exc:
                self._error = str(exc)
                raise RecordingError(f"{self.path}: cannot flush: {exc}") from None
            self._dirty = False
            fds = [f.fileno() for f in files]
        # fsync outside the lock: it can take a while and writers need not wait for it
        for fd in fds:
            with contextlib.suppress(OSError):  # closed meanwhile; close() syncs it itself
                os.fsync(fd)

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_interval_s):
            if self._dirty:
                try:
                    self.flush()
                except RecordingError as exc:
                    log.error("%s", exc)

    def status(self) -> RecorderStatus:
        """Snapshot; never raises."""
        return RecorderStatus(
            path=str(self.path),
            recording=not self._closed and not self._error,
            frames=self._counts["frames"],
            axes_samples=self._counts["axes"],
            commands=self._counts["commands"],
            events=self._counts["events"],
            bytes_written=self._bytes,
            elapsed_s=self.elapsed_s(),
            error=self._error,
        )

    def close(self) -> None:
        """Flush, close the streams and mark the manifest complete; safe to call twice."""
        if self._closed:
            return
        self._stop.set()
        self._flusher.join(timeout=5.0)
        with self._lock:
            self._closed = True
            for f in [self._frames_file, *self._streams.values()]:
                try:
                    f.flush()
                    os.fsync(f.fileno())
                    f.close()
                except OSError as exc:
                    self._error = self._error or str(exc)
        self._manifest.update(
            complete=not self._error,
            closed=_now_iso(),
            frames=self._counts["frames"],
            axes_samples=self._counts["axes"],
            commands=self._counts["commands"],
            events=self._counts["events"],
            duration_s=self._last_t_s,
            error=self._error,
        )
        try:
            _write_json_atomic(self.path / MANIFEST_NAME, self._manifest)
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot finalise the manifest: {exc}") from None

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class StreamEntry:
    """One line of a JSON-lines stream, on the recording clock."""

    t_s: float
    data: dict


def _load_manifest(path: Path) -> dict[str, Any]:
    manifest_path = path / MANIFEST_NAME
    try:
        with manifest_path.open(encoding="utf-8") as f:
            manifest = json.load(f)
    except FileNotFoundError:
        raise RecordingError(f"{path}: not a recording (no {MANIFEST_NAME})") from None
    except (OSError, ValueError) as exc:
        raise RecordingError(f"{manifest_path}: unreadable manifest ({exc}); the recording header is damaged") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise RecordingError(f"{manifest_path}: not a {FORMAT_NAME} manifest")
    version = manifest.get("version")
    if version != FORMAT_VERSION:
        raise RecordingError(
            f"{manifest_path}: format version {version!r}; this app reads version {FORMAT_VERSION} — "
            "use a matching VeniBot Twin release"
        )
    if manifest.get("record_size") != RECORD_SIZE or manifest.get("frame_shape") != list(FRAME_SHAPE):
        raise RecordingError(
            f"{manifest_path}: record size {manifest.get('record_size')} / frame shape {manifest.get('frame_shape')} "
            f"differ from this app's {RECORD_SIZE} / {list(FRAME_SHAPE)}"
        )
    return manifest


def _record_ok(record: np.void) -> bool:
    raw = record.tobytes()
    return int(record["magic"]) == RECORD_MAGIC and zlib.crc32(raw[:_CRC_SPAN]) == int(record["crc32"])


class RecordingReader:
    """Reads a recording, tolerating a torn tail (a recorder killed mid-write).

    Parameters
    ----------
    path : str or Path
        The recording folder (or any file inside it).

    Attributes
    ----------
    manifest : dict
    problems : list[str]
        What was skipped: a torn last record or line, records failing their CRC.

    Raises
    ------
    RecordingError
        If the folder is not a recording, the manifest is damaged or of another version,
        or the frame stream cannot be read.
    """

    #: How many records at the end are checked for a torn tail when opening.
    TAIL_CHECK = 64

    def __init__(self, path: str | Path):
        path = Path(path)
        if path.is_file():
            path = path.parent
        self.path = path
        self.manifest = _load_manifest(path)
        self.problems: list[str] = []
        self._frames_path = path / FRAMES_NAME
        self._records = self._map_frames()
        self._bad: set[int] = set()
        self.streams = {kind: self._read_stream(kind) for kind in STREAM_NAMES}
        self._axes_t = np.array([e.t_s for e in self.streams["axes"]], dtype=np.float64)
        self._cmd_t = np.array([e.t_s for e in self.streams["commands"]], dtype=np.float64)
        self._evt_t = np.array([e.t_s for e in self.streams["events"]], dtype=np.float64)

    def _map_frames(self) -> np.ndarray:
        try:
            size = self._frames_path.stat().st_size
        except FileNotFoundError:
            raise RecordingError(f"{self.path}: {FRAMES_NAME} is missing") from None
        except OSError as exc:
            raise RecordingError(f"{self._frames_path}: cannot read: {exc}") from None
        n, tail = divmod(size, RECORD_SIZE)
        if tail:
            self.problems.append(f"torn last frame record ({tail} of {RECORD_SIZE} bytes) ignored")
        if n == 0:
            return np.zeros(0, dtype=RECORD_DTYPE)
        try:
            records = np.memmap(self._frames_path, dtype=RECORD_DTYPE, mode="r", shape=(n,))
        except (OSError, ValueError) as exc:
            raise RecordingError(f"{self._frames_path}: cannot map the frame records: {exc}") from None
        # A crash can leave the last records zero-filled or half-written within the file
        # size: drop invalid records from the end, as far as a few seconds back.
        end = n
        while end > 0 and n - end < self.TAIL_CHECK and not _record_ok(records[end - 1]):
            end -= 1
        if end < n:
            if end == 0:
                raise RecordingError(
                    f"{self._frames_path}: the last {n - end} frame records fail their checksum and none is valid; "
                    "the file is not a recording stream or is badly damaged"
                )
            self.problems.append(f"{n - end} invalid frame record(s) at the end ignored (torn write)")
        if end > 0 and not _record_ok(records[0]):
            raise RecordingError(f"{self._frames_path}: the first frame record fails its checksum; file is damaged")
        return records[:end]

    def _read_stream(self, kind: str) -> list[StreamEntry]:
        path = self.path / STREAM_NAMES[kind]
        try:
            raw = path.read_bytes()
        except FileNotFoundError:
            self.problems.append(f"{STREAM_NAMES[kind]} is missing")
            return []
        except OSError as exc:
            raise RecordingError(f"{path}: cannot read: {exc}") from None
        lines = raw.split(b"\n")
        if lines and lines[-1] != b"":
            self.problems.append(f"torn last line of {STREAM_NAMES[kind]} ignored")
        entries: list[StreamEntry] = []
        bad = 0
        for line in lines[:-1]:
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
                t = float(obj["t_s"])
                if not math.isfinite(t):
                    raise ValueError("t_s not finite")
            except (ValueError, KeyError, TypeError):
                bad += 1
                continue
            entries.append(StreamEntry(t_s=t, data=obj))
        if bad:
            self.problems.append(f"{bad} unreadable line(s) of {STREAM_NAMES[kind]} skipped")
        entries.sort(key=lambda e: e.t_s)
        return entries

    # -- frames --------------------------------------------------------------------------
    def __len__(self) -> int:
        return int(self._records.shape[0])

    @property
    def duration_s(self) -> float:
        """Time from the recorder's start to the last record of any stream, in s."""
        last = [float(self._records["t_s"][-1])] if len(self) else []
        last += [s[-1].t_s for s in self.streams.values() if s]
        return max(last, default=0.0)

    @property
    def complete(self) -> bool:
        """Whether the recorder closed the recording (False after a crash)."""
        return bool(self.manifest.get("complete"))

    def record(self, position: int) -> np.void | None:
        """The raw record at ``position``, or ``None`` if it fails its checksum."""
        r = self._records[position]
        if not _record_ok(r):
            if position not in self._bad:
                self._bad.add(position)
                self.problems.append(f"frame record {position} fails its checksum; skipped")
            return None
        return r

    def frame(self, position: int) -> Frame | None:
        """Frame ``position`` (0-based) exactly as recorded, with the app's mask and centroid in
        ``meta`` (``"mask"``, ``"centroid_px"``) and the recording time in ``meta["t_s"]``.

        Returns ``None`` for a record that fails its checksum.
        """
        r = self.record(position)
        if r is None:
            return None
        flags = RecordFlag(int(r["flags"]))
        truth = None
        if flags & (RecordFlag.TRUTH_MASK | RecordFlag.TRUTH_CENTROID | RecordFlag.TRUTH_BASE):
            truth = GroundTruth(
                mask=np.array(r["truth_mask"]) if flags & RecordFlag.TRUTH_MASK else None,
                centroid_px=tuple(float(v) for v in r["truth_centroid_px"])
                if flags & RecordFlag.TRUTH_CENTROID
                else None,
                centroid_base_m=tuple(float(v) for v in r["truth_centroid_base_m"])
                if flags & RecordFlag.TRUTH_BASE
                else None,
            )
        meta: dict[str, Any] = {"t_s": float(r["t_s"]), "position": position}
        if flags & RecordFlag.MASK:
            meta["mask"] = np.array(r["mask"])
        if flags & RecordFlag.CENTROID:
            meta["centroid_px"] = tuple(float(v) for v in r["centroid_px"])
        return Frame(
            image=np.array(r["image"]),
            timestamp_s=float(r["timestamp_s"]),
            index=int(r["index"]),
            truth=truth,
            meta=meta,
        )

    # -- timeline ------------------------------------------------------------------------
    def axes_at(self, t_s: float) -> StreamEntry | None:
        """The axes sample nearest in time to ``t_s``, or ``None`` if none was recorded."""
        if self._axes_t.size == 0:
            return None
        i = int(np.searchsorted(self._axes_t, t_s))
        if i == self._axes_t.size or (i > 0 and t_s - self._axes_t[i - 1] <= self._axes_t[i] - t_s):
            i -= 1
        return self.streams["axes"][i]

    def command_at(self, t_s: float) -> StreamEntry | None:
        """The latest command sent at or before ``t_s`` (the one in force), or ``None``."""
        i = int(np.searchsorted(self._cmd_t, t_s, side="right"))
        return self.streams["commands"][i - 1] if i > 0 else None

    def events_between(self, t0_s: float | None, t1_s: float) -> list[StreamEntry]:
        """Events with ``t0_s < t_s <= t1_s`` (all up to ``t1_s`` when ``t0_s`` is None)."""
        lo = 0 if t0_s is None else int(np.searchsorted(self._evt_t, t0_s, side="right"))
        hi = int(np.searchsorted(self._evt_t, t1_s, side="right"))
        return self.streams["events"][lo:hi]

    def attach_timeline(self, frame: Frame, previous_t_s: float | None) -> Frame:
        """Add the nearest axes state, the command in force and new events to ``frame.meta``."""
        t = frame.meta["t_s"]
        axes = self.axes_at(t)
        command = self.command_at(t)
        frame.meta["axes"] = None if axes is None else axes.data.get("status")
        frame.meta["axes_t_s"] = None if axes is None else axes.t_s
        frame.meta["command"] = None if command is None else command.data
        frame.meta["events"] = [e.data for e in self.events_between(previous_t_s, t)]
        return frame

    def timeline(self) -> Iterator[Frame]:
        """Every valid frame in order, each with the timeline attached (see ``attach_timeline``)."""
        previous = None
        for position in range(len(self)):
            frame = self.frame(position)
            if frame is None:
                continue
            yield self.attach_timeline(frame, previous)
            previous = frame.meta["t_s"]

    def verify(self) -> int:
        """Check every record's checksum; returns how many fail (also listed in ``problems``)."""
        return sum(1 for i in range(len(self)) if self.record(i) is None)

    def close(self) -> None:
        """Release the memory map."""
        mm = getattr(self._records, "_mmap", None)
        self._records = np.zeros(0, dtype=RECORD_DTYPE)
        if mm is not None:
            with contextlib.suppress(BufferError, ValueError):  # a view still refers to it: GC closes it
                mm.close()


@dataclass(frozen=True, slots=True)
class RecordingInfo:
    """Summary of a recording, for ``venibot recordings list``."""

    path: str
    created: str
    frames: int
    duration_s: float
    complete: bool
    source_uri: str
    problems: tuple[str, ...] = ()


def summarize(path: str | Path) -> RecordingInfo:
    """Summary of one recording (reads the manifest and the stream sizes)."""
    reader = RecordingReader(path)
    try:
        return RecordingInfo(
            path=str(reader.path),
            created=str(reader.manifest.get("created", "")),
            frames=len(reader),
            duration_s=reader.duration_s,
            complete=reader.complete,
            source_uri=str(reader.manifest.get("source_uri", "")),
            problems=tuple(reader.problems),
        )
    finally:
        reader.close()


def list_recordings(root: str | Path) -> list[RecordingInfo]:
    """Recordings in ``root`` and its direct sub-folders, oldest first.

    A damaged recording is listed with its problem instead of being skipped.

    Raises
    ------
    RecordingError
        If ``root`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise RecordingError(f"{root}: not a folder; give the folder that holds the recordings")
    candidates = [root] if (root / MANIFEST_NAME).is_file() else []
    candidates += sorted(p for p in root.iterdir() if p.is_dir() and (p / MANIFEST_NAME).is_file())
    infos = []
    for path in candidates:
        try:
            infos.append(summarize(path))
        except RecordingError as exc:
            infos.append(RecordingInfo(str(path), "", 0, 0.0, False, "", (str(exc),)))
    return sorted(infos, key=lambda i: (i.created, i.path))


# --------------------------------------------------------------------------------------------
# Replay as a frame source
# --------------------------------------------------------------------------------------------


class _RecordingFrameReader(FrameReader):
    def __init__(self, path: Path):
        try:
            self.reader = RecordingReader(path)
        except RecordingError as exc:
            raise SourceError(str(exc)) from None
        if len(self.reader) == 0:
            self.reader.close()
            raise SourceError(f"{path}: the recording holds no frames")

    def __len__(self) -> int:
        return len(self.reader)

    def get(self, index: int) -> RawItem | None:
        if index >= len(self.reader):
            return None
        frame = self.reader.frame(index)
        if frame is None:  # a damaged record in the middle: skipped, never replayed
            return RawItem(image=None, meta={"damaged": self.reader.problems[-1] if self.reader.problems else ""})
        previous = float(self.reader._records["t_s"][index - 1]) if index > 0 else None
        frame = self.reader.attach_timeline(frame, previous)
        return RawItem(
            image=frame.image,
            timestamp_s=frame.timestamp_s,
            truth=frame.truth,
            meta=frame.meta,
            media_s=frame.meta["t_s"],
            index=frame.index,
        )

    def close(self) -> None:
        self.reader.close()


class RecordingSource(ReplaySource):
    """Replays a recording at its recorded pace (or ``fps``), frames exactly as recorded.

    Each frame's ``meta`` carries ``t_s`` (recording clock), ``position`` (in the file),
    ``axes`` (the axes sample nearest in time, as recorded), ``command`` (the command in
    force), ``events`` (events since the previous frame), and the app's ``mask`` and
    ``centroid_px`` when they were recorded.
    """

    def __init__(self, path: str | Path, **options: Any):
        """``options``: :class:`ReplaySource`'s (``fps``, ``loop``, ``paused``, ``keep_doubtful``)."""
        path = Path(path)
        super().__init__(str(path), lambda: _RecordingFrameReader(path), **options)

    @property
    def reader(self) -> RecordingReader | None:
        """The underlying reader (streams, manifest), while open."""
        return self._reader.reader if isinstance(self._reader, _RecordingFrameReader) else None
