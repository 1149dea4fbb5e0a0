"""``?roi=x0,y0,x1,y1``: the ultrasound picture cut out of a larger one (a grabbed scanner screen)."""

from __future__ import annotations

import numpy as np
import pytest

from app.errors import SourceError
from app.imaging.sources import ImageNormalizer, check_roi, make_source, open_source


def _screens(n: int = 3, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Frames of 120 x 160 px: a 70 x 90 picture at (x 30, y 20) inside a scanner's screen
    (text bars, a scale), and vein masks drawn on the whole screen."""
    rng = np.random.default_rng(seed)
    screens = np.zeros((n, 120, 160), np.uint8)
    screens[:, 2:10, 5:150] = 255  # the scanner's header text
    screens[:, 20:90, 140:145] = 200  # a depth scale beside the picture
    screens[:, 20:90, 30:120] = (rng.random((n, 70, 90)) * 180).astype(np.uint8)
    masks = np.zeros_like(screens)
    for k in range(n):
        masks[k, 40 + 3 * k : 50 + 3 * k, 60:80] = 1
    return screens, masks


def test_roi_text_and_values_and_the_errors_for_bad_ones():
    assert check_roi("u", "30,20,120,90") == (30, 20, 120, 90)
    assert check_roi("u", [30, 20, 120, 90]) == (30, 20, 120, 90) and check_roi("u", None) is None
    for bad in ("30,20,120", "30,20,20,90", "-1,0,5,5", "a,b,c,d", "0.5,0,5,5", [0, 0, 5]):
        with pytest.raises(SourceError, match="roi must be x0,y0,x1,y1"):
            check_roi("u", bad)


def test_a_file_source_cuts_frames_and_whole_frame_masks_to_the_roi(tmp_path):
    screens, masks = _screens()
    np.savez(tmp_path / "s.npz", frames=screens, masks=masks)
    with open_source(f"{tmp_path / 's.npz'}?roi=30,20,120,90", fps=0) as src:
        got = list(src)
    assert len(got) == 3
    for k, f in enumerate(got):
        np.testing.assert_array_equal(f.meta["native_image"], screens[k, 20:90, 30:120])
        np.testing.assert_array_equal(f.meta["native_mask"], masks[k, 20:90, 30:120])
        assert f.meta["crop_px"] == (30, 20) and f.meta["uncropped_shape"] == (120, 160)
    norm = ImageNormalizer("u", roi=(30, 20, 120, 90))  # a mask of the picture alone (an OpenIGTLink label)
    np.testing.assert_array_equal(norm.binary_mask(masks[0, 20:90, 30:120]), masks[0, 20:90, 30:120])
    with pytest.raises(SourceError, match="lies outside the mask of 100 x 50 px"):
        norm.binary_mask(np.zeros((50, 100), np.uint8))
    src = open_source(f"{tmp_path / 's.npz'}?roi=30,20,200,90", fps=0)
    with pytest.raises(SourceError, match="lies outside the image of 160 x 120 px"):
        src.read(1.0)
    src.close()


def test_venibot_segment_puts_masks_and_centroids_back_on_the_whole_screen(tmp_path, monkeypatch):
    import torch

    from app.cli import main
    from app.segmentation.model import build_model
    from app.segmentation.weights import save_weights

    monkeypatch.setenv("VENIBOT_CACHE_DIR", str(tmp_path / "cache"))
    torch.manual_seed(0)
    weights = save_weights(tmp_path / "w.safetensors", build_model().eval())
    screens, masks = _screens(4, seed=2)
    np.savez(tmp_path / "screen.npz", frames=screens, masks=masks)
    np.savez(tmp_path / "picture.npz", frames=screens[:, 20:90, 30:120], masks=masks[:, 20:90, 30:120])
    whole, alone = tmp_path / "whole.npz", tmp_path / "alone.npz"
    common = ["--weights", str(weights), "--backend", "torch-fp32", "--no-progress"]
    assert (
        main(["segment", "--source", f"{tmp_path / 'screen.npz'}?roi=30,20,120,90", "--output", str(whole), *common])
        == 0
    )
    assert main(["segment", "--source", str(tmp_path / "picture.npz"), "--output", str(alone), *common]) == 0
    w, a = np.load(whole), np.load(alone)
    assert w["masks"].shape == (4, 120, 160) and a["masks"].shape == (4, 70, 90)
    assert a["masks"].any()  # something to place (an untrained network masks its own blobs)
    np.testing.assert_array_equal(w["masks"][:, 20:90, 30:120], a["masks"])
    outside = w["masks"].copy()
    outside[:, 20:90, 30:120] = 0
    assert not outside.any()  # nothing on the scanner's text or scale
    np.testing.assert_allclose(w["centroids"], a["centroids"] + [30.0, 20.0], equal_nan=True)
    np.testing.assert_allclose(w["dice"], a["dice"], equal_nan=True)  # scored on the picture, both ways


def test_camera_and_openigtlink_uris_take_the_roi():
    cam = make_source("camera:0?roi=30,20,120,90")
    assert cam._normalizer.roi == (30, 20, 120, 90)
    with pytest.raises(SourceError, match="roi must be"):
        make_source("camera:0?roi=30,20")
    with pytest.raises(SourceError, match="is not a number"):
        make_source("camera:0?open_timeout_s=soon")
    igtl = make_source("igtl://127.0.0.1:18944?roi=30,20,120,90")
    assert igtl._normalizer.roi == (30, 20, 120, 90)
    with pytest.raises(SourceError, match="roi must be"):
        make_source("igtl://127.0.0.1:18944?roi=1,2,3")


def test_a_roi_inside_a_dicoms_own_region_maps_back_onto_the_whole_frame(tmp_path):
    from test_sources_dicom import _loop, _region, _us

    frames = _loop(2, seed=3)  # 60 x 80, the scanner's region at x 5..74, y 8..57
    ds = _us(frames)
    ds.SequenceOfUltrasoundRegions = [_region(5, 8, 74, 57, (0.02, 0.03))]
    path = tmp_path / "loop.dcm"
    ds.save_as(path, enforce_file_format=True)
    with open_source(f"{path}?roi=10,4,50,40", fps=0) as src:
        f = next(iter(src))
    np.testing.assert_array_equal(f.meta["native_image"], frames[0][8 + 4 : 8 + 40, 5 + 10 : 5 + 50])
    assert f.meta["crop_px"] == (15, 12) and f.meta["uncropped_shape"] == (60, 80)
