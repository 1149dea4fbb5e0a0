"""Probe: does growing each found mask over its rim of lower probability (hysteresis) raise DSC?

    .venv/bin/python docs/results/logs/hysteresis_probe.py val OUT.json
    .venv/bin/python docs/results/logs/hysteresis_probe.py test OUT.json GROW_THRESHOLD GROW_PX

``PostprocessConfig(grow_threshold=T, grow_px=R)``: once the chain finds a vein at the 0.5
threshold, its mask grows over the connected pixels with ``p >= T``, no further than ``R``
pixels from it (``postprocess.grow_mask``). Whether a vein is found, the verdict and the
confidence stay those of the ungrown mask, so misses and false positives cannot change; only
the delineation (DSC) and the centroid can. The default (round 18, engine, primary role) is
focal-loss trained, and its masks may sit inside the truth's outline.

Rule, written before any figure (session 29):

1. ``val``: on ``data/sim_val2_s23.npz`` the network runs once per frame through the
   ``Segmenter`` (as ``venibot segment``); every candidate ``T`` in 0.45, 0.40, 0.35, 0.30,
   0.25 times ``R`` in 1, 2, 3 grows the found masks offline with ``grow_mask``. The candidate
   with the highest DSC is chosen. It is then rerun through ``Segmenter(config=...)`` on val2
   and on the multi-grid validation frames (seed 41, 20 volunteers, five grids,
   ``multigrid_eval.py``'s), against the plain chain.
2. It is adopted as the default if, through the real engine: (a) val2 DSC >= plain + 0.002;
   (b) val2 misses and false positives are plain's; (c) val2 centroid error over detected
   frames at most 0.05 px above plain's; (d) multi-grid mean DSC not below plain's.
3. ``test`` reads the six test sets and the seed-93 grids for the record after that verdict,
   whatever it is.
"""

import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import probe_figures
import torch
from multigrid_eval import GRIDS
from native_size_probe import render, score

from app.imaging.dataset import load_dataset
from app.imaging.sources import open_source
from app.segmentation.inference import Segmenter
from app.segmentation.postprocess import centroid_px, grow_mask
from app.segmentation.training import segment_frames

VAL = "data/sim_val2_s23.npz"
TESTS = [f"data/sim_test_s{s}.npz" for s in (22, 24, 25, 26, 27, 28)]
CANDIDATES = [(t, r) for t in (0.45, 0.40, 0.35, 0.30, 0.25) for r in (1, 2, 3)]


def figures(ds, pred: np.ndarray, cent: np.ndarray, acc: np.ndarray) -> dict:
    vein, found = ds.masks.reshape(len(ds), -1).any(1), pred.reshape(len(ds), -1).any(1)
    out = probe_figures.figures(ds, pred, cent, acc)
    del out["missed_frames"]
    out["accepted"] = int(acc.sum())
    out["mean_area_ratio_detected"] = float(np.mean([
        p.sum() / t.sum() for p, t, v, f in zip(pred, ds.masks, vein, found, strict=True) if v and f
    ]))  # fmt: skip
    return out


def through_engine(seg: Segmenter, path: str) -> dict:
    ds = load_dataset(path)
    return figures(ds, *segment_frames(seg, ds.frames))


def multigrid(segs: dict[str, Segmenter], seed: int, volunteers: int) -> dict:
    out: dict = {name: {} for name in segs}
    with tempfile.TemporaryDirectory() as tmp:
        for grid in GRIDS:
            rows, cols = map(int, grid.split("x"))
            frames, masks = render(seed, volunteers, rows, cols)
            path = Path(tmp) / f"{grid}.npz"
            np.savez(path, frames=frames, masks=masks)
            for name, seg in segs.items():
                with open_source(path, fps=0) as src:
                    pred = [r.mask for _, r in seg.segment_stream(src, native=True)]
                out[name][grid] = s = score(pred, masks)
                print(f"  {grid:8s} {name:8s} {json.dumps(s)}", flush=True)
    for rows_ in out.values():
        rows_["mean_dice"] = float(np.mean([rows_[g]["dice"] for g in GRIDS]))
    return out


def pair(t: float, r: int) -> tuple[Segmenter, Segmenter]:
    plain = Segmenter(None)
    grown = Segmenter(None, config=dataclasses.replace(plain.config, grow_threshold=t, grow_px=r))
    return plain, grown


def val(out: str) -> None:
    plain = Segmenter(None)
    ds = load_dataset(VAL)
    n = len(ds)
    pred = np.zeros((n, *ds.frames.shape[1:3]), np.uint8)
    prob = np.zeros(pred.shape, np.float32)
    cent = np.full((n, 2), np.nan)
    acc = np.zeros(n, bool)
    for i in range(n):
        r = plain.segment(ds.frames[i])
        pred[i], prob[i], acc[i] = r.mask, r.probability, r.accepted
        if r.centroid_px is not None:
            cent[i] = r.centroid_px
    report: dict = {"weights": str(plain.weights_path), "backend": plain.backend.value, "role": plain.role,
                    "offline": {"plain": figures(ds, pred, cent, acc)}}  # fmt: skip
    print("plain", json.dumps(report["offline"]["plain"]), flush=True)
    for t, rr in CANDIDATES:
        g = np.stack([grow_mask(prob[i], pred[i], t, rr) for i in range(n)])
        c = np.array([centroid_px(m) or (np.nan, np.nan) for m in g], np.float64)
        report["offline"][f"{t}/{rr}"] = f = figures(ds, g, c, acc)
        print(f"T={t} R={rr}", json.dumps(f), flush=True)
    best = max(CANDIDATES, key=lambda k: report["offline"][f"{k[0]}/{k[1]}"]["dice"])
    report["chosen"] = {"grow_threshold": best[0], "grow_px": best[1]}
    print("chosen", best, flush=True)
    plain, grown = pair(*best)
    e_plain, e_grown = through_engine(plain, VAL), through_engine(grown, VAL)
    report["engine_val2"] = {"plain": e_plain, "grown": e_grown}
    print("engine val2 plain", json.dumps(e_plain), "\nengine val2 grown", json.dumps(e_grown), flush=True)
    mg = multigrid({"plain": plain, "grown": grown}, 41, 20)
    report["multigrid_s41"] = mg
    checks = {
        "a_dice_gain_ge_0.002": e_grown["dice"] >= e_plain["dice"] + 0.002,
        "b_same_misses_and_fp": (e_grown["misses"], e_grown["false_positives"])
        == (e_plain["misses"], e_plain["false_positives"]),
        "c_centroid_within_0.05px": e_grown["centroid_error_detected_px"]
        <= e_plain["centroid_error_detected_px"] + 0.05,
        "d_multigrid_dice_not_lower": mg["grown"]["mean_dice"] >= mg["plain"]["mean_dice"],
    }
    report["checks"] = checks
    report["adopted"] = all(checks.values())
    print("checks", json.dumps(checks), "adopted", report["adopted"], flush=True)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


def test(out: str, t: str, r: str) -> None:
    plain, grown = pair(float(t), int(r))
    report: dict = {"grow_threshold": float(t), "grow_px": int(r), "sets": {}}
    for path in TESTS:
        report["sets"][path] = row = {"plain": through_engine(plain, path), "grown": through_engine(grown, path)}
        print(path, json.dumps(row), flush=True)
    pooled = {}
    for name in ("plain", "grown"):
        rs = [report["sets"][p][name] for p in TESTS]
        nv, nf = sum(x["n_vein_frames"] for x in rs), sum(x["n_vein_free_frames"] for x in rs)
        det = [x["n_vein_frames"] - x["misses"] for x in rs]
        pooled[name] = {
            "dice": sum(x["dice"] * x["n_vein_frames"] for x in rs) / nv,
            "misses": sum(x["misses"] for x in rs), "false_positives": sum(x["false_positives"] for x in rs),
            "failure_rate": sum(x["misses"] for x in rs) / nv, "false_positive_rate": sum(x["false_positives"] for x in rs) / nf,
            "centroid_error_detected_px": sum(x["centroid_error_detected_px"] * d for x, d in zip(rs, det, strict=True)) / sum(det),
            "n_vein_frames": nv, "n_vein_free_frames": nf,
        }  # fmt: skip
        print("POOLED", name, json.dumps(pooled[name]), flush=True)
    report["pooled"] = pooled
    report["multigrid_s93"] = multigrid({"plain": plain, "grown": grown}, 93, 20)
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    torch.set_num_threads(2)
    {"val": val, "test": test}[sys.argv[1]](*sys.argv[2:])
