"""``venibot dataset``: simulate, make phantoms, import, inspect vein-segmentation datasets; draw the contact sheet."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("dataset", help="simulate / import / inspect vein-segmentation datasets")
    sub = p.add_subparsers(dest="dataset_command", metavar="VERB", required=True)

    s = sub.add_parser("simulate", help="simulate a forearm dataset (.npz: frames, masks, volunteer, labeled)")
    s.add_argument("--out", required=True, help="output .npz file")
    s.add_argument("--volunteers", type=int, default=40, help="simulated volunteers (default 40)")
    s.add_argument("--frames", type=int, default=30, help="frames per volunteer (default 30)")
    s.add_argument("--labeled", type=int, default=10, help="the first N volunteers are labeled (default 10)")
    s.add_argument("--seed", type=int, default=0, help="population seed (default 0)")
    s.add_argument(
        "--min-lumen-mm",
        type=float,
        default=0.0,
        help="thinnest open lumen labeled as a vein, full height in mm (default 0: every lumen "
        "the probe resolves, 0.54 mm for the ST-1C; 0.8 = a 21G needle)",
    )
    s.add_argument(
        "--population",
        choices=("forearm", "flat-deep"),
        default="forearm",
        help="volunteers: 'forearm' (default) or 'flat-deep' (flat veins 7-12 mm deep under low gain, the hard case)",
    )
    s.add_argument("--no-progress", action="store_true", help="no progress bar")
    s.set_defaults(func=_simulate)

    h = sub.add_parser(
        "phantom", help="generic randomised vein phantoms (domain randomisation for training), all labeled"
    )
    h.add_argument("--out", required=True, help="output .npz file")
    h.add_argument("--frames", type=int, default=3000, help="frames (default 3000)")
    h.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    h.add_argument(
        "--lumen-fill",
        type=float,
        default=0.0,
        help="share of veins whose lumen is filled with clutter, 5-25 dB under the tissue (default 0: anechoic)",
    )
    h.add_argument("--no-progress", action="store_true", help="no progress bar")
    h.set_defaults(func=_phantom)

    i = sub.add_parser(
        "import",
        help="convert a folder VOLUNTEER/NAME.png [+ NAME_mask.png] (also .tif stacks, .dcm, .mat) to a dataset",
    )
    i.add_argument("folder", help="folder with one sub-folder per volunteer")
    i.add_argument("--out", required=True, help="output .npz file")
    i.add_argument(
        "--mask-label",
        type=int,
        default=None,
        help="the vein's value where masks are label maps of several structures (default: any non-zero label)",
    )
    i.add_argument(
        "--envelope-db",
        type=float,
        default=None,
        help="the frames are linear envelope amplitudes: log-compress them with this dynamic range in dB",
    )
    i.add_argument(
        "--rf",
        action="store_true",
        help="the frames are RF samples, one scan line a column: take their envelope, then log-compress "
        "(--envelope-db, 60 dB by default)",
    )
    i.add_argument(
        "--roi",
        default=None,
        metavar="X0,Y0,X1,Y1",
        help="keep only this region of every frame and mask, in pixels (the picture of a grabbed scanner screen)",
    )
    i.add_argument("--no-progress", action="store_true", help="no progress bar")
    i.set_defaults(func=_import)

    n = sub.add_parser("info", help="validate a dataset file and print its counts (JSON)")
    n.add_argument("path")
    n.set_defaults(func=_info)

    c = sub.add_parser("contact-sheet", help="draw simulated frames per condition with mask contours (PNG)")
    c.add_argument("--out", default="docs/contact_sheet.png", help="output PNG (default docs/contact_sheet.png)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--columns", type=int, default=4, help="volunteers per condition (default 4)")
    c.set_defaults(func=_contact_sheet)


def _simulate(args: argparse.Namespace) -> int:
    import math

    from app.errors import ConfigError
    from app.imaging.dataset import simulate_dataset

    if args.volunteers < 1 or args.frames < 1 or not 0 <= args.labeled <= args.volunteers:
        raise ConfigError(
            f"need --volunteers >= 1, --frames >= 1 and 0 <= --labeled <= --volunteers; got "
            f"{args.volunteers}, {args.frames}, {args.labeled}"
        )
    if not (math.isfinite(args.min_lumen_mm) and args.min_lumen_mm >= 0):
        raise ConfigError(f"--min-lumen-mm must be a number >= 0 (mm), got {args.min_lumen_mm}")
    show = not args.no_progress and sys.stderr.isatty()
    path = simulate_dataset(
        args.out,
        volunteers=args.volunteers,
        frames=args.frames,
        labeled=args.labeled,
        seed=args.seed,
        progress=show,
        min_lumen_mm=args.min_lumen_mm,
        population=args.population,
    )
    print(f"wrote {path}: {args.volunteers * args.frames} frames, {args.labeled} labeled volunteers")
    return 0


def _phantom(args: argparse.Namespace) -> int:
    from app.errors import ConfigError
    from app.imaging.phantom import phantom_dataset

    if args.frames < 1:
        raise ConfigError(f"need --frames >= 1, got {args.frames}")
    if not 0.0 <= args.lumen_fill <= 1.0:
        raise ConfigError(f"need 0 <= --lumen-fill <= 1, got {args.lumen_fill}")
    show = not args.no_progress and sys.stderr.isatty()
    path = phantom_dataset(args.out, frames=args.frames, seed=args.seed, progress=show, lumen_fill=args.lumen_fill)
    print(f"wrote {path}: {args.frames} labeled phantom frames")
    return 0


def _import(args: argparse.Namespace) -> int:
    from app.imaging.dataset import import_folder, load_dataset

    show = not args.no_progress and sys.stderr.isatty()
    path = import_folder(
        args.folder,
        args.out,
        progress=show,
        mask_label=args.mask_label,
        envelope_db=args.envelope_db,
        rf=args.rf,
        roi=args.roi,
    )
    ds = load_dataset(path)
    print(f"wrote {path}: {len(ds)} frames, {int(ds.labeled.sum())} labeled, {len(ds.volunteer_names)} volunteers")
    return 0


def _info(args: argparse.Namespace) -> int:
    from app.imaging.dataset import load_dataset

    print(json.dumps(load_dataset(args.path).summary(), indent=2))
    return 0


def _contact_sheet(args: argparse.Namespace) -> int:
    from app.imaging.contact_sheet import write_contact_sheet

    path = write_contact_sheet(args.out, seed=args.seed, columns=args.columns)
    print(f"wrote {path}")
    return 0
