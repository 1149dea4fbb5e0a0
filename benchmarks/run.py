"""Run every ``venibot bench`` suite and save the JSON under ``benchmarks/results/``.

Usage: ``python benchmarks/run.py [--quick] [--suite NAME ...]``
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

from app.bench import suites


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--suite", action="append")
    args = parser.parse_args()
    available = suites()
    chosen = args.suite or list(available)
    results = []
    for name in chosen:
        print(f"running {name} ...", file=sys.stderr, flush=True)
        results.extend(m.to_dict() for m in available[name].run(quick=args.quick))
    out_dir = Path(__file__).parent / "results"
    out_dir.mkdir(exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = out_dir / f"bench-{stamp}.json"
    machine = {"platform": platform.platform(), "python": platform.python_version(), "processor": platform.processor()}
    out.write_text(json.dumps({"machine": machine, "quick": args.quick, "results": results}, indent=2))
    print(out)
    return 1 if any(r["passed"] is False for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
