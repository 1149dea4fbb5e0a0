"""``venibot bench``: run the benchmark suites and print a table or JSON."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("bench", help="measure speed and memory against the project's targets")
    p.add_argument("--suite", action="append", help="run only this suite (repeatable); default: all")
    p.add_argument("--list", action="store_true", help="list the suites and exit")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from app.bench import suites
    from app.errors import ConfigError

    available = suites()
    if args.list:
        for name, module in available.items():
            print(f"{name}: {(module.__doc__ or '').strip().splitlines()[0] if module.__doc__ else ''}")
        return 0
    chosen = args.suite or list(available)
    unknown = [s for s in chosen if s not in available]
    if unknown:
        raise ConfigError(f"unknown bench suite(s) {unknown}; available: {sorted(available)}")
    results = []
    for name in chosen:
        print(f"bench: running {name} ...", file=sys.stderr, flush=True)
        results.extend(available[name].run(quick=args.quick))
    if args.json:
        print(json.dumps([m.to_dict() for m in results], indent=2))
    else:
        print(f"{'suite':<14} {'measurement':<44} {'value':>12} {'unit':<8} {'target':>10}  ok")
        for m in results:
            target = "" if m.target is None else f"{'<=' if m.lower_is_better else '>='}{m.target:g}"
            ok = {True: "yes", False: "NO", None: ""}[m.passed]
            print(f"{m.suite:<14} {m.name:<44} {m.value:>12.4g} {m.unit:<8} {target:>10}  {ok}")
    return 1 if any(m.passed is False for m in results) else 0
