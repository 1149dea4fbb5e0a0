"""HDF5 files of frames and MATLAB v7.3 ``.mat`` files (HDF5 behind a MAT header) as sources.

Files are written by h5py; a v7.3 file is laid out as MATLAB writes one: a 512-byte user block
holding the MAT header, each variable a dataset in column-major order with its MATLAB_class.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from app.errors import SourceError
from app.imaging.hdf5 import HdfSource
from app.imaging.matfile import MatSource
from app.imaging.source import FRAME_SHAPE
from app.imaging.sources import open_source


def _stack(n: int, shape=(60, 80), seed: int = 0) -> np.ndarray:
    return (np.random.default_rng(seed).random((n, *shape)) * 255).astype(np.uint8)


def _mat73(path, variables: dict) -> None:
    """A MATLAB v7.3 file: MAT header in the user block, variables stored column-major."""
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, (value, cls) in variables.items():
            value = np.asarray(value)
            ds = f.create_dataset(name, data=value.T)  # h5py sees MATLAB's memory order reversed
            ds.attrs["MATLAB_class"] = np.bytes_(cls)
        f.create_group("probe").attrs["MATLAB_class"] = np.bytes_("struct")
    header = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Dec 21 10:00:00 2026 HDF5 schema 1.00 ."
    with open(path, "r+b") as f:
        f.write(header.ljust(116) + bytes(8) + b"\x00\x02IM")


def test_hdf5_from_python_with_groups_masks_and_an_fps_attribute(tmp_path):
    frames = _stack(4)
    masks = np.zeros_like(frames)
    for k in range(4):
        masks[k, 20 + k : 30 + k, 30:45] = 1
    path = tmp_path / "sim.h5"
    with h5py.File(path, "w") as f:
        g = f.create_group("scan")
        g.create_dataset("bmode", data=frames, chunks=(1, 60, 80), compression="gzip").attrs["fps"] = 20.0
        g.create_dataset("masks", data=masks)
        f.create_dataset("rf", data=np.ones((4, 8), np.complex64))  # not B-mode frames: skipped
    with open_source(path, fps=0) as src:
        assert isinstance(src, HdfSource)
        got = list(src)
    assert len(got) == 4
    for k, f in enumerate(got):
        assert f.image.shape == FRAME_SHAPE
        np.testing.assert_array_equal(f.meta["native_image"], frames[k])
        assert f.truth is not None
    rows = [np.nonzero(f.truth.mask)[0].min() for f in got]
    assert rows == sorted(rows) and len(set(rows)) == 4
    with open_source(path) as src:  # the fps attribute paces the replay
        stamps = [f.timestamp_s for f in src]
    assert np.diff(stamps) == pytest.approx([0.05] * 3)


def test_matlab_v73_file_is_read_frame_by_frame_in_matlab_order(tmp_path):
    frames = _stack(4, seed=1)  # (an 8-bit H x W x 3 would be one colour image)
    masks = (frames > 128).astype(np.uint8)
    path = tmp_path / "big.mat"
    _mat73(
        path,
        {
            "frames": (np.moveaxis(frames, 0, -1), "uint8"),  # MATLAB's H x W x N
            "masks": (np.moveaxis(masks, 0, -1), "logical"),
            "timestamps_s": (np.array([[0.0], [0.1], [0.25], [0.3]]), "double"),
            "fps": (np.array([[10.0]]), "double"),
        },
    )
    with open_source(path, fps=0) as src:
        assert isinstance(src, MatSource)
        got = list(src)
    assert [round(f.timestamp_s, 3) for f in got] == [0.0, 0.1, 0.25, 0.3]
    for k, f in enumerate(got):
        assert f.meta["original_shape"] == (60, 80)
        np.testing.assert_array_equal(f.meta["native_image"], frames[k])
        assert f.truth is not None


def test_matlab_v73_imread_colour_image_is_one_frame_unless_told(tmp_path, caplog):
    import logging

    rgb = np.stack([_stack(1, seed=s)[0] for s in (1, 2, 3)], axis=-1)  # H x W x 3 uint8, as imread gives
    path = tmp_path / "frame73.mat"
    _mat73(path, {"img": (rgb, "uint8")})
    caplog.set_level(logging.INFO)
    with open_source(path, fps=0) as src:
        (one,) = list(src)
    grey = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    assert np.abs(one.meta["native_image"].astype(float) - grey).max() <= 1.0
    assert "one colour image" in caplog.text and "?layout=hwn" in caplog.text
    with open_source(f"{path}?layout=hwn&fps=0") as src:  # three frames after all
        got = [f.meta["native_image"] for f in src]
    assert len(got) == 3
    np.testing.assert_array_equal(got[2], rgb[..., 2])
    doubles = tmp_path / "stack73.mat"  # a simulator's 3-frame stack of doubles stays three frames
    _mat73(doubles, {"bmode": (rgb.astype(np.float64), "double")})
    with open_source(doubles, fps=0) as src:
        assert src.length == 3
    colour_loop = tmp_path / "loop73.mat"  # H x W x 3 x N: N colour frames
    loop = np.stack([rgb, rgb[::-1]], axis=-1)
    _mat73(colour_loop, {"frames": (loop, "uint8")})
    with open_source(colour_loop, fps=0) as src:
        got = [f.meta["native_image"] for f in src]
    assert len(got) == 2
    np.testing.assert_allclose(got[1].astype(float), grey[::-1], atol=1.0)


def test_float_hdf5_is_scaled_from_frames_sampled_through_the_file(tmp_path):
    db = np.linspace(-60.0, 0.0, 200 * 40 * 50).reshape(200, 40, 50).astype(np.float32)
    path = tmp_path / "db.hdf5"
    with h5py.File(path, "w") as f:
        f["images"] = db
    with open_source(path, fps=0) as src:
        got = [f.meta["native_image"] for f in src]
    assert len(got) == 200 and got[0].min() == 0 and got[-1].max() == 255


def test_bad_hdf5_files_are_source_errors(tmp_path):
    good = tmp_path / "good.h5"
    with h5py.File(good, "w") as f:
        f["frames"] = _stack(3)
    data = good.read_bytes()
    (tmp_path / "cut.h5").write_bytes(data[: len(data) // 3])
    (tmp_path / "junk.h5").write_bytes(b"not HDF5 " * 100)
    for name in ("cut.h5", "junk.h5"):
        with pytest.raises(SourceError, match="cannot read this HDF5 file"):
            open_source(tmp_path / name)
    with h5py.File(tmp_path / "two.h5", "w") as f:
        f["a/frames"] = _stack(2)
        f["b/frames"] = _stack(2)
    with pytest.raises(SourceError, match="two datasets named 'frames'"):
        open_source(tmp_path / "two.h5")
    with h5py.File(tmp_path / "none.h5", "w") as f:
        f["iq"] = np.ones((3, 20, 20), np.complex64)
    with pytest.raises(SourceError, match="no numeric dataset"):
        open_source(tmp_path / "none.h5")
    fake = tmp_path / "fake73.mat"  # a v7.3 header with no HDF5 behind it
    fake.write_bytes(b"MATLAB 7.3 MAT-file".ljust(116) + bytes(8) + b"\x00\x02IM" + bytes(400))
    with pytest.raises(SourceError, match="cannot read this HDF5 file"):
        open_source(fake)


def test_one_colour_image_in_an_hdf5_file_is_one_frame(tmp_path):
    rgb = (np.random.default_rng(4).random((60, 80, 3)) * 255).astype(np.uint8)
    with h5py.File(tmp_path / "image.h5", "w") as f:
        f.create_dataset("image", data=rgb)
    with open_source(tmp_path / "image.h5", fps=0) as src:
        (only,) = list(src)
    grey = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
    assert np.abs(only.meta["native_image"].astype(float) - grey).max() <= 1.0
