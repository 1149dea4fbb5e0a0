"""`venibot segment` on frames of other sizes: segmented at 70 x 70 and mapped back, or at
the size they were read in (``segment_stream(native=True)``, what the CLI does since
session 12). Frames from this simulator rendered on other pixel grids (the same scan
states, ``ProbeGeometry(rows, cols)``), each scored against its own grid's labels.

    .venv/bin/python docs/results/logs/native_size_probe.py SEED VOLUNTEERS OUT.json ROWSxCOLS [...]

Both paths read the same .npz through ``open_source`` like the CLI; "mapped back" is the CLI's
former path (``segment_stream()`` at 70 x 70, then ``_rescale`` to the file's size).
``MIN_LUMEN_MM=0.8`` labels by the 0.8 mm rule of session 14 (default: the simulator's).
"""

import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from app.cli.segment import _rescale
from app.imaging.dataset import session_states
from app.imaging.simulator import ForearmSimulator, ProbeGeometry, Volunteer
from app.imaging.sources import open_source
from app.segmentation.inference import Segmenter
from app.segmentation.metrics import dice


def render(seed: int, volunteers: int, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    frames, masks = [], []
    for vi in range(volunteers):
        vol = Volunteer.sample(seed, vi)
        sim = ForearmSimulator(
            vol, ProbeGeometry(rows=rows, cols=cols), min_lumen_mm=float(os.environ.get("MIN_LUMEN_MM", 0))
        )
        for state, _ in session_states(ForearmSimulator(vol, ProbeGeometry()), 30, seed):
            f = sim.render(state)
            frames.append(f.image)
            masks.append(f.mask)
    return np.stack(frames), np.stack(masks)


def score(pred: list[np.ndarray], truth: np.ndarray) -> dict:
    vein = truth.reshape(len(truth), -1).any(1)
    d = [dice(p, t) for p, t, v in zip(pred, truth, vein, strict=True) if v]
    missed = sum(not p.any() for p, v in zip(pred, vein, strict=True) if v)
    fp = sum(bool(p.any()) for p, v in zip(pred, vein, strict=True) if not v)
    return {"dice": float(np.mean(d)), "failure_rate": missed / max(int(vein.sum()), 1),
            "false_positive_rate": fp / max(int((~vein).sum()), 1),
            "vein_frames": int(vein.sum()), "vein_free_frames": int((~vein).sum())}  # fmt: skip


def main(seed: str, volunteers: str, out: str, *sizes: str) -> None:
    torch.set_num_threads(1)
    seg = Segmenter(None, backend="openvino-int8")
    report = {"seed": int(seed), "volunteers": int(volunteers), "weights": str(seg.weights_path), "sizes": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for size in ("70x70", *sizes):
            rows, cols = map(int, size.split("x"))
            frames, masks = render(int(seed), int(volunteers), rows, cols)
            path = Path(tmp) / f"{size}.npz"
            np.savez(path, frames=frames, masks=masks)
            row = {}
            for name, native in (("mapped_back", False), ("native", True)):
                with open_source(path, fps=0) as src:
                    pred = [
                        _rescale(r, (rows, cols))[0] if not native else r.mask
                        for _, r in seg.segment_stream(src, native=native)
                    ]
                row[name] = score(pred, masks)
            report["sizes"][size] = row
            print(size, json.dumps(row), flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])
