"""NIfTI files of frames (``.nii``, ``.nii.gz``) as sources.

Files are written by nibabel as ITK-based tools lay them out: voxel axis i the columns, j the
rows, then the frames (a stack ``x × y × N``, or a time series ``x × y × 1 × T``).
"""

from __future__ import annotations

import gzip

import nibabel as nib
import numpy as np
import pytest

from app.errors import SourceError
from app.imaging.dataset import import_folder, load_dataset
from app.imaging.sequences import SequenceReader, SequenceSource
from app.imaging.source import FRAME_SHAPE
from app.imaging.sources import open_source


def _frames(n: int, shape=(60, 80), seed: int = 0) -> np.ndarray:
    return (np.random.default_rng(seed).random((n, *shape)) * 255).astype(np.uint8)


def _voxels(frames: np.ndarray) -> np.ndarray:
    """(N, rows, cols) -> NIfTI voxel order (x = cols, y = rows, N)."""
    return np.ascontiguousarray(np.moveaxis(frames, 0, -1).swapaxes(0, 1))


def _save(path, data: np.ndarray, zooms=None, units=("mm", "sec"), slope=None) -> None:
    image = nib.Nifti1Image(data, np.eye(4))
    if zooms is not None:
        image.header.set_zooms(zooms)
    image.header.set_xyzt_units(*units)
    if slope is not None:
        image.header.set_slope_inter(*slope)
    nib.save(image, path)


def test_a_compressed_stack_with_a_segmentation_beside_it(tmp_path):
    frames = _frames(5, seed=1)
    masks = np.zeros_like(frames)
    for k in range(5):
        masks[k, 20 + k : 30 + k, 30:50] = 1
    _save(tmp_path / "scan.nii.gz", _voxels(frames), zooms=(0.2, 0.3, 1.0))
    _save(tmp_path / "scan_seg.nii.gz", _voxels(masks))
    with open_source(tmp_path / "scan.nii.gz", fps=0) as src:
        assert isinstance(src, SequenceSource) and src.length == 5
        got = list(src)
    for k, f in enumerate(got):
        assert f.image.shape == FRAME_SHAPE
        np.testing.assert_array_equal(f.meta["native_image"], frames[k])  # rows and columns, not transposed
        np.testing.assert_array_equal(f.meta["native_mask"], masks[k])
        assert f.meta["pixel_spacing_mm"] == pytest.approx((0.3, 0.2))


def test_a_time_series_is_paced_by_its_time_step_and_scale_factors_apply(tmp_path):
    frames = _frames(4, seed=2)
    series = _voxels(frames)[:, :, np.newaxis, :].astype(np.int16)  # x × y × 1 × T
    path = tmp_path / "cine.nii"
    _save(path, series, zooms=(0.3, 0.3, 1.0, 50.0), units=("mm", "msec"), slope=(0.5, 10.0))
    with open_source(path) as src:
        got = list(src)
    assert [round(f.timestamp_s, 3) for f in got] == [0.0, 0.05, 0.1, 0.15]
    reader = SequenceReader(path)
    for k in range(4):  # the pixels the scale factors say, then mapped to grey as any float frame is
        np.testing.assert_allclose(reader.get(k).image, frames[k] * 0.5 + 10.0)
        order = np.argsort(frames[k], axis=None, kind="stable")
        assert (np.diff(got[k].meta["native_image"].reshape(-1)[order].astype(int)) >= 0).all()


def test_a_stack_written_straight_from_numpy_needs_its_layout_said(tmp_path, caplog):
    import logging

    frames = _frames(3, seed=7)
    path = tmp_path / "numpy.nii.gz"
    _save(path, np.ascontiguousarray(np.moveaxis(frames, 0, -1)), zooms=(0.2, 0.3, 1.0))  # rows × cols × N
    caplog.set_level(logging.INFO)
    with open_source(path, fps=0) as src:  # ITK's order by default: transposed, and the log says how to change it
        assert list(src)[0].meta["native_image"].shape == (80, 60)
    assert "?layout=hwn" in caplog.text
    with open_source(f"{path}?layout=hwn&fps=0") as src:
        got = list(src)
    np.testing.assert_array_equal(got[2].meta["native_image"], frames[2])
    assert got[0].meta["pixel_spacing_mm"] == pytest.approx((0.2, 0.3))
    with pytest.raises(SourceError, match="layout='nhw'; expected one of whn, hwn"):
        open_source(f"{path}?layout=nhw")
    (tmp_path / "clip.mha").write_bytes(
        b"NDims = 2\nDimSize = 4 4\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n" + bytes(16)
    )
    with pytest.raises(SourceError, match="unknown option"):
        open_source(f"{tmp_path / 'clip.mha'}?layout=hwn")


def test_rgb_frames_are_converted_to_grey(tmp_path):
    rgb = np.stack([_frames(1, seed=s)[0] for s in (3, 4, 5)], axis=-1)  # rows × cols × 3
    voxels = np.zeros(rgb.shape[1::-1], dtype=[("R", "u1"), ("G", "u1"), ("B", "u1")])
    for c, name in enumerate("RGB"):
        voxels[name] = rgb[..., c].T
    _save(tmp_path / "colour.nii", voxels)
    with open_source(tmp_path / "colour.nii", fps=0) as src:
        (one,) = list(src)
    grey = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    assert np.abs(one.meta["native_image"].astype(float) - grey).max() <= 1.0


def test_bad_nifti_files_are_source_errors(tmp_path):
    _save(tmp_path / "volumes.nii", np.zeros((20, 20, 3, 4), np.uint8))
    with pytest.raises(SourceError, match="a series of volumes"):
        open_source(tmp_path / "volumes.nii")
    _save(tmp_path / "good.nii.gz", _voxels(_frames(3)))
    data = gzip.decompress((tmp_path / "good.nii.gz").read_bytes())
    (tmp_path / "cut.nii.gz").write_bytes(gzip.compress(data[: len(data) // 2]))
    (tmp_path / "junk.nii").write_bytes(b"not NIfTI" * 100)
    for name in ("cut.nii.gz", "junk.nii"):
        with pytest.raises(SourceError, match="NIfTI|truncated|image data"):
            open_source(tmp_path / name)
    _save(tmp_path / "good-label.nii.gz", _voxels(_frames(2)))  # 3D Slicer's label-map name, wrong length
    with pytest.raises(SourceError, match=r"good-label.nii.gz: masks \(2, 60, 80\) do not match"):
        open_source(tmp_path / "good.nii.gz")


def test_dataset_import_takes_a_nifti_stack_and_its_mask_file(tmp_path):
    frames = _frames(3, seed=6)
    masks = np.zeros_like(frames)
    masks[:, 20:30, 30:50] = 1
    root = tmp_path / "real"
    (root / "v1").mkdir(parents=True)
    _save(root / "v1" / "sweep.nii.gz", _voxels(frames))
    _save(root / "v1" / "sweep_mask.nii.gz", _voxels(masks))  # a mask, not three more frames
    d = load_dataset(import_folder(root, tmp_path / "out.npz", progress=False))
    assert len(d) == 3 and d.labeled.all()
    assert (d.masks.sum(axis=(1, 2)) > 0).all()


def _vein_and_artery(frames: np.ndarray, vein: int = 1, artery: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A label map of two structures (as a segmentation tool saves it) and the vein alone."""
    labels = np.zeros_like(frames)
    labels[:, 10:20, 10:25] = vein
    labels[:, 35:45, 50:70] = artery
    return labels, (labels == vein).astype(np.uint8)


def test_a_label_map_of_vein_and_artery_gives_the_vein_when_its_label_is_said(tmp_path, caplog):
    import cv2

    frames = _frames(3, seed=7)
    labels, vein = _vein_and_artery(frames)
    labels[0][labels[0] == 1], vein[0] = 0, 0  # the first frame shows the artery only
    _save(tmp_path / "scan.nii.gz", _voxels(frames))
    _save(tmp_path / "scan_seg.nii.gz", _voxels(labels).astype(np.float32))  # labels stored as floats
    with caplog.at_level("WARNING"), open_source(tmp_path / "scan.nii.gz", fps=0) as src:
        merged = [f.meta["native_mask"] for f in src]
    np.testing.assert_array_equal(np.stack(merged), (labels > 0).astype(np.uint8))  # the default: any label
    assert "labels [1, 2]" in caplog.text and "mask_label" in caplog.text
    for how in (
        {"uri": f"{tmp_path / 'scan.nii.gz'}?mask_label=1"},
        {"uri": tmp_path / "scan.nii.gz", "mask_label": 1},
    ):
        uri = how.pop("uri")
        with open_source(uri, fps=0, **how) as src:
            got = list(src)
        np.testing.assert_array_equal(np.stack([f.meta["native_mask"] for f in got]), vein)
        for k, f in enumerate(got):  # the frame-sized truth too, not the label binarised twice
            resized = cv2.resize(vein[k], FRAME_SHAPE[::-1], interpolation=cv2.INTER_NEAREST)
            np.testing.assert_array_equal(f.truth.mask, resized)
    with open_source(f"{tmp_path / 'scan.nii.gz'}?mask_label=3", fps=0) as src:  # no such structure: no vein
        assert all(not f.truth.mask.any() for f in src)
    for bad in ("0", "vein", "1.5", "-2"):
        with pytest.raises(SourceError, match="mask_label must be a whole number"):
            open_source(f"{tmp_path / 'scan.nii.gz'}?mask_label={bad}", fps=0)


def test_dataset_import_takes_the_vein_label_of_multi_label_masks(tmp_path, caplog):
    import cv2

    frames = _frames(2, seed=8)
    labels, vein = _vein_and_artery(frames, vein=2, artery=1)
    root = tmp_path / "real"
    (root / "v1").mkdir(parents=True)
    _save(root / "v1" / "sweep.nii.gz", _voxels(frames))
    _save(root / "v1" / "sweep_mask.nii.gz", _voxels(labels))
    (root / "v2").mkdir()
    cv2.imwrite(str(root / "v2" / "a.png"), frames[0])
    cv2.imwrite(str(root / "v2" / "a_label.png"), labels[0])
    with caplog.at_level("WARNING"):
        merged = load_dataset(import_folder(root, tmp_path / "any.npz", progress=False))
    assert "labels [1, 2]" in caplog.text
    from app.cli import main

    assert main(["dataset", "import", str(root), "--out", str(tmp_path / "vein.npz"), "--mask-label", "2"]) == 0
    only = load_dataset(tmp_path / "vein.npz")
    assert len(only) == 3 and only.labeled.all()
    resized = [cv2.resize(vein[k], FRAME_SHAPE[::-1], interpolation=cv2.INTER_NEAREST) for k in (0, 1, 0)]
    np.testing.assert_array_equal(only.masks, np.stack(resized))
    assert (merged.masks.sum(axis=(1, 2)) > only.masks.sum(axis=(1, 2))).all()
    with pytest.raises(SourceError, match="mask_label"):
        import_folder(root, tmp_path / "bad.npz", progress=False, mask_label=0)
    assert not (tmp_path / "bad.npz").exists()
