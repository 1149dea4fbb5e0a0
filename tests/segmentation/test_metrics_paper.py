"""Metrics against hand-computed values, including the paper's top-left convention."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.errors import SegmentationError
from app.segmentation.metrics import Stat, dice, evaluate, mask_centroids, score_frames


def box(shape, r0, r1, c0, c1):
    m = np.zeros(shape, np.uint8)
    m[r0:r1, c0:c1] = 1
    return m


def test_dice_hand_values():
    a = box((10, 10), 0, 2, 0, 2)  # 4 px
    b = box((10, 10), 0, 2, 1, 3)  # 4 px, overlap 2
    assert dice(a, b) == pytest.approx(2 * 2 / 8)
    assert dice(a, a) == 1.0
    assert dice(a, np.zeros_like(a)) == 0.0
    assert dice(np.zeros_like(a), np.zeros_like(a)) == 1.0
    with pytest.raises(SegmentationError, match="differ"):
        dice(a, np.zeros((5, 5)))


def test_mask_centroids_mean_pixel_and_nan_for_empty():
    masks = np.stack([box((10, 10), 2, 4, 6, 9), np.zeros((10, 10), np.uint8)])
    c = mask_centroids(masks)
    assert c[0].tolist() == [7.0, 2.5]  # x = mean column of 6,7,8; y = mean row of 2,3
    assert np.isnan(c[1]).all()


def test_four_frame_set_hand_computed():
    shape = (20, 20)
    truth = np.stack(
        [
            box(shape, 10, 12, 10, 12),  # vein, centroid (10.5, 10.5)
            box(shape, 3, 5, 6, 8),  # vein, centroid (6.5, 3.5)
            np.zeros(shape, np.uint8),  # vein-free
            np.zeros(shape, np.uint8),  # vein-free
        ]
    )
    pred = np.stack(
        [
            box(shape, 10, 12, 11, 13),  # shifted 1 col: DSC 0.5, error 1.0
            np.zeros(shape, np.uint8),  # failure -> placed at (0, 0)
            box(shape, 0, 1, 0, 1),  # false positive
            np.zeros(shape, np.uint8),  # true negative
        ]
    )
    ev = evaluate(pred, truth, groups=["v1", "v1", "v2", "v2"], accepted=[True, False, True, False])
    o = ev.overall
    assert (o.n_frames, o.n_vein_frames, o.n_vein_free_frames) == (4, 2, 2)
    assert o.dice.mean == pytest.approx(0.25) and o.dice.std == pytest.approx(0.25)
    top_left = math.hypot(6.5, 3.5)
    assert o.centroid_error_px.mean == pytest.approx((1.0 + top_left) / 2)
    assert o.centroid_error_detected_px.mean == pytest.approx(1.0) and o.centroid_error_detected_px.n == 1
    assert o.failure_rate == pytest.approx(0.5)
    assert o.false_positive_rate == pytest.approx(0.5)
    assert o.acceptance_rate == pytest.approx(0.5) and o.false_accept_rate == pytest.approx(0.5)
    assert o.centroid_error_accepted_px.mean == pytest.approx(1.0)
    v1, v2 = ev.per_group["v1"], ev.per_group["v2"]
    assert v1.failure_rate == 0.5 and math.isnan(v1.false_positive_rate)
    assert v2.n_vein_frames == 0 and math.isnan(v2.dice.mean) and v2.false_positive_rate == 0.5
    # across groups: only v1 has vein frames, so one value for DSC
    assert ev.across_groups["dice"].n == 1 and ev.across_groups["dice"].mean == pytest.approx(0.25)
    assert set(ev.to_dict()) == {"overall", "per_group", "across_groups"}


def test_given_centroids_override_and_nan_row_counts_as_top_left():
    truth = box((8, 8), 2, 4, 2, 4)[None]
    pred = truth.copy()
    s = score_frames(
        pred, truth, pred_centroids_px=np.array([[np.nan, np.nan]]), true_centroids_px=np.array([[3.0, 4.0]])
    )
    assert s.centroid_error_px[0] == pytest.approx(5.0)
    s = score_frames(pred, truth, pred_centroids_px=np.array([[3.0, 1.0]]), true_centroids_px=np.array([[3.0, 4.0]]))
    assert s.centroid_error_px[0] == pytest.approx(3.0)


def test_shape_errors():
    with pytest.raises(SegmentationError, match="equal shape"):
        score_frames(np.zeros((2, 4, 4)), np.zeros((3, 4, 4)))
    with pytest.raises(SegmentationError, match="no frames"):
        score_frames(np.zeros((0, 4, 4)), np.zeros((0, 4, 4)))
    with pytest.raises(SegmentationError, match="groups"):
        evaluate(np.zeros((2, 4, 4)), np.zeros((2, 4, 4)), groups=["a"])


def test_stat_ignores_nan_and_formats():
    s = Stat.of([1.0, np.nan, 3.0])
    assert (s.mean, s.std, s.n) == (2.0, 1.0, 2)
    assert str(s) == "2.0000 ± 1.0000"
    assert Stat.of([]).n == 0


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_dice_properties(seed):
    rng = np.random.default_rng(seed)
    a = rng.random((12, 12)) < rng.random()
    b = rng.random((12, 12)) < rng.random()
    d = dice(a, b)
    assert 0.0 <= d <= 1.0 and d == pytest.approx(dice(b, a)) and dice(a, a) == 1.0
    ev = evaluate(a[None].astype(np.uint8), b[None].astype(np.uint8))
    if b.any():
        assert ev.overall.dice.mean == pytest.approx(d)
        assert ev.overall.failure_rate == (0.0 if a.any() else 1.0)
    else:
        assert ev.overall.false_positive_rate == (1.0 if a.any() else 0.0)


def test_running_scores_agree_with_the_batch_evaluation():
    from app.segmentation.metrics import RunningScores, evaluate

    rng = np.random.default_rng(5)
    n = 40
    truth = np.zeros((n, 32, 32), np.uint8)
    pred = np.zeros_like(truth)
    for i in range(n):
        if i % 5:  # every fifth frame is vein-free
            y, x = rng.integers(4, 24, 2)
            truth[i, y : y + 6, x : x + 6] = 1
        if i % 7:  # some misses, some false positives
            y, x = rng.integers(4, 24, 2)
            pred[i, y : y + 5, x : x + 7] = 1
    groups = [f"v{i % 3}" for i in range(n)]
    batch = evaluate(pred, truth, groups=groups)
    running = RunningScores()
    for i in range(n):
        running.add(i, pred[i], truth[i], group=groups[i])
    s = running.summary()
    o = batch.overall
    assert s["dice"]["mean"] == pytest.approx(o.dice.mean)
    assert s["centroid_error_detected_px"]["mean"] == pytest.approx(o.centroid_error_detected_px.mean)
    assert s["centroid_error_px"]["mean"] == pytest.approx(o.centroid_error_px.mean)  # the paper's convention
    assert s["centroid_error_px"]["n"] == o.n_vein_frames > s["centroid_error_detected_px"]["n"]
    assert s["failure_rate"] == pytest.approx(o.failure_rate) and s["false_positive_rate"] == pytest.approx(
        o.false_positive_rate
    )
    for g, summary in batch.per_group.items():
        assert s["per_volunteer"][g]["dice"]["mean"] == pytest.approx(summary.dice.mean)
        assert s["per_volunteer"][g]["failures"] == round(summary.failure_rate * summary.n_vein_frames)
    a = running.arrays(n + 2)  # rows past the scored ones stay unscored
    assert a["scored"].sum() == n and not a["scored"][n:].any()
    np.testing.assert_allclose(a["dice"][:n], batch.frames.dice, equal_nan=True)
    big = np.kron(truth[1], np.ones((2, 2), np.uint8))  # truth on another grid is resized to the prediction's
    assert running.add(99, big, truth[1]).dice == pytest.approx(1.0)


def test_an_accepted_mask_off_the_vein_is_counted_as_a_wrong_target_in_both_evaluations():
    from app.segmentation.metrics import RunningScores, evaluate

    shape = (20, 20)
    truth = np.stack([box(shape, 10, 12, 10, 12), box(shape, 3, 5, 6, 8), box(shape, 3, 5, 6, 8), np.zeros(shape)])
    pred = np.stack(
        [
            box(shape, 10, 12, 11, 13),  # on the vein (DSC 0.5), accepted
            box(shape, 14, 17, 14, 17),  # another structure, accepted: the wrong target
            box(shape, 14, 17, 14, 17),  # another structure, rejected: safe
            box(shape, 0, 2, 0, 2),  # a vein-free frame masked and accepted: a false accept
        ]
    ).astype(np.uint8)
    accepted = [True, True, False, True]
    o = evaluate(pred, truth.astype(np.uint8), accepted=accepted).overall
    assert o.wrong_target_accept_rate == pytest.approx(1 / 3) and o.false_accept_rate == pytest.approx(1.0)
    assert o.acceptance_rate == pytest.approx(2 / 3)
    running = RunningScores()
    for i in range(4):
        running.add(i, pred[i], truth[i], accepted=accepted[i])
    s = running.summary()
    assert (s["accepted"], s["false_accepts"], s["wrong_target_accepts"]) == (2, 1, 1)
    assert s["wrong_target_accept_rate"] == pytest.approx(1 / 3)
    partial = RunningScores()  # verdicts not given: no acceptance figures, rather than wrong ones
    for i in range(4):
        partial.add(i, pred[i], truth[i])
    assert "accepted" not in partial.summary()
