"""Field of view "centre" (the frame's centre at its own scale) and the presence threshold."""

import dataclasses

import numpy as np
import pytest
from test_inference_engine import dark_disk_frame, oracle  # the same frames and oracle network

from app.errors import SegmentationError, WeightsError
from app.segmentation.augment import resize_frame, resize_frames, resize_masks, view_window
from app.segmentation.inference import Segmenter, file_config
from app.segmentation.model import build_model
from app.segmentation.postprocess import DEFAULT_CONFIG, PostprocessConfig, Verdict, postprocess
from app.segmentation.weights import save_weights


@pytest.fixture(scope="module")
def centre_weights(tmp_path_factory):
    path = tmp_path_factory.mktemp("w") / "centre.safetensors"
    info = {"field_of_view": "centre", "postprocess": {"presence_threshold": 0.7}}
    return save_weights(path, build_model().eval(), info=info)


@pytest.fixture(scope="module")
def centre_segmenter(centre_weights):
    seg = Segmenter(centre_weights, backend="torch-fp32")
    seg._runner = oracle
    return seg


def test_view_window_of_a_scanner_frame_is_its_centre_64():
    assert view_window((70, 70), "full") == (slice(0, 70), slice(0, 70))
    assert view_window((70, 70), "centre") == (slice(3, 67), slice(3, 67))
    rows, cols = view_window((140, 210), "centre")  # the same share of a larger frame
    assert (rows.stop - rows.start, cols.stop - cols.start) == (128, 192)
    assert rows.start == 6 and cols.start == 9
    with pytest.raises(SegmentationError, match="field of view"):
        view_window((70, 70), "middle")


def test_centre_view_feeds_the_frame_pixel_for_pixel():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (3, 70, 70), dtype=np.uint8)
    batch = resize_frames(frames, view="centre").numpy()
    assert batch.shape == (3, 1, 64, 64)
    assert np.allclose(batch[:, 0] * 255.0, frames[:, 3:67, 3:67], atol=1e-3)
    assert np.allclose(resize_frame(frames[1], view="centre"), batch[1:2], atol=1e-6)
    masks = (frames > 128).astype(np.uint8)
    assert np.array_equal(resize_masks(masks, view="centre").numpy()[:, 0], masks[:, 3:67, 3:67].astype(np.float32))


def test_file_field_of_view_and_postprocess_values_are_used(centre_segmenter):
    assert centre_segmenter.field_of_view == "centre"
    assert centre_segmenter.config.presence_threshold == 0.7
    assert centre_segmenter.config == dataclasses.replace(DEFAULT_CONFIG, presence_threshold=0.7)


def test_explicit_arguments_override_the_file(centre_weights):
    seg = Segmenter(centre_weights, backend="torch-fp32", field_of_view="full", config=DEFAULT_CONFIG)
    assert seg.field_of_view == "full" and seg.config is DEFAULT_CONFIG


@pytest.mark.parametrize("center", [(35.0, 30.0), (20.4, 50.7)])
def test_centre_view_maps_mask_and_centroid_back_exactly(centre_segmenter, center):
    img = dark_disk_frame((70, 70), center, 5.0)
    res = centre_segmenter.segment(img)
    assert res.mask.shape == (70, 70) and res.accepted, res
    # Pixel for pixel: the mask is the disk, and nothing outside the window has probability.
    truth = img < 100
    assert np.array_equal(res.mask.astype(bool), truth)
    assert res.centroid_px == pytest.approx(center, abs=0.05)
    outside = np.ones((70, 70), bool)
    outside[3:67, 3:67] = False
    assert not res.probability[outside].any()


def test_centre_view_on_the_network_grid_uses_the_window(centre_segmenter):
    # A 64 x 64 frame is post-processed on the network grid, which then covers the frame's
    # centre 59 x 59 (offset 2): the centroid must come back in frame pixels.
    img = dark_disk_frame((64, 64), (30.0, 26.0), 5.0)
    res = centre_segmenter.segment(img)
    assert res.mask.shape == (64, 64) and res.centroid_px is not None
    assert res.centroid_px == pytest.approx((30.0, 26.0), abs=0.6)
    rows, cols = np.nonzero(res.mask)
    assert (cols.mean(), rows.mean()) == pytest.approx((30.0, 26.0), abs=0.6)


def test_a_vein_outside_the_centre_view_is_not_seen(centre_segmenter):
    img = dark_disk_frame((70, 70), (1.0, 35.0), 1.0)
    res = centre_segmenter.segment(img)
    assert res.centroid_px is None and not res.mask.any()


def test_bad_field_of_view_or_postprocess_in_a_file_is_refused(tmp_path):
    bad_view = save_weights(tmp_path / "v.safetensors", build_model().eval(), info={"field_of_view": "zoom"})
    with pytest.raises(SegmentationError, match="field_of_view"):
        Segmenter(bad_view, backend="torch-fp32")
    with pytest.raises(SegmentationError, match="field_of_view"):
        Segmenter(bad_view, backend="torch-fp32", field_of_view="wide")
    with pytest.raises(WeightsError, match="postprocess"):
        file_config({"postprocess": {"presence": 0.5}})
    with pytest.raises(WeightsError, match="postprocess"):
        file_config({"postprocess": {"presence_threshold": 1.5}})
    with pytest.raises(WeightsError, match="postprocess"):
        file_config({"postprocess": [0.5]})
    assert file_config({}) == DEFAULT_CONFIG


def test_presence_threshold_drops_a_faint_component():
    prob = np.zeros((64, 64), np.float32)
    prob[20:30, 20:30] = 0.62
    kept = postprocess(prob, dataclasses.replace(DEFAULT_CONFIG, presence_threshold=0.6))
    assert kept.centroid_px is not None and kept.mask.sum() == 100
    dropped = postprocess(prob, dataclasses.replace(DEFAULT_CONFIG, presence_threshold=0.7))
    assert dropped.centroid_px is None and not dropped.mask.any() and dropped.verdict is Verdict.NO_VEIN
    assert postprocess(prob).centroid_px is not None  # off by default
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="presence_threshold"):
            PostprocessConfig(presence_threshold=bad)
