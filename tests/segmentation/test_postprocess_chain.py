"""Post-processing chain: morphology, largest component, centroid, confidence/reject."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.errors import SegmentationError
from app.segmentation.postprocess import (
    DEFAULT_CONFIG,
    PostprocessConfig,
    Verdict,
    binarize,
    centroid_px,
    largest_component,
    open_close,
    postprocess,
)


def disk(shape, center_xy, radius, value=1.0):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    return np.where((xx - center_xy[0]) ** 2 + (yy - center_xy[1]) ** 2 <= radius**2, value, 0.0)


def test_binarize_threshold_inclusive_and_nan_is_background():
    prob = np.array([[0.49, 0.5, 0.51, np.nan]], np.float32)
    assert binarize(prob, 0.5).tolist() == [[0, 1, 1, 0]]


def test_opening_removes_specks_keeps_vein():
    mask = disk((64, 64), (32, 32), 8).astype(np.uint8)
    mask[5, 5] = 1  # single-pixel speck
    mask[50:52, 10:12] = 1  # 2x2 speck
    out = open_close(mask, 3, 1)
    assert out[5, 5] == 0 and out[50:52, 10:12].sum() == 0
    assert out[32, 32] == 1 and out.sum() > 0.9 * disk((64, 64), (32, 32), 8).sum()


def test_closing_links_a_one_pixel_gap():
    mask = np.zeros((32, 32), np.uint8)
    mask[10:20, 5:15] = 1
    mask[10:20, 16:26] = 1  # column 15 is a 1-px gap
    assert largest_component(mask).sum() == 100  # two components before closing
    closed = open_close(mask, 1, 3)
    assert closed[12:18, 15].all()
    assert largest_component(closed).sum() >= 200


def test_largest_component_kept_and_tie_goes_to_raster_first():
    mask = np.zeros((20, 20), np.uint8)
    mask[1:3, 1:3] = 1  # 4 px
    mask[10:15, 10:15] = 1  # 25 px
    out = largest_component(mask)
    assert out.sum() == 25 and out[12, 12] == 1 and out[1, 1] == 0
    tie = np.zeros((20, 20), np.uint8)
    tie[10:12, 1:3] = 1
    tie[1:3, 10:12] = 1  # raster-first: rows 1-2
    kept = largest_component(tie)
    assert kept[1, 10] == 1 and kept[10, 1] == 0
    assert largest_component(np.zeros((5, 5), np.uint8)).sum() == 0


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 30), st.integers(0, 40)), min_size=1, max_size=60, unique=True))
def test_centroid_is_exact_mean_pixel(pixels):
    mask = np.zeros((31, 41), np.uint8)
    rows = np.array([p[0] for p in pixels])
    cols = np.array([p[1] for p in pixels])
    mask[rows, cols] = 1
    x, y = centroid_px(mask)
    assert x == pytest.approx(cols.mean(), abs=1e-12) and y == pytest.approx(rows.mean(), abs=1e-12)


def test_centroid_of_empty_mask_is_none():
    assert centroid_px(np.zeros((4, 4), np.uint8)) is None


def test_postprocess_confident_disk_is_accepted_with_true_centroid():
    prob = 0.02 + 0.96 * disk((64, 64), (40.0, 22.0), 7)
    res = postprocess(prob)
    assert res.accepted and res.verdict is Verdict.ACCEPTED and res.reason == "accepted"
    assert res.centroid_px == pytest.approx((40.0, 22.0), abs=1e-9)
    assert res.confidence > 0.8
    assert res.mask.dtype == np.uint8 and res.mask.shape == (64, 64)


def test_postprocess_removes_rival_blob_but_lowers_confidence():
    one = 0.95 * disk((64, 64), (20, 20), 7)
    two = one + 0.95 * disk((64, 64), (48, 48), 6)
    r1, r2 = postprocess(one), postprocess(two)
    assert r2.centroid_px == pytest.approx((20.0, 20.0))
    assert r2.scores["concentration"] < 0.7 < r1.scores["concentration"]
    assert r2.confidence < r1.confidence


def test_barely_above_threshold_is_rejected():
    prob = 0.55 * disk((64, 64), (32, 32), 8)
    res = postprocess(prob)
    assert res.centroid_px is not None
    assert not res.accepted and res.verdict is Verdict.LOW_CONFIDENCE


@pytest.mark.parametrize(
    ("prob", "verdict"),
    [
        (np.full((64, 64), np.nan, np.float32), Verdict.INVALID_INPUT),
        (np.where(np.eye(64) > 0, np.inf, 0.9), Verdict.INVALID_INPUT),
        (np.zeros((64, 64), np.float32), Verdict.NO_VEIN),
        (np.full((64, 64), 0.3, np.float32), Verdict.NO_VEIN),
    ],
)
def test_invalid_or_empty_maps_give_no_vein_with_zero_confidence(prob, verdict):
    res = postprocess(prob)
    assert res.verdict is verdict and res.confidence == 0.0 and not res.accepted
    assert res.centroid_px is None and res.mask.sum() == 0


def test_area_plausibility():
    assert postprocess(np.ones((64, 64))).verdict is Verdict.AREA_TOO_LARGE
    small = postprocess(
        0.95 * disk((64, 64), (32, 32), 1.0), PostprocessConfig(open_kernel_px=1, min_area_fraction=0.01)
    )
    assert small.verdict is Verdict.AREA_TOO_SMALL and not small.accepted


def test_teacher_student_disagreement_lowers_confidence():
    prob = 0.95 * disk((64, 64), (32, 32), 8)
    agree = postprocess(prob, disagreement=np.zeros_like(prob))
    disagree = postprocess(prob, disagreement=0.4 * disk((64, 64), (32, 32), 8))
    assert agree.accepted and agree.scores["agreement"] == 1.0
    assert disagree.scores["agreement"] == pytest.approx(0.2, abs=1e-6)
    assert not disagree.accepted


def test_bad_shapes_and_configs_raise_clearly():
    with pytest.raises(SegmentationError, match="2-D"):
        postprocess(np.zeros((2, 64, 64)))
    with pytest.raises(SegmentationError, match="disagreement"):
        postprocess(np.zeros((64, 64)), disagreement=np.zeros((32, 32)))
    with pytest.raises(ValueError, match="odd"):
        PostprocessConfig(open_kernel_px=4)
    with pytest.raises(ValueError, match="threshold"):
        PostprocessConfig(threshold=1.5)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_random_maps_never_crash_and_stay_in_range(seed):
    rng = np.random.default_rng(seed)
    prob = rng.random((64, 64)).astype(np.float32) ** rng.uniform(0.2, 5)
    res = postprocess(prob)
    assert 0.0 <= res.confidence <= 1.0 and not math.isnan(res.confidence)
    assert set(np.unique(res.mask)) <= {0, 1}
    assert (res.centroid_px is None) == (res.area_px == 0)
    assert res.accepted <= (res.confidence >= DEFAULT_CONFIG.accept_confidence)


def test_area_opening_removes_specks_but_keeps_a_flattened_vein():
    from app.segmentation.postprocess import area_open

    mask = np.zeros((64, 64), np.uint8)
    mask[30:32, 10:30] = 1  # a compressed vein, 2 px high
    mask[5, 5] = 1  # 1-px speck
    mask[50, 50:52] = 1  # 2-px speck
    out = area_open(mask, 3)
    assert out[5, 5] == 0 and out[50, 50:52].sum() == 0
    assert out[30:32, 10:30].all()
    assert open_close(mask, 3, 1)[30:32, 10:30].sum() == 0  # a 3x3 opening erases it
    flat = postprocess(0.95 * mask.astype(np.float64))
    assert flat.centroid_px == pytest.approx((19.5, 30.5))
    structural = postprocess(0.95 * mask.astype(np.float64), PostprocessConfig(opening="structural"))
    assert structural.verdict is Verdict.NO_VEIN
    with pytest.raises(ValueError, match="opening"):
        PostprocessConfig(opening="tophat")


def test_hysteresis_growth_extends_the_found_mask_only():
    prob = np.zeros((24, 24), np.float32)
    prob[8:13, 8:13] = 0.8  # the vein found at 0.5
    rim = np.zeros_like(prob, bool)
    rim[7:14, 7:14] = True
    prob[rim & (prob == 0)] = 0.4  # its rim, 1 px wide
    prob[8:13, 14:22] = 0.4  # a plateau touching the rim, reaching 8 px further
    prob[19:22, 2:5] = 0.45  # a separate low blob: never a vein on its own
    plain = postprocess(prob)
    grown = postprocess(prob, PostprocessConfig(grow_threshold=0.35, grow_px=2))
    assert plain.area_px == 25
    # the rim joins; the plateau only up to 2 px from the found mask; the blob never
    assert grown.mask[7:14, 7:14].all() and grown.mask[8:13, 14].all()
    assert grown.mask[:, 15:].sum() == 0 and grown.mask[19:22, 2:5].sum() == 0
    assert grown.area_px == int(grown.mask.sum()) > plain.area_px
    assert (grown.verdict, grown.confidence, grown.scores) == (plain.verdict, plain.confidence, plain.scores)
    assert grown.centroid_px == pytest.approx(centroid_px(grown.mask))
    # nothing found at 0.5: growth finds nothing either
    low_only = np.where(prob > 0.5, 0.45, prob).astype(np.float32)
    assert postprocess(low_only, PostprocessConfig(grow_threshold=0.35)).verdict is Verdict.NO_VEIN
    with pytest.raises(ValueError, match="grow_threshold"):
        PostprocessConfig(grow_threshold=0.5)
    with pytest.raises(ValueError, match="grow_px"):
        PostprocessConfig(grow_threshold=0.3, grow_px=0)
