"""Speckle-grain matching: the correlation model, the trigger, and the engine's use of it."""

import math

import cv2
import numpy as np
import pytest
import torch

from app.segmentation.augment import resize_frame
from app.segmentation.grain import (
    REFERENCE_MEDIAN_GREY,
    REFERENCE_RHO,
    TRIGGER_RHO_X,
    lag1_correlation,
    match_grain,
    matching_sigma_px,
)
from app.segmentation.inference import Segmenter, simulated_calibration_frames
from app.segmentation.model import build_model
from app.segmentation.weights import save_weights


def white(shape=(256, 256), seed=0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.5, 0.1, shape).astype(np.float32)


def blurred(img: np.ndarray, sx: float, sy: float) -> np.ndarray:
    k = tuple(2 * math.ceil(4 * s) + 1 for s in (sx, sy))
    return cv2.GaussianBlur(img, k, sigmaX=sx, sigmaY=sy)


def test_white_speckle_has_no_lag1_correlation():
    rx, ry = lag1_correlation(white())
    assert abs(rx) < 0.05 and abs(ry) < 0.05


@pytest.mark.parametrize("sigma", [0.8, 1.2])
def test_blurred_speckle_follows_the_gaussian_model(sigma):
    # Gaussian-blurred white noise: lag-1 correlation exp(-1 / (4 sigma^2)).
    rx, ry = lag1_correlation(blurred(white(), sigma, sigma))
    expected = math.exp(-1.0 / (4.0 * sigma**2))
    assert rx == pytest.approx(expected, abs=0.05) and ry == pytest.approx(expected, abs=0.05)


def test_matching_sigma_reaches_the_reference():
    img = blurred(white(seed=1), 0.4, 0.4)
    rx, ry = lag1_correlation(img)
    # Within 0.1, a little under: the trend removal and the sampled kernel lower the
    # measured correlation against the continuous model.
    out = blurred(img, matching_sigma_px(rx, 0.9), matching_sigma_px(ry, 0.7))
    mx, my = lag1_correlation(out)
    assert 0.8 < mx <= 0.9 + 0.02 and 0.6 < my <= 0.7 + 0.02
    assert matching_sigma_px(0.95, 0.9) == 0.0  # already coarser: never sharpened
    assert matching_sigma_px(-0.2, 0.5) == pytest.approx(matching_sigma_px(0.0, 0.5))


def test_fine_speckle_is_smoothed_to_the_simulator_grain():
    img = white((64, 64), seed=2)
    out, grain = match_grain(img)
    assert grain.applied and grain.rho_x < TRIGGER_RHO_X
    assert grain.sigma_x_px > grain.sigma_y_px > 0  # the simulator's grain is longer laterally
    rx, ry = lag1_correlation(out)
    assert rx > 0.8 and rx > ry
    assert out.shape == img.shape and out.dtype == np.float32 and np.isfinite(out).all()
    # Grey levels: moved to the simulator's median by a shift, contrast left as blurred.
    assert float(np.median(out)) == pytest.approx(REFERENCE_MEDIAN_GREY, abs=1e-3)
    assert grain.grey_shift == pytest.approx(REFERENCE_MEDIAN_GREY - float(np.median(out - grain.grey_shift)), abs=1e-3)
    assert 0 < float(out.std()) < float(img.std())
    unshifted, g2 = match_grain(img, reference_median=None)
    assert g2.grey_shift == 0.0 and np.allclose(unshifted + grain.grey_shift, out, atol=1e-6)


def test_simulator_frames_pass_untouched():
    for frame in simulated_calibration_frames(12, seed=5):
        img = resize_frame(frame)[0, 0]
        out, grain = match_grain(img)
        assert not grain.applied and out is img
        assert grain.rho_x >= TRIGGER_RHO_X
    assert REFERENCE_RHO[0] > TRIGGER_RHO_X


@pytest.mark.parametrize("img", [np.zeros((64, 64), np.float32), np.full((64, 64), 0.7, np.float32)])
def test_flat_images_are_never_blurred(img):
    out, grain = match_grain(img)
    assert not grain.applied and out is img and (grain.rho_x, grain.rho_y) == (1.0, 1.0)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    return save_weights(tmp_path_factory.mktemp("w") / "w.safetensors", build_model().eval())


@pytest.mark.parametrize("matching", [True, False])
def test_engine_smooths_fine_frames_only_when_asked(weights, matching):
    seg = Segmenter(weights, backend="torch-fp32", grain_matching=matching)
    seen = []
    seg._runner = lambda batch: (seen.append(batch.copy()), np.zeros(batch.shape[2:], np.float32)[None])[1]
    fine = np.clip(np.random.default_rng(3).normal(128, 40, (70, 70)), 0, 255).astype(np.uint8)
    res = seg.segment(fine)
    smoothed = [n for n in res.notes if n.startswith("speckle finer")]
    assert bool(smoothed) == matching
    rx, _ = lag1_correlation(seen[-1][0, 0])
    assert (rx > 0.8) if matching else (rx < TRIGGER_RHO_X)
    sim = simulated_calibration_frames(1, seed=9)[0]
    res = seg.segment(sim)
    assert not [n for n in res.notes if n.startswith("speckle finer")]
    np.testing.assert_array_equal(seen[-1], resize_frame(sim))


@pytest.mark.parametrize("size", [(160, 140), (256, 256)])
def test_upsampled_white_speckle_is_still_matched(size):
    # Interpolation correlates neighbours; after the engine's resize such frames measure
    # ~0.5, still well under the finest simulator grain, so they are smoothed too.
    frame = np.clip(np.random.default_rng(4).normal(128, 40, (70, 70)), 0, 255).astype(np.uint8)
    big = cv2.resize(frame, size, interpolation=cv2.INTER_LINEAR)
    _, grain = match_grain(resize_frame(big)[0, 0])
    assert grain.applied and 0.3 < grain.rho_x < TRIGGER_RHO_X
