"""The ``venibot`` command line: argument parsing -> core call -> print / exit code.

Every module in this package that defines ``register(subparsers)`` is a sub-command;
``register`` adds its parser and sets ``func`` (called with the parsed namespace, returns
an exit code). Modules import heavy dependencies (torch, pinocchio) inside ``func`` so
``venibot --help`` stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import sys

from app import __version__
from app.errors import VenibotError

#: Exit code for a VenibotError (bad input, fault, unreachable target).
EXIT_ERROR = 2
#: Exit code for an interrupted command (Ctrl-C); the axes were quick-stopped.
EXIT_INTERRUPTED = 130
#: Exit code when stdout was closed by its reader (as a shell reports SIGPIPE).
EXIT_BROKEN_PIPE = 141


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
        return int(args.func(args) or 0)
    except VenibotError as exc:
        print(f"venibot {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"venibot {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # The reader (e.g. `| head`) went away: the command itself finished; say nothing more.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
