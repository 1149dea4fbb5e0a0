"""The ``venibot`` command line: argument parsing -> core call -> print / exit code.

Every module in this package that defines ``register(subparsers)`` is a sub-command;
``register`` adds its parser and sets ``func`` (called with the parsed namespace, returns
an exit code). Modules import heavy dependencies (torch, pinocchio) inside ``func`` so
``venibot --help`` stays fast.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import pkgutil
import signal
import sys
import threading

from app import __version__
from app.errors import VenibotError

#: Exit code for a VenibotError (bad input, fault, unreachable target).
EXIT_ERROR = 2
#: Exit code for an interrupted command (Ctrl-C or SIGTERM); the axes were quick-stopped.
EXIT_INTERRUPTED = 130
#: Exit code when stdout was closed by its reader (as a shell reports SIGPIPE).
EXIT_BROKEN_PIPE = 141
#: What a ``--source`` (or source ``URI``) argument may be; kept here so ``--help`` imports no imaging code.
SOURCE_HELP = (
    "frame source: sim:[?seed=N...]; a file: .npz, .npy, a video (.mp4, .avi, ...), MetaImage or NRRD (.mha, "
    ".mhd, .nrrd, .nhdr), NIfTI (.nii, .nii.gz), MATLAB .mat, HDF5 (.h5, .hdf5), DICOM (.dcm), an image or "
    "multi-page TIFF (.png, .tif, ...); a folder of images, of one DICOM series, or a recording; "
    "igtl://HOST[:PORT][?device=NAME]; camera:N. Files take ?fps=F (0: at once), ?loop=1, ?mask_label=N "
    "(the vein's value in label-map masks) and ?envelope_db=D (frames of linear envelope amplitude, "
    "log-compressed with D dB; ?rf=1 for RF samples, one scan line a column) and ?pixel_spacing_mm=R[,C] "
    "(the pixel size in mm where the file does not say it); .mat and NIfTI "
    "files ?layout=hwn (rows first), DICOM ?crop=0 (keep the scanner's whole frame). Files, camera:N and "
    "igtl:// take ?roi=X0,Y0,X1,Y1 (keep only that region in pixels, e.g. a grabbed scanner screen's "
    "picture; masks and centroids are put back on the whole frame)"
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="venibot", description="VeniBot Twin: digital twin of the VeniBot robot.")
    parser.add_argument("--version", action="version", version=f"venibot {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv for debug)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(subparsers)
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be: a command stops the same clean way (axes
    quick-stopped, recordings closed, emulated drives' report written)."""


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """Handle SIGTERM as Ctrl-C while a command runs; restores the previous handler.

    A shell starts background jobs with SIGINT ignored, and a supervisor stops a
    process with SIGTERM: either way a long command (``record``, ``axes emulate``) must
    still end cleanly. A SIGTERM the parent chose to ignore stays ignored.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def terminate(signum, frame):
        raise Terminated

    previous = signal.getsignal(signal.SIGTERM)
    if previous is signal.SIG_IGN:
        yield
        return
    signal.signal(signal.SIGTERM, terminate)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_ERROR
    try:
        with _sigterm_as_interrupt():
            return int(args.func(args) or 0)
    except VenibotError as exc:
        print(f"venibot {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt as exc:
        how = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"
        print(f"venibot {args.command}: {how}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # The reader (e.g. `| head`) went away: the command itself finished; say nothing more.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
