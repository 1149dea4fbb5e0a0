"""Cross-validation protocol helpers: folds of the paper, tables, ordering verdict."""

import numpy as np
import pytest

from app.errors import SegmentationError
from app.segmentation.crossval import ROWS, make_folds, ordering_verdict, write_tables


def paper_layout():
    volunteer = np.repeat(np.arange(40), 30)
    labeled = volunteer < 10
    return volunteer, labeled


def test_five_folds_of_two_labeled_volunteers():
    volunteer, labeled = paper_layout()
    folds = make_folds(volunteer, labeled)
    assert len(folds) == 5
    tested = [v for f in folds for v in f.test_volunteers]
    assert sorted(tested) == list(range(10))  # every labeled volunteer is tested exactly once
    for f in folds:
        assert len(f.test_volunteers) == 2 and len(f.train_volunteers) == 8
        assert not set(f.test_volunteers) & set(f.train_volunteers)
        assert all(v < 10 for v in f.train_volunteers)  # unlabeled volunteers are never test or labeled-train


def test_folds_refuse_partly_labeled_or_too_few():
    volunteer, labeled = paper_layout()
    labeled = labeled.copy()
    labeled[0] = False  # volunteer 0 now mixed
    with pytest.raises(SegmentationError, match="labeled and unlabeled"):
        make_folds(volunteer, labeled)
    with pytest.raises(SegmentationError, match="cannot make 5 folds.*--n-folds"):
        make_folds(np.repeat(np.arange(4), 3), np.repeat(np.arange(4), 3) < 3)


def test_other_numbers_of_folds():
    volunteer = np.repeat(np.arange(12), 3)
    folds = make_folds(volunteer, volunteer < 7, n_folds=3)
    assert [f.test_volunteers for f in folds] == [(0, 1, 2), (3, 4), (5, 6)]
    assert all(len(f.train_volunteers) + len(f.test_volunteers) == 7 for f in folds)


def _fake_row(dice: list[float], detected: list[bool]) -> dict:
    d = np.asarray(dice, float)
    det = np.asarray(detected, bool)
    cerr = np.where(det, 1.0, 50.0)
    return {
        "dice_mean": float(d.mean()), "dice_std": float(d.std()),
        "centroid_error_px_mean": float(cerr.mean()), "centroid_error_px_std": float(cerr.std()),
        "centroid_error_detected_px_mean": 1.0, "centroid_error_detected_px_std": 0.0,
        "failure_rate": float((~det).mean()), "iterations": 3, "train_wall_s": 1.0,
        "_dice": d.tolist(), "_cerr": cerr.tolist(), "_has_vein": [True] * len(d), "_detected": det.tolist(),
    }  # fmt: skip


def test_tables_and_ordering(tmp_path):
    results = {}
    for k in (1, 2):
        fold = {}
        for i, (row, *_) in enumerate(ROWS):
            base = 0.5 + 0.05 * i  # mean-teacher rows last: highest
            fold[row] = _fake_row([base, base + 0.1], [True, i > 0])
        results[k] = fold
    md = write_tables(results, tmp_path / "cv.csv", tmp_path / "cv.md")
    assert "fold 1" in md and "fold 2" in md and "average" in md
    assert md.count("| fully supervised |") == 4  # DSC, centroid (paper), centroid (detected), failure
    lines = (tmp_path / "cv.csv").read_text().strip().splitlines()
    assert len(lines) == 1 + len(ROWS) * 3  # header + (2 folds + average) per row
    assert "50.00%" in md  # supervised fails one of two frames
    assert ordering_verdict(results).startswith("held")
    results[1]["supervised"] = _fake_row([0.99, 0.99], [True, True])
    results[2]["supervised"] = _fake_row([0.99, 0.99], [True, True])
    assert ordering_verdict(results).startswith("did not hold")
    del results[2]["pi_model"]
    assert "average" in write_tables(results, tmp_path / "cv2.csv")


def test_one_fold_runs_records_resumes_and_ramps_only_the_semi_method(tmp_path, trainer_configs):
    import torch

    from app.segmentation import training
    from app.segmentation.crossval import load_results, run_crossval

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    volunteer = np.repeat(np.arange(12), 2)  # 10 labeled volunteers x 2 frames + 2 unlabeled
    labeled = volunteer < 10
    yy, xx = np.mgrid[:70, :70]
    masks = np.stack([(((xx - 35 + d) / 8.0) ** 2 + ((yy - 30) / 6.0) ** 2 < 1) for d in rng.integers(-9, 9, 24)])
    frames = np.where(masks, 20, 140).astype(np.uint8) + rng.integers(0, 40, masks.shape).astype(np.uint8)
    masks = masks.astype(np.uint8)

    def seen() -> list:
        return [(c.method, c.rampup_iters) for c in trainer_configs]

    kw = dict(budget_iters=2, sup_budget_iters=1, folds=[1], methods=[training.Method.PI_MODEL], progress=False,
              config_overrides={"eval_every": 0, "rampup_iters": 2})  # fmt: skip
    run_crossval(frames, masks, volunteer, labeled, tmp_path, **kw)
    assert seen() == [(training.Method.SUPERVISED, 0), (training.Method.PI_MODEL, 2)]
    res = load_results(tmp_path)
    assert list(res) == [1] and set(res[1]) == {"supervised", "pi_model"}
    assert res[1]["pi_model"]["test_volunteers"] == [0, 1] and res[1]["pi_model"]["iterations"] == 2
    trainer_configs.clear()
    run_crossval(frames, masks, volunteer, labeled, tmp_path, **kw)  # a rerun: recorded rows are skipped
    assert seen() == [(training.Method.SUPERVISED, 0)]  # only the (finished) supervised trainer is rebuilt
    with pytest.raises(SegmentationError, match="folds"):
        run_crossval(frames, masks, volunteer, labeled, tmp_path, **{**kw, "folds": [6]})
    trainer_configs.clear()
    with pytest.raises(SegmentationError, match=r"test volunteers \(0, 1\).*use another output folder"):
        run_crossval(frames, masks, volunteer, labeled, tmp_path, **kw, n_folds=2)  # fold 1 would test 0-4
    assert trainer_configs == []  # refused before any training
