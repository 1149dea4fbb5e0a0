"""``python -m app.segmentation.prepare WEIGHTS --cache DIR ...``: build and record an engine.

Run by :class:`~app.segmentation.inference.Segmenter` on the first start with a weights
file, so that the verification, the export, the quantisation and the eager fp32 reference
(all of which need torch) happen in a process whose memory is returned when it exits; the
segmenter then opens the recorded engine without torch (:mod:`app.segmentation.engines`).
Exit 0 when the records are written, 3 when the back-end built has none (torch), 2 with
the error on stderr.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np

from app.errors import VenibotError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m app.segmentation.prepare", description=__doc__.splitlines()[0])
    parser.add_argument("weights", type=Path)
    parser.add_argument("--cache", type=Path, required=True)
    parser.add_argument("--backend", default="auto")
    parser.add_argument("--role")
    parser.add_argument("--field-of-view")
    parser.add_argument("--threads", type=int)
    parser.add_argument("--uncertainty", action="store_true")
    parser.add_argument("--calibration", type=Path, help="raw calibration frames (N, H, W), .npy")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s", stream=sys.stderr)

    from app.segmentation import runtime
    from app.segmentation.startup import NOTHING_RECORDED, EngineStart

    runtime.BUILD_IN_CHILD = False  # this process is the child: export here
    calibration = None
    if args.calibration is not None:
        calibration = np.load(args.calibration, allow_pickle=False).astype(np.float32, copy=False)
    start = EngineStart(
        args.weights,
        args.backend,
        args.role,
        args.uncertainty,
        args.field_of_view,
        calibration,
        args.threads,
        args.cache,
    )
    try:
        start.build()
    except VenibotError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0 if start.recorded else NOTHING_RECORDED


if __name__ == "__main__":
    sys.exit(main())
