"""The figures the inference probes report for one dataset (flip averaging, hysteresis)."""

import numpy as np

from app.segmentation.metrics import evaluate


def figures(ds, pred: np.ndarray, cent: np.ndarray, acc: np.ndarray) -> dict:
    """DSC over vein frames, failure and false-positive rates, centroid error (detected), counts.

    ``pred`` (N, H, W) masks, ``cent`` (N, 2) centroids (NaN: none), ``acc`` (N,) accept flags,
    as ``training.segment_frames`` returns them.
    """
    n = len(ds)
    o = evaluate(
        pred, ds.masks, ds.volunteer, pred_centroids_px=cent,
        true_centroids_px=np.asarray(ds.centroid_px, np.float64), accepted=acc,
    ).overall  # fmt: skip
    vein = ds.masks.reshape(n, -1).any(1)
    found = pred.reshape(n, -1).any(1)
    return {
        "dice": o.dice.mean, "failure_rate": o.failure_rate, "false_positive_rate": o.false_positive_rate,
        "centroid_error_detected_px": o.centroid_error_detected_px.mean,
        "misses": int((vein & ~found).sum()), "false_positives": int((~vein & found).sum()),
        "n_vein_frames": int(vein.sum()), "n_vein_free_frames": int((~vein).sum()),
        "missed_frames": np.flatnonzero(vein & ~found).tolist(),
    }  # fmt: skip
