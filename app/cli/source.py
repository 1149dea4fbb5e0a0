"""``venibot source``: probe a frame source, or publish it to an OpenIGTLink viewer.

``venibot source probe URI`` opens any source (``sim:``, a file, a folder, a recording,
``igtl://HOST:PORT[?device=NAME]``, ``camera:N``), reads a few frames within a timeout and
prints its status; for ``igtl://`` it lists the device names received, the usual cause of
"no image" being a device-name mismatch. ``venibot source publish URI`` serves the frames
(and ground-truth masks) as PLUS does, for 3D Slicer to connect to.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from app.cli import SOURCE_HELP


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("source", help="probe a frame source or publish it over OpenIGTLink")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)

    probe = verbs.add_parser("probe", help="open a source, read a few frames, print its status")
    probe.add_argument("uri", help=SOURCE_HELP)
    probe.add_argument("--frames", type=int, default=5, help="frames to read (default 5)")
    probe.add_argument("--timeout", type=float, default=5.0, help="overall time limit in s (default 5)")
    probe.add_argument("--json", action="store_true", help="print JSON")
    probe.set_defaults(func=run_probe)

    pub = verbs.add_parser("publish", help="serve a source's frames and masks to OpenIGTLink clients (3D Slicer)")
    pub.add_argument("uri", help="the frame source to publish")
    pub.add_argument("--port", type=int, default=18944, help="port to serve on / connect to (default 18944)")
    pub.add_argument("--host", default="127.0.0.1", help="interface to serve on, or server to connect to")
    pub.add_argument("--mode", choices=("server", "client"), default="server", help="serve (default) or connect")
    pub.add_argument("--frames", type=int, help="stop after N frames")
    pub.add_argument("--seconds", type=float, help="stop after S seconds")
    pub.add_argument("--wait-client", type=float, default=0.0, help="wait up to S s for a client before starting")
    pub.set_defaults(func=run_publish)


def _read_some(src, frames: int, timeout_s: float) -> tuple[list, list[str]]:
    from app.errors import SourceTimeoutError

    got, notes = [], []
    deadline = time.monotonic() + timeout_s
    while len(got) < frames:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        try:
            frame = src.read(min(remaining, 1.0))
        except SourceTimeoutError as exc:
            if not notes or notes[-1] != str(exc):
                notes.append(str(exc))
            continue
        if frame is None:
            break
        got.append(frame)
    return got, notes


def run_probe(args: argparse.Namespace) -> int:
    from app.errors import SourceError
    from app.imaging.sources import make_source

    if args.frames < 1 or not args.timeout > 0:
        raise SourceError(f"--frames must be >= 1 and --timeout > 0, got {args.frames} and {args.timeout}")
    src = make_source(args.uri)
    t0 = time.monotonic()
    try:
        src.open()
        frames, notes = _read_some(src, args.frames, args.timeout)
        elapsed = time.monotonic() - t0
        status = src.status()
        devices = src.devices_seen() if hasattr(src, "devices_seen") else None
    finally:
        src.close()
    report = {
        "uri": args.uri,
        "source": type(src).__name__,
        "state": status.state.value,
        "message": status.message,
        "frames_read": len(frames),
        "seconds": round(elapsed, 3),
        "fps": round(len(frames) / elapsed, 2) if frames and elapsed > 0 else 0.0,
        "shape": list(frames[0].image.shape) if frames else None,
        "dtype": str(frames[0].image.dtype) if frames else None,
        "has_truth": bool(frames and frames[0].truth is not None),
        "meta_keys": sorted(frames[0].meta) if frames else [],
    }
    if devices is not None:
        report["devices_seen"] = devices
        report["active_device"] = getattr(src, "active_device", None)
    if notes:
        report["notes"] = notes
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for key, value in report.items():
            print(f"{key}: {value}")
    if not frames:
        raise SourceError(f"{args.uri}: no frame within {args.timeout:g} s ({status.state.value}): {status.message}")
    return 0


def run_publish(args: argparse.Namespace) -> int:
    from app.errors import SourceError, SourceTimeoutError
    from app.imaging.igtl import IgtlPublisher
    from app.imaging.sources import open_source

    if args.frames is not None and args.frames < 1:
        raise SourceError(f"--frames must be >= 1, got {args.frames}")
    if args.seconds is not None and not args.seconds > 0:
        raise SourceError(f"--seconds must be > 0, got {args.seconds}")
    sent = 0
    t0 = time.monotonic()
    with IgtlPublisher(port=args.port, host=args.host, mode=args.mode) as pub:
        print(f"publishing {args.uri} ({pub.status().message or args.mode})", file=sys.stderr, flush=True)
        if args.wait_client > 0 and not pub.wait_for_clients(1, args.wait_client):
            print(f"no client within {args.wait_client:g} s; publishing anyway", file=sys.stderr)
        with open_source(args.uri) as src:
            while args.frames is None or sent < args.frames:
                if args.seconds is not None and time.monotonic() - t0 >= args.seconds:
                    break
                try:
                    frame = src.read(1.0)
                except SourceTimeoutError:
                    continue
                if frame is None:
                    break
                pub.publish_frame(frame)
                sent += 1
        pub.flush(2.0)
        status = pub.status()
    print(
        json.dumps(
            {
                "frames": sent,
                "clients": status.clients,
                "messages_queued": status.messages_queued,
                "messages_dropped": status.messages_dropped,
                "bytes_sent": status.bytes_sent,
            }
        )
    )
    return 0
