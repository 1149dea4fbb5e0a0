"""``venibot record``: record a frame source into a session recording.

``venibot record --source URI [--out DIR] [--frames N | --seconds S]`` writes every frame
(with its ground-truth mask and centroid when the source has them) and the source's
state changes as events, in the folder format of ``docs/recording-format.md``. Without
``--frames``/``--seconds`` it records until the source ends, Ctrl-C or SIGTERM; either way the
recording is closed cleanly, and a crash loses at most the last half second.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from app.cli import SOURCE_HELP


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("record", help="record a frame source into a session recording folder")
    p.add_argument("--source", required=True, help=SOURCE_HELP)
    p.add_argument(
        "--out",
        help="recording folder to create (must not exist or be empty); default recordings/YYYYmmdd-HHMMSS",
    )
    p.add_argument("--frames", type=int, help="stop after N frames")
    p.add_argument("--seconds", type=float, help="stop after S seconds")
    p.add_argument("--notes", default="", help="free text stored in the manifest")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from app.errors import RecordingError, SourceTimeoutError
    from app.imaging.recording import SessionRecorder
    from app.imaging.sources import make_source

    if args.frames is not None and args.frames < 1:
        raise RecordingError(f"--frames must be >= 1, got {args.frames}")
    if args.seconds is not None and not args.seconds > 0:
        raise RecordingError(f"--seconds must be > 0, got {args.seconds}")
    out = args.out or f"recordings/{time.strftime('%Y%m%d-%H%M%S')}"
    src = make_source(args.source)
    recorder = SessionRecorder(out, source_uri=args.source, notes=args.notes)
    count = 0
    last_state = None

    def note_state() -> None:
        # the source's state changes (connecting, streaming, ended) go on the same timeline
        nonlocal last_state
        status = src.status()
        if status.state is not last_state:
            last_state = status.state
            recorder.record_event("source", status.message, {"state": status.state.value})

    try:
        src.open()
        recorder.record_event("start", f"recording {args.source}")
        t0 = time.monotonic()
        while args.frames is None or count < args.frames:
            note_state()
            if args.seconds is not None and time.monotonic() - t0 >= args.seconds:
                break
            try:
                frame = src.read(1.0)
            except SourceTimeoutError as exc:
                recorder.record_event("timeout", str(exc))
                continue
            if frame is None:
                note_state()
                break
            recorder.record_frame(frame)
            count += 1
        recorder.record_event("stop", f"{count} frames")
    finally:
        src.close()
        recorder.close()
    status = recorder.status()
    print(json.dumps({"out": str(recorder.path), "frames": count, "bytes": status.bytes_written}))
    print(f"recorded {count} frames to {recorder.path}", file=sys.stderr)
    return 0
