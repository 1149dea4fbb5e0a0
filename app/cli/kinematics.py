"""``venibot kinematics``: forward kinematics, pixel mapping and puncture IK, printed as JSON.

Verbs::

    venibot kinematics info                                   # needle column, reachable rows, pixel pitch
    venibot kinematics fk 1=50 2=60 3=50 4=0 5=10 6=20 [--frame needle_tip ...]
    venibot kinematics pixel COL ROW 1=50 2=60 3=50 4=0        # pixel -> base frame (mm)
    venibot kinematics ik COL ROW 1=50 2=60 3=50 4=0 [--correct-lateral]

Axes not given take their home position from ``axes.toml`` (the JSON says which). An
unreachable centroid exits with code 2 and a line giving the cause.
"""

from __future__ import annotations

import argparse
import json
import math


def _assignment(text: str) -> tuple[int, float]:
    """Parse ``AXIS=POS`` (mm, or deg for axis 4)."""
    axis_text, sep, value_text = text.partition("=")
    try:
        axis, value = int(axis_text), float(value_text)
    except ValueError:
        axis, value = 0, math.nan
    if not sep or not 1 <= axis <= 6 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} must be AXIS=POSITION with AXIS 1–6 and a finite number, e.g. 5=10")
    return axis, value


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("kinematics", help="FK, pixel -> base mapping and puncture IK (JSON)")
    p.add_argument("--urdf", default=None, help="URDF (default: robot_model/venibot.urdf)")
    p.add_argument("--probe", default=None, help="probe calibration (default: resources/probe.toml)")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    verbs.add_parser("info", help="needle column, reachable rows and depths, pixel pitch")
    fk = verbs.add_parser("fk", help="pose of every frame (or --frame) at AXIS=POS ...")
    fk.add_argument("positions", nargs="*", type=_assignment, metavar="AXIS=POS")
    fk.add_argument("--frame", action="append", help="only this frame (repeatable)")
    for name, text in (("pixel", "pixel (col, row) -> base frame, mm"), ("ik", "puncture IK for a centroid")):
        v = verbs.add_parser(name, help=text)
        v.add_argument("col", type=_number, help="centroid column (x), px")
        v.add_argument("row", type=_number, help="centroid row (y), px")
        v.add_argument("positions", nargs="*", type=_assignment, metavar="AXIS=POS", help="pose of axes 1–4")
        if name == "ik":
            v.add_argument("--correct-lateral", action="store_true", help="move axes 1/3 onto an off-plane centroid")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from app.kinematics import Kinematics

    kin = Kinematics.load(urdf_path=args.urdf, probe_path=args.probe)
    given = dict(getattr(args, "positions", []) or [])
    home = kin.robot.home_positions()
    positions = {**home, **given}
    defaulted = sorted(set(home) - set(given))
    if args.verb == "info":
        first, last = kin.reachable_rows()
        cal = kin.probe
        depth = lambda row: float(kin.pixel_to_probe_mm(kin.needle_column_px(), row)[2])  # noqa: E731
        out = {
            "image_px": [cal.width_px, cal.height_px],
            "mm_per_px": [cal.mm_per_px_x, cal.mm_per_px_y],
            "needle_column_px": kin.needle_column_px(),
            "reachable_rows_px": [first, last],
            "reachable_depth_mm": [depth(first), depth(last)],
            "lateral_tolerance_mm": kin.lateral_tolerance_mm,
        }
    elif args.verb == "fk":
        poses = kin.fk(positions)
        frames = args.frame or [k.removeprefix("base_T_") for k in poses]
        for frame in frames:
            kin.robot.frame_id(frame)  # unknown names raise KinematicsError
        out = {
            "positions": {str(a): v for a, v in positions.items()},
            "defaulted_to_home": defaulted,
            "frames": {
                f: {
                    "translation_mm": (poses[f"base_T_{f}"][:3, 3] * 1e3).tolist(),
                    "base_T_frame": poses[f"base_T_{f}"].tolist(),
                }
                for f in frames
            },
        }
    elif args.verb == "pixel":
        out = {
            "pixel": [args.col, args.row],
            "probe_face_mm": kin.pixel_to_probe_mm(args.col, args.row).tolist(),
            "base_mm": kin.pixel_to_base_mm(args.col, args.row, positions).tolist(),
            "defaulted_to_home": [a for a in defaulted if a <= 4],
        }
    else:
        sol = kin.solve_puncture((args.col, args.row), positions, correct_lateral=args.correct_lateral)
        out = {**sol.to_dict(), "defaulted_to_home": [a for a in defaulted if a <= 4]}
    print(json.dumps(out, indent=2))
    return 0
