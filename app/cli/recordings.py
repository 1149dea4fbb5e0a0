"""``venibot recordings``: list, show, replay and export session recordings.

``list [DIR]`` lists the recordings in ``DIR`` (default ``./recordings``); ``show PATH``
prints a recording's manifest, streams and any damage; ``replay PATH`` prints its
timeline, one line per frame with the axis state nearest in time and the command in
force (``--fps 0`` as fast as possible, the default; ``--fps`` omitted with
``--realtime`` at the recorded pace); ``export PATH --out FILE.npz`` writes the frames
and masks in the ``.npz`` layout the file source and the segmentation tools read.
"""

from __future__ import annotations

import argparse
import json

DEFAULT_DIR = "recordings"


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("recordings", help="list, show, replay or export session recordings")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)

    ls = verbs.add_parser("list", help="list the recordings in a folder")
    ls.add_argument("dir", nargs="?", default=DEFAULT_DIR, help=f"folder (default ./{DEFAULT_DIR})")
    ls.add_argument("--json", action="store_true")
    ls.set_defaults(func=run_list)

    show = verbs.add_parser("show", help="manifest, stream sizes and damage of one recording")
    show.add_argument("path")
    show.add_argument("--verify", action="store_true", help="check every frame record's checksum")
    show.add_argument("--json", action="store_true")
    show.set_defaults(func=run_show)

    replay = verbs.add_parser("replay", help="print the timeline: frames with axis states and commands")
    replay.add_argument("path")
    replay.add_argument("--fps", type=float, default=0.0, help="replay rate (default 0: as fast as possible)")
    replay.add_argument("--realtime", action="store_true", help="replay at the recorded pace (ignores --fps)")
    replay.add_argument("--limit", type=int, help="stop after N frames")
    replay.add_argument("--json", action="store_true", help="one JSON object per frame")
    replay.set_defaults(func=run_replay)

    export = verbs.add_parser("export", help="write frames, masks and timestamps to an .npz")
    export.add_argument("path")
    export.add_argument("--out", required=True, help="FILE.npz to write")
    export.set_defaults(func=run_export)


def run_list(args: argparse.Namespace) -> int:
    from app.imaging.recording import list_recordings

    infos = list_recordings(args.dir)
    if args.json:
        print(json.dumps([{**_info_dict(i)} for i in infos], indent=2))
        return 0
    if not infos:
        print(f"no recordings in {args.dir}")
        return 0
    print(f"{'path':<40} {'created':<30} {'frames':>7} {'seconds':>8} complete  source")
    for i in infos:
        print(f"{i.path:<40} {i.created:<30} {i.frames:>7} {i.duration_s:>8.1f} {str(i.complete):<9} {i.source_uri}")
        for problem in i.problems:
            print(f"    ! {problem}")
    return 0


def _info_dict(info) -> dict:
    return {
        "path": info.path,
        "created": info.created,
        "frames": info.frames,
        "duration_s": info.duration_s,
        "complete": info.complete,
        "source_uri": info.source_uri,
        "problems": list(info.problems),
    }


def run_show(args: argparse.Namespace) -> int:
    from app.imaging.recording import RecordingReader

    reader = RecordingReader(args.path)
    try:
        bad = reader.verify() if args.verify else None
        report = {
            "path": str(reader.path),
            "manifest": {k: v for k, v in reader.manifest.items() if k != "record_fields"},
            "frames": len(reader),
            "duration_s": reader.duration_s,
            "streams": {k: len(v) for k, v in reader.streams.items()},
            "complete": reader.complete,
            "bad_records": bad,
            "problems": reader.problems,
        }
    finally:
        reader.close()
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for key, value in report.items():
            print(f"{key}: {value}")
    return 0


def _axes_positions(axes) -> dict | None:
    """Axis positions from a recorded axes sample (an AxesStatus dict or a plain mapping)."""
    if not isinstance(axes, dict):
        return None
    inner = axes.get("axes", axes)
    if not isinstance(inner, dict):
        return None
    out = {}
    for k, v in inner.items():
        out[k] = v.get("position") if isinstance(v, dict) else v
    return out


def run_replay(args: argparse.Namespace) -> int:
    from app.errors import RecordingError
    from app.imaging.recording import RecordingSource

    if args.limit is not None and args.limit < 1:
        raise RecordingError(f"--limit must be >= 1, got {args.limit}")
    src = RecordingSource(args.path, fps=None if args.realtime else args.fps)
    count = 0
    with src:
        for frame in src:
            meta = frame.meta
            row = {
                "position": meta["position"],
                "t_s": round(meta["t_s"], 4),
                "index": frame.index,
                "timestamp_s": frame.timestamp_s,
                "truth_centroid_px": None if frame.truth is None else frame.truth.centroid_px,
                "centroid_px": meta.get("centroid_px"),
                "axes": _axes_positions(meta.get("axes")),
                "command": None if meta.get("command") is None else meta["command"].get("kind"),
                "events": [e.get("kind") for e in meta.get("events", [])],
            }
            if args.json:
                print(json.dumps(row))
            else:
                print(
                    f"#{row['position']:<6} t={row['t_s']:9.3f}s idx={row['index']:<6} "
                    f"truth={row['truth_centroid_px']} est={row['centroid_px']} axes={row['axes']} "
                    f"cmd={row['command']} events={row['events']}"
                )
            count += 1
            if args.limit is not None and count >= args.limit:
                break
        status = src.status()
    if not args.json:
        print(f"{count} frames replayed; {status.message}")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from app.errors import RecordingError
    from app.imaging.recording import RecordingReader

    out = Path(args.out)
    if out.suffix != ".npz":
        raise RecordingError(f"{out}: the export file must end in .npz")
    reader = RecordingReader(args.path)
    try:
        frames = [f for f in (reader.frame(i) for i in range(len(reader))) if f is not None]
    finally:
        reader.close()
    if not frames:
        raise RecordingError(f"{args.path}: no valid frames to export")
    masks = np.stack(
        [f.truth.mask if f.truth is not None and f.truth.mask is not None else np.zeros_like(f.image) for f in frames]
    )
    labeled = np.array([f.truth is not None and f.truth.mask is not None for f in frames])
    np.savez_compressed(
        out,
        frames=np.stack([f.image for f in frames]),
        masks=masks,
        labeled=labeled,
        timestamps_s=np.array([f.meta["t_s"] for f in frames]),
        index=np.array([f.index for f in frames]),
    )
    print(json.dumps({"out": str(out), "frames": len(frames), "labeled": int(labeled.sum())}))
    return 0
