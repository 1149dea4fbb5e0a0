"""The paper's 5-fold cross-validation of the six rows, resumable, with tables and a figure.

Protocol (Sec. IV): the labeled volunteers (10 in the paper) are split into 5 folds of 2;
each fold tests on its 2 volunteers and trains on the other labeled volunteers plus every
unlabeled volunteer (30). Per fold: the fully supervised model is trained first; the four
semi-supervised methods start from it, at equal budget. Rows: fully supervised,
pseudo-label, Π-model, temporal ensemble, mean-teacher student, mean-teacher teacher.

Model selection (best validation iteration, teacher vs student) uses the fold's labeled
*training* frames without augmentation — the test volunteers are never seen before the
final evaluation. With 8 labeled volunteers there is no room for a separate validation
volunteer without changing the paper's protocol; this choice is documented in the report.

Layout under ``out_dir``::

    fold1/supervised/        Trainer output (checkpoint.pt, logs, final.safetensors)
    fold1/mean_teacher/ ...
    fold1/results.json       per-row metrics of the fold (written when a row finishes)
    crossval.csv, crossval.md, crossval_examples.png

A rerun skips rows whose results are recorded and resumes unfinished trainings from their
checkpoints.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.errors import SegmentationError
from app.segmentation.training import (
    Method,
    TrainConfig,
    TrainData,
    Trainer,
    evaluate_model,
    supervised_overrides,
)

log = logging.getLogger(__name__)

#: Rows of the paper's tables: (key, label, method, role).
ROWS: tuple[tuple[str, str, Method, str], ...] = (
    ("supervised", "fully supervised", Method.SUPERVISED, "model"),
    ("pseudo_label", "pseudo-label", Method.PSEUDO_LABEL, "model"),
    ("pi_model", "Π-model", Method.PI_MODEL, "model"),
    ("temporal_ensemble", "temporal ensemble", Method.TEMPORAL_ENSEMBLE, "model"),
    ("mt_student", "mean teacher: student", Method.MEAN_TEACHER, "student"),
    ("mt_teacher", "mean teacher: teacher", Method.MEAN_TEACHER, "teacher"),
)
#: Number of folds of the paper.
N_FOLDS = 5


@dataclass(frozen=True, slots=True)
class Fold:
    """One fold: which labeled volunteers are tested (ids) and which train."""

    index: int  # 1-based
    test_volunteers: tuple[int, ...]
    train_volunteers: tuple[int, ...]


def make_folds(volunteer: np.ndarray, labeled: np.ndarray, n_folds: int = N_FOLDS) -> list[Fold]:
    """Split the labeled volunteers (sorted ids) into ``n_folds`` consecutive groups.

    Raises
    ------
    SegmentationError
        If fewer labeled volunteers than folds, or a volunteer is partly labeled.
    """
    volunteer = np.asarray(volunteer)
    labeled = np.asarray(labeled, dtype=bool)
    lab_ids = np.unique(volunteer[labeled])
    partly = np.intersect1d(lab_ids, np.unique(volunteer[~labeled]))
    if partly.size:
        raise SegmentationError(
            f"volunteers {partly.tolist()} have labeled and unlabeled frames; folds need whole ones"
        )
    if lab_ids.size < n_folds:
        raise SegmentationError(
            f"{lab_ids.size} labeled volunteers cannot make {n_folds} folds; label more volunteers "
            f"or ask for fewer folds (--n-folds; the paper's protocol has {N_FOLDS})"
        )
    groups = np.array_split(lab_ids, n_folds)
    folds = []
    for i, g in enumerate(groups):
        train = tuple(int(v) for v in lab_ids if v not in set(g.tolist()))
        folds.append(Fold(i + 1, tuple(int(v) for v in g), train))
    return folds


def _row_metrics(ev) -> dict:
    f = ev.frames
    vein = f.has_vein
    det = vein & f.detected
    return {
        "dice_mean": float(np.nanmean(f.dice[vein])) if vein.any() else math.nan,
        "dice_std": float(np.nanstd(f.dice[vein])) if vein.any() else math.nan,
        "centroid_error_px_mean": float(np.nanmean(f.centroid_error_px[vein])) if vein.any() else math.nan,
        "centroid_error_px_std": float(np.nanstd(f.centroid_error_px[vein])) if vein.any() else math.nan,
        "centroid_error_detected_px_mean": float(np.nanmean(f.centroid_error_px[det])) if det.any() else math.nan,
        "centroid_error_detected_px_std": float(np.nanstd(f.centroid_error_px[det])) if det.any() else math.nan,
        "failure_rate": ev.overall.failure_rate,
        "false_positive_rate": ev.overall.false_positive_rate,
        "n_vein_frames": int(vein.sum()),
        "n_frames": int(len(f)),
        "_dice": f.dice.tolist(),
        "_cerr": f.centroid_error_px.tolist(),
        "_has_vein": vein.tolist(),
        "_detected": f.detected.tolist(),
    }


def run_crossval(
    frames: np.ndarray,
    masks: np.ndarray,
    volunteer: np.ndarray,
    labeled: np.ndarray,
    out_dir: str | Path,
    *,
    budget_iters: int,
    sup_budget_iters: int,
    folds: Sequence[int] | None = None,
    methods: Sequence[Method] | None = None,
    seed: int = 0,
    device: str = "cpu",
    progress: bool = True,
    config_overrides: dict | None = None,
    n_folds: int = N_FOLDS,
) -> dict:
    """Run (or resume) the cross-validation; returns ``{fold: {row: metrics}}``.

    Parameters
    ----------
    frames, masks : (N, 70, 70) uint8
    volunteer : (N,) int
    labeled : (N,) bool
    budget_iters : int
        Iterations of each semi-supervised method.
    sup_budget_iters : int
        Iterations of the fully supervised model (also the initialisation of the others).
    folds : list of 1-based fold numbers, optional
        Subset for quick runs (default: all).
    methods : optional
        Subset of the semi-supervised methods (the supervised row always runs).
    n_folds : int
        How many groups the labeled volunteers are split into (the paper: 5 of 2).

    Raises
    ------
    SegmentationError
        If the folds cannot be made, a fold number does not exist, or ``out_dir`` holds a
        fold recorded with other test volunteers (another dataset or ``n_folds``).
    """
    frames, masks = np.asarray(frames), np.asarray(masks)
    volunteer, labeled = np.asarray(volunteer), np.asarray(labeled, dtype=bool)
    out_dir = Path(out_dir)
    all_folds = make_folds(volunteer, labeled, n_folds)
    chosen = list(range(1, len(all_folds) + 1)) if not folds else list(folds)
    bad = [f for f in chosen if not 1 <= f <= len(all_folds)]
    if bad:
        raise SegmentationError(f"folds {bad} do not exist; choose from 1..{len(all_folds)}")
    methods = list(methods) if methods else [m for m in Method if m.semi]
    overrides = dict(config_overrides or {})
    results: dict = {}
    for k in chosen:
        fold = all_folds[k - 1]
        fdir = out_dir / f"fold{k}"
        fdir.mkdir(parents=True, exist_ok=True)
        res_path = fdir / "results.json"
        fold_res = json.loads(res_path.read_text()) if res_path.is_file() else {}
        recorded = {tuple(r.get("test_volunteers", fold.test_volunteers)) for r in fold_res.values()}
        if recorded - {fold.test_volunteers}:
            raise SegmentationError(
                f"{res_path} was recorded with test volunteers {sorted(recorded)[0]}, this split tests "
                f"{fold.test_volunteers} (another dataset or --n-folds): use another output folder"
            )
        tr = labeled & np.isin(volunteer, fold.train_volunteers)
        te = labeled & np.isin(volunteer, fold.test_volunteers)
        data = TrainData(frames[tr], masks[tr], frames[~labeled])
        test_f, test_m, test_g = frames[te], masks[te], volunteer[te]

        def record(row: str, model, method: Method, result, *, fold_res=fold_res, res_path=res_path,
                   test_f=test_f, test_m=test_m, test_g=test_g, fold=fold) -> None:  # fmt: skip
            ev, pred = evaluate_model(model, test_f, test_m, test_g, device=device)
            m = _row_metrics(ev)
            m.update(method=method.value, iterations=result.iterations, train_wall_s=result.wall_s,
                     test_volunteers=list(fold.test_volunteers), val=result.val)  # fmt: skip
            fold_res[row] = m
            np.save(res_path.parent / f"pred_{row}.npy", pred)
            res_path.write_text(json.dumps(fold_res, indent=1, default=float))

        t0 = time.perf_counter()
        sup_dir = fdir / "supervised"
        sup_cfg = TrainConfig(Method.SUPERVISED, sup_budget_iters, seed=seed, **supervised_overrides(overrides))
        sup_trainer = Trainer(sup_cfg, data, sup_dir, device=device, progress=progress)
        sup_result = sup_trainer.run(resume=True)
        init = sup_result.models[sup_result.primary]
        if "supervised" not in fold_res:
            record("supervised", _model_from(init), Method.SUPERVISED, sup_result)
        semi_over = {k2: v for k2, v in overrides.items() if k2 not in ("switch_iter", "switch_dsc")}
        for method in methods:
            rows = [r for r in ROWS if r[2] is method]
            if all(r[0] in fold_res for r in rows):
                continue
            cfg = TrainConfig(method, budget_iters, seed=seed, **semi_over)
            result = Trainer(cfg, data, fdir / method.value, init_state=init, device=device, progress=progress).run(
                resume=True
            )
            for key, _, _, role in rows:
                record(key, _model_from(result.models[role]), method, result)
        log.info("fold %d done in %.0f s", k, time.perf_counter() - t0)
        results[k] = fold_res
    return results


def _model_from(state: dict):
    from app.segmentation.model import SemiResNeXtUnet

    m = SemiResNeXtUnet()
    m.load_state_dict(state)
    return m.eval()


def load_results(out_dir: str | Path) -> dict[int, dict]:
    """Every fold's recorded results under ``out_dir``."""
    out = {}
    for p in sorted(Path(out_dir).glob("fold*/results.json")):
        out[int(p.parent.name[4:])] = json.loads(p.read_text())
    return out


def _pooled(results: dict[int, dict], row: str) -> dict:
    dice, cerr, hv, det = [], [], [], []
    for fr in results.values():
        if row in fr:
            dice += fr[row]["_dice"]
            cerr += fr[row]["_cerr"]
            hv += fr[row]["_has_vein"]
            det += fr[row]["_detected"]
    if not hv:
        return {}
    dice, cerr = np.asarray(dice, float), np.asarray(cerr, float)
    hv, det = np.asarray(hv, bool), np.asarray(det, bool)
    d = hv & det
    return {
        "dice_mean": float(np.nanmean(dice[hv])),
        "dice_std": float(np.nanstd(dice[hv])),
        "centroid_error_px_mean": float(np.nanmean(cerr[hv])),
        "centroid_error_px_std": float(np.nanstd(cerr[hv])),
        "centroid_error_detected_px_mean": float(np.nanmean(cerr[d])) if d.any() else math.nan,
        "centroid_error_detected_px_std": float(np.nanstd(cerr[d])) if d.any() else math.nan,
        "failure_rate": float((hv & ~det).sum() / max(hv.sum(), 1)),
    }


def write_tables(results: dict[int, dict], csv_path: str | Path, md_path: str | Path | None = None) -> str:
    """Write the CSV (one line per fold × row, plus the pooled average) and return the Markdown tables."""
    folds = sorted(results)
    csv_path = Path(csv_path)
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    keys = ["dice_mean", "dice_std", "centroid_error_px_mean", "centroid_error_px_std",
            "centroid_error_detected_px_mean", "centroid_error_detected_px_std", "failure_rate"]  # fmt: skip
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["fold", "row", *keys, "iterations", "train_wall_s"])
        for row, _, _, _ in ROWS:
            for k in folds:
                m = results[k].get(row)
                if m:
                    w.writerow(
                        [k, row, *(f"{m[x]:.6g}" for x in keys), m.get("iterations"), f"{m['train_wall_s']:.1f}"]
                    )
            p = _pooled(results, row)
            if p:
                w.writerow(["average", row, *(f"{p[x]:.6g}" for x in keys), "", ""])

    def table(title: str, mean_key: str, std_key: str | None, fmt: str, pct: bool = False) -> str:
        head = "| row | " + " | ".join(f"fold {k}" for k in folds) + " | average |"
        sep = "|---" * (len(folds) + 2) + "|"
        lines = [f"**{title}**", "", head, sep]
        for row, label, _, _ in ROWS:
            cells = []
            for src in [results[k].get(row) for k in folds] + [_pooled(results, row)]:
                if not src:
                    cells.append("—")
                elif pct:
                    cells.append(f"{100 * src[mean_key]:.2f}%")
                else:
                    cells.append(f"{src[mean_key]:{fmt}} ± {src[std_key]:{fmt}}")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        return "\n".join(lines)

    md = "\n\n".join(
        [
            table("DSC (mean ± std over the test frames with a vein)", "dice_mean", "dice_std", ".4f"),
            table(
                "Centroid error, px (failures placed at the top-left corner, as in the paper)",
                "centroid_error_px_mean",
                "centroid_error_px_std",
                ".2f",
            ),  # fmt: skip
            table(
                "Centroid error over detected frames, px",
                "centroid_error_detected_px_mean",
                "centroid_error_detected_px_std",
                ".2f",
            ),  # fmt: skip
            table("Failure rate (no vein predicted on a vein frame)", "failure_rate", None, "", pct=True),
        ]
    )
    if md_path is not None:
        Path(md_path).write_text(md + "\n")
    return md


def ordering_verdict(results: dict[int, dict]) -> str:
    """Whether the paper's ordering (mean teacher above supervised and the baselines) held on DSC."""
    pooled = {row: _pooled(results, row) for row, *_ in ROWS}
    if not all(pooled.values()):
        return "incomplete: not every row has results"
    dsc = {row: p["dice_mean"] for row, p in pooled.items()}
    mt = max(dsc["mt_student"], dsc["mt_teacher"])
    others = {r: v for r, v in dsc.items() if not r.startswith("mt_")}
    beaten = [r for r, v in others.items() if v >= mt]
    if not beaten:
        return f"held: best mean-teacher DSC {mt:.4f} is above every other row ({', '.join(f'{r} {v:.4f}' for r, v in others.items())})"
    return f"did not hold: mean-teacher DSC {mt:.4f} is not above {', '.join(f'{r} {others[r]:.4f}' for r in beaten)}"


def write_figure(
    out_dir: str | Path, frames: np.ndarray, masks: np.ndarray, volunteer: np.ndarray, labeled: np.ndarray,
    png_path: str | Path, n_examples: int = 6, seed: int = 0, n_folds: int = N_FOLDS,
) -> Path | None:  # fmt: skip
    """A PNG grid: rows = example test frames, columns = input, truth and each method's mask.

    Examples are drawn at random (``seed``) among the test frames of the recorded folds.
    Returns ``None`` when no fold has predictions yet.
    """
    import cv2

    out_dir = Path(out_dir)
    folds = make_folds(volunteer, labeled, n_folds)
    picks = []  # (fold, local index, global index)
    for fold in folds:
        fdir = out_dir / f"fold{fold.index}"
        if not all((fdir / f"pred_{row}.npy").is_file() for row, *_ in ROWS):
            continue
        te = np.flatnonzero(labeled & np.isin(volunteer, fold.test_volunteers))
        for j, gi in enumerate(te):
            picks.append((fold.index, j, int(gi)))
    if not picks:
        return None
    rng = np.random.default_rng(seed)
    chosen = [picks[i] for i in sorted(rng.choice(len(picks), size=min(n_examples, len(picks)), replace=False))]
    scale = 3
    side = frames.shape[1] * scale
    cols = ["input", "truth", *[label for _, label, _, _ in ROWS]]
    header_h, pad = 28, 4
    width = len(cols) * (side + pad) + pad
    height = header_h + len(chosen) * (side + pad) + pad
    canvas = np.full((height, width, 3), 255, np.uint8)
    for c, name in enumerate(cols):
        text = name.replace("mean teacher: ", "MT ").replace("Π", "Pi")
        cv2.putText(canvas, text, (pad + c * (side + pad), 18), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1)
    preds = {}
    for r, (fk, j, gi) in enumerate(chosen):
        img = cv2.resize(frames[gi], (side, side), interpolation=cv2.INTER_NEAREST)
        tiles = [cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)]
        tiles.append(_overlay(img, masks[gi], (0, 200, 0), scale))
        for row, *_ in ROWS:
            key = (fk, row)
            if key not in preds:
                preds[key] = np.load(out_dir / f"fold{fk}" / f"pred_{row}.npy")
            tiles.append(_overlay(img, preds[key][j], (0, 0, 230), scale))
        y = header_h + r * (side + pad)
        for c, t in enumerate(tiles):
            x = pad + c * (side + pad)
            canvas[y : y + side, x : x + side] = t
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(png_path), canvas)
    return png_path


def _overlay(img: np.ndarray, mask: np.ndarray, color: tuple[int, int, int], scale: int) -> np.ndarray:
    import cv2

    side = img.shape[0]
    bgr = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    m = cv2.resize(mask.astype(np.uint8), (side, side), interpolation=cv2.INTER_NEAREST).astype(bool)
    tint = bgr.copy()
    tint[m] = color
    out = cv2.addWeighted(bgr, 0.55, tint, 0.45, 0)
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, color, 1)
    return out
