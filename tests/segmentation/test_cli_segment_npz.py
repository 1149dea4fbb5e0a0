"""`venibot segment` end to end on a temporary npz."""

import numpy as np
import pytest
import torch

from app.cli import main
from app.segmentation.inference import simulated_calibration_frames
from app.segmentation.model import build_model
from app.segmentation.weights import save_weights


def _segment(source, out, weights) -> list[str]:
    """``venibot segment`` arguments on the reference back-end."""
    return [
        "segment",
        "--source",
        str(source),
        "--output",
        str(out),
        "--weights",
        str(weights),
        "--backend",
        "torch-fp32",
    ]


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    return save_weights(tmp_path_factory.mktemp("w") / "w.safetensors", build_model().eval())


def test_segment_npz_end_to_end(weights, tmp_path, capsys):
    frames = simulated_calibration_frames(5, seed=21)
    frames[2] = 0  # a black frame: no vein, NaN centroid row
    big = np.stack([np.kron(f, np.ones((2, 2), np.uint8)) for f in frames])  # 140 x 140 input
    src = tmp_path / "in.npz"
    np.savez(src, frames=big)
    out = tmp_path / "out" / "seg.npz"
    rc = main(
        ["segment", "--source", str(src), "--output", str(out), "--weights", str(weights), "--backend", "torch-fp32"]
    )
    assert rc == 0
    d = np.load(out)
    assert d["masks"].shape == (5, 140, 140) and d["masks"].dtype == np.uint8
    assert set(np.unique(d["masks"])) <= {0, 1}
    assert d["centroids"].shape == (5, 2) and d["centroids"].dtype == np.float64
    assert np.isnan(d["centroids"][2]).all() and d["reason"][2] == "invalid_input"
    assert d["confidence"][2] == 0.0 and not d["accepted"][2]
    assert d["indices"].tolist() == [0, 1, 2, 3, 4]
    found = ~np.isnan(d["centroids"][:, 0])
    for i in np.flatnonzero(found):  # centroid lies inside the input frame, consistent with the mask
        x, y = d["centroids"][i]
        assert 0 <= x < 140 and 0 <= y < 140
        rows, cols = np.nonzero(d["masks"][i])
        assert abs(cols.mean() - x) < 2.0 and abs(rows.mean() - y) < 2.0
    err = capsys.readouterr().err
    assert "5 frames" in err and "torch-fp32" in err
    assert "segment: verifying w.safetensors, building and validating its engine" in err  # not a silent wait


def test_frames_limit_and_bad_arguments(weights, tmp_path, capsys):
    src = tmp_path / "in.npz"
    np.savez(src, frames=simulated_calibration_frames(4, seed=22))
    out = tmp_path / "o.npz"
    args = ["segment", "--source", str(src), "--output", str(out), "--weights", str(weights), "--backend", "torch-fp32"]
    assert main([*args, "--frames", "2"]) == 0
    assert np.load(out)["masks"].shape[0] == 2
    assert "%|" in capsys.readouterr().err  # the progress bar
    assert main([*args, "--frames", "2", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "segment: 2 frames" in err and "%|" not in err
    assert main([*args, "--frames", "0"]) == 2
    assert "--frames" in capsys.readouterr().err
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file at all")
    assert main(["segment", "--source", str(src), "--output", str(out), "--weights", str(bad)]) == 2
    msg = capsys.readouterr().err.strip().splitlines()[-1]
    assert msg.startswith("venibot segment: error:") and "safetensors" in msg
    assert main(_segment(tmp_path / "missing.npz", out, weights)) == 2


def test_segment_live_sim_source_needs_and_honours_frames(weights, tmp_path, capsys):
    out = tmp_path / "sim.npz"
    base = ["segment", "--source", "sim:", "--output", str(out), "--weights", str(weights), "--backend", "torch-fp32"]
    assert main(base) == 2
    assert "--frames" in capsys.readouterr().err
    assert main([*base, "--frames", "3"]) == 0
    d = np.load(out)
    assert d["masks"].shape == (3, 70, 70) and d["centroids"].shape == (3, 2)
    assert d["indices"].tolist() == [0, 1, 2]


def test_a_video_file_is_segmented_to_its_end_without_frames(weights, tmp_path, capsys):
    # OpenCV learns a video's length only by reading it through: a file, not a live source.
    import cv2

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (96, 80))
    assert writer.isOpened()
    for f in simulated_calibration_frames(6, seed=23):
        writer.write(cv2.cvtColor(cv2.resize(f, (96, 80)), cv2.COLOR_GRAY2BGR))
    writer.release()
    out = tmp_path / "video.npz"
    args = _segment(path, out, weights)
    assert main(args) == 0
    d = np.load(out)
    assert d["masks"].shape == (6, 80, 96) and d["indices"].tolist() == list(range(6))
    assert "6 frames" in capsys.readouterr().err
    assert main([*args, "--frames", "4"]) == 0
    assert np.load(out)["masks"].shape[0] == 4


def test_a_matlab_file_is_segmented_at_its_frame_size(weights, tmp_path, capsys):
    import scipy.io

    frames = np.stack([np.kron(f, np.ones((2, 1), np.uint8)) for f in simulated_calibration_frames(3, seed=24)])
    path = tmp_path / "sim.mat"  # MATLAB's layout: frames(:, :, k), 140 x 70
    scipy.io.savemat(path, {"bmode": np.moveaxis(frames, 0, -1)})
    out = tmp_path / "mat.npz"
    assert main([*_segment(f"{path}?layout=hwn", out, weights)]) == 0
    d = np.load(out)
    assert d["masks"].shape == (3, 140, 70) and d["centroids"].shape == (3, 2)
    assert "3 frames" in capsys.readouterr().err


def test_a_dicom_cine_loop_is_segmented_at_its_frame_size(weights, tmp_path, capsys):
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    sim = simulated_calibration_frames(3, seed=25)
    frames = np.full((3, 80, 160), 255, np.uint8)  # the scanner's screen: a white band of text around
    frames[:, 6:76, 12:152] = np.stack([np.kron(f, np.ones((1, 2), np.uint8)) for f in sim])
    ds = Dataset()
    ds.file_meta = FileMetaDataset()
    ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds.file_meta.MediaStorageSOPClassUID = ds.SOPClassUID = "1.2.840.10008.5.1.4.1.1.3.1"  # US multi-frame
    ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID = generate_uid()
    ds.Modality, ds.FrameTime = "US", 33.3
    ds.set_pixel_data(frames, "MONOCHROME2", 8)
    region = Dataset()  # where the B-mode image lies on the screen
    region.RegionSpatialFormat, region.RegionDataType, region.RegionFlags = 1, 1, 0
    region.RegionLocationMinX0, region.RegionLocationMinY0 = 12, 6
    region.RegionLocationMaxX1, region.RegionLocationMaxY1 = 151, 75
    ds.SequenceOfUltrasoundRegions = [region]
    path = tmp_path / "loop.dcm"
    ds.save_as(path, enforce_file_format=True)
    out, whole = tmp_path / "dcm.npz", tmp_path / "whole.npz"
    assert main(_segment(path, out, weights)) == 0
    assert main(_segment(f"{path}?crop=0", whole, weights)) == 0
    d, w = np.load(out), np.load(whole)
    assert d["masks"].shape == (3, 80, 160) and d["centroids"].shape == (3, 2)  # on the file's whole frame
    assert d["masks"][:, :6].sum() == d["masks"][:, 76:].sum() == d["masks"][:, :, :12].sum() == 0
    found = ~np.isnan(d["centroids"][:, 0])
    assert found.any()
    for i in np.flatnonzero(found):  # the centroid is the mask's, in the whole frame's pixels
        rows, cols = np.nonzero(d["masks"][i])
        assert abs(cols.mean() - d["centroids"][i, 0]) < 2 and abs(rows.mean() - d["centroids"][i, 1]) < 2
    assert w["masks"].shape == (3, 80, 160)
    assert "3 frames" in capsys.readouterr().err
    # the same frames exported one file each, as a series, written in another order
    series = tmp_path / "export" / "DICOM" / "SE000"
    series.mkdir(parents=True)
    uid = generate_uid()
    for k in (2, 0, 1):
        one = ds.copy()
        one.SOPInstanceUID = one.file_meta.MediaStorageSOPInstanceUID = generate_uid()
        one.SOPClassUID = one.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.6.1"  # US image
        one.SeriesInstanceUID, one.InstanceNumber = uid, k + 1
        one.set_pixel_data(frames[k], "MONOCHROME2", 8)
        one.pop("NumberOfFrames", None)
        one.save_as(series / f"IM_{5 - k:04d}", enforce_file_format=True)
    folder_out = tmp_path / "series.npz"
    assert main(_segment(tmp_path / "export", folder_out, weights)) == 0
    f = np.load(folder_out)
    np.testing.assert_array_equal(f["masks"], d["masks"])  # the frames in InstanceNumber order, cut alike
    np.testing.assert_array_equal(f["centroids"], d["centroids"])


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """A teacher/student weights file (two different random networks)."""
    torch.manual_seed(1)
    return save_weights(
        tmp_path_factory.mktemp("w") / "mt.safetensors",
        {"teacher": build_model().eval(), "student": build_model().eval()},
        primary="teacher",
    )


def test_uncertainty_maps_are_written(pair, tmp_path):
    src = tmp_path / "in.npz"
    np.savez(src, frames=simulated_calibration_frames(2, seed=23))
    out = tmp_path / "o.npz"
    args = ["segment", "--source", str(src), "--output", str(out), "--weights", str(pair), "--backend", "torch-fp32"]
    assert main([*args, "--uncertainty"]) == 0
    d = np.load(out)
    assert d["uncertainty"].shape == (2, 70, 70) and d["uncertainty"].dtype == np.float16
    assert float(d["uncertainty"].max()) > 0
    big = np.stack([np.kron(f, np.ones((2, 2), np.uint8)) for f in simulated_calibration_frames(2, seed=23)])
    np.savez(src, frames=big)  # 140 x 140: the maps come back at the input size, like the masks
    assert main([*args, "--uncertainty"]) == 0
    d = np.load(out)
    assert d["uncertainty"].shape == (2, 140, 140) and d["masks"].shape == (2, 140, 140)


def test_a_frame_with_nan_pixels_keeps_its_row(pair, tmp_path, caplog):
    # One row per frame of the file, so the output lines up with the file's own masks.
    frames = np.stack([np.kron(f, np.ones((2, 2), np.uint8)) for f in simulated_calibration_frames(3, seed=25)])
    frames = frames.astype(np.float32)
    frames[1, 5, 5] = np.nan
    src = tmp_path / "in.npz"
    np.savez(src, frames=frames)
    out = tmp_path / "o.npz"
    args = ["segment", "--source", str(src), "--output", str(out), "--weights", str(pair), "--backend", "torch-fp32"]
    assert main([*args, "--uncertainty"]) == 0
    d = np.load(out)
    assert d["indices"].tolist() == [0, 1, 2] and d["masks"].shape == (3, 140, 140)
    assert d["reason"][1] == "invalid_input" and np.isnan(d["centroids"][1]).all()
    assert d["confidence"][1] == 0.0 and not d["accepted"][1] and not d["masks"][1].any()
    assert d["uncertainty"].shape == (3, 140, 140) and not d["uncertainty"][1].any()
    assert "frame 1 has NaN/inf pixels; delivered blank, flagged doubtful" in caplog.text


def test_frames_of_several_sizes_come_back_on_one_grid(pair, tmp_path):
    import cv2

    folder = tmp_path / "frames"
    folder.mkdir()
    for i, (f, size) in enumerate(zip(simulated_calibration_frames(2, seed=24), [(140, 140), (96, 128)], strict=True)):
        cv2.imwrite(str(folder / f"f{i}.png"), cv2.resize(f, (size[1], size[0])))
    out = tmp_path / "o.npz"
    args = ["segment", "--source", str(folder), "--output", str(out), "--weights", str(pair), "--backend", "torch-fp32"]
    assert main([*args, "--uncertainty"]) == 0
    d = np.load(out)
    assert d["masks"].shape == (2, 70, 70) and d["uncertainty"].shape == (2, 70, 70)
    assert d["centroids"].shape == (2, 2)


def test_backend_choices_are_the_runtime_back_ends():
    import argparse

    from app.cli import segment as cli_segment
    from app.segmentation.runtime import Backend

    parser = argparse.ArgumentParser()
    cli_segment.register(parser.add_subparsers())
    sub = parser._subparsers._group_actions[0].choices["segment"]
    (action,) = [a for a in sub._actions if a.dest == "backend"]
    assert action.choices == ["auto", *(b.value for b in Backend)]


@pytest.mark.parametrize("flag", [[], ["--no-grain-matching"]])
def test_grain_matching_is_on_unless_switched_off(weights, tmp_path, monkeypatch, flag):
    import app.segmentation.inference as inference

    calls = []
    real = inference.match_grain
    monkeypatch.setattr(inference, "match_grain", lambda img: (calls.append(1), real(img))[1])
    src = tmp_path / "in.npz"
    np.savez(src, frames=np.random.default_rng(0).integers(0, 256, (3, 70, 70), dtype=np.uint8))
    args = ["segment", "--source", str(src), "--output", str(tmp_path / "o.npz"), "--weights", str(weights)]
    assert main([*args, "--backend", "torch-fp32", *flag]) == 0
    assert len(calls) == (0 if flag else 3)


def _dice(a, b) -> float:
    a, b = a > 0, b > 0
    return 2.0 * (a & b).sum() / (a.sum() + b.sum())


def test_frames_with_masks_are_scored_at_the_size_they_were_read(weights, tmp_path, capsys):
    import json

    import cv2

    frames = simulated_calibration_frames(6, seed=23).astype(np.float32)
    frames[2] = np.nan  # unreadable: its row is "no vein", and it counts as a miss
    big = np.stack([cv2.resize(f, (140, 140), interpolation=cv2.INTER_LINEAR) for f in frames])
    truth = np.zeros((6, 140, 140), np.uint8)
    truth[:, 50:90, 40:100] = 1  # a broad blob, so that a random network overlaps some of it
    truth[4] = 0  # vein-free
    truth[5, 60:62, 70:73] = 1
    src = tmp_path / "in.npz"
    np.savez(src, frames=big, masks=truth, volunteer=np.array([0, 0, 0, 7, 7, 7]))
    out, report = tmp_path / "seg.npz", tmp_path / "r" / "scores.json"
    assert main([*_segment(src, out, weights), "--report", str(report)]) == 0
    d = np.load(out)
    assert d["scored"].all() and d["has_vein"].tolist() == [True, True, True, True, False, True]
    found = ~np.isnan(d["centroids"][:, 0])
    assert not found[2] and d["dice"][2] == 0.0 and np.isnan(d["centroid_error_px"][2])
    assert np.isnan(d["dice"][4]) and np.isnan(d["centroid_error_px"][4])
    for i in (0, 1, 3, 5):  # on the 140 x 140 grid of the file, against the file's own masks
        assert d["dice"][i] == pytest.approx(_dice(d["masks"][i], truth[i]) if found[i] else 0.0, abs=1e-9)
        if found[i]:
            rows, cols = np.nonzero(truth[i])
            assert d["centroid_error_px"][i] == pytest.approx(
                np.hypot(*(d["centroids"][i] - (cols.mean(), rows.mean())))
            )
        else:
            assert np.isnan(d["centroid_error_px"][i])
    r = json.loads(report.read_text())
    vein = d["has_vein"]
    assert r["frames_scored"] == 6 and r["vein_frames"] == 5 and r["vein_free_frames"] == 1
    assert r["dice"]["mean"] == pytest.approx(np.nanmean(d["dice"][vein]))
    assert r["failures"] == int((vein & ~found).sum()) and r["false_positives"] == int(found[4])
    assert r["centroid_error_detected_px"]["n"] == int((vein & found).sum())
    acc = d["accepted"].astype(bool)
    assert r["accepted"] == int((acc & vein).sum()) and r["false_accepts"] == int(acc[4])
    assert r["wrong_target_accepts"] == int((acc & vein & found & (d["dice"] == 0.0)).sum())
    assert list(r["per_volunteer"]) == ["0", "7"]  # and the same per volunteer
    v7 = r["per_volunteer"]["7"]
    assert (v7["frames_scored"], v7["vein_frames"], v7["vein_free_frames"]) == (3, 2, 1)
    assert v7["dice"]["mean"] == pytest.approx(np.nanmean(d["dice"][3:][vein[3:]]))
    assert v7["failures"] + r["per_volunteer"]["0"]["failures"] == r["failures"]
    err = capsys.readouterr().err
    assert "scored against the source's masks on 6 frames (5 with a vein, 1 vein-free): DSC" in err
    assert f"{r['wrong_target_accepts']} masks off the vein" in err


def test_only_frames_with_a_mask_are_scored_and_no_masks_means_no_scores(weights, tmp_path, capsys):
    import cv2

    frames = simulated_calibration_frames(3, seed=24)
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"f{k}.png"), f)
    mask = np.zeros((70, 70), np.uint8)
    cv2.imwrite(str(tmp_path / "f1_mask.png"), mask)  # f1 labeled vein-free; f0 and f2 unlabeled
    out = tmp_path / "seg.npz"
    assert main(_segment(tmp_path, out, weights)) == 0
    d = np.load(out)
    assert d["scored"].tolist() == [False, True, False] and not d["has_vein"].any()
    assert "on 1 frames (0 with a vein, 1 vein-free)" in capsys.readouterr().err
    plain = tmp_path / "plain.npz"
    np.savez(plain, frames=frames)
    assert main([*_segment(plain, out, weights), "--report", str(tmp_path / "r.json")]) == 0
    assert "scored" not in np.load(out) and not (tmp_path / "r.json").exists()
    assert "carries no masks; nothing to score" in capsys.readouterr().err
    assert main([*_segment(plain, out, weights), "--report", str(tmp_path / "r.txt")]) == 2


def test_a_kept_mask_is_its_box_and_gives_back_the_mask_exactly():
    from app.cli.segment import _BoxMask

    rng = np.random.default_rng(3)
    for _ in range(20):
        m = np.zeros((48, 64), np.uint8)
        y, x = rng.integers(0, 40, 2)
        m[y : y + rng.integers(1, 8), x : x + rng.integers(1, 20)] = 1
        m[rng.integers(0, 48), rng.integers(0, 64)] = 1  # a stray pixel widens the box
        kept = _BoxMask.of(m)
        np.testing.assert_array_equal(kept.dense(), m)
        assert kept.box.size < m.size or m.all()
    empty = _BoxMask.of(np.zeros((480, 640), np.uint8))
    assert empty.box is None and empty.dense().shape == (480, 640) and not empty.dense().any()
