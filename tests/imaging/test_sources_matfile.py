"""MATLAB / Octave ``.mat`` files of frames as sources.

Files are written by ``scipy.io.savemat``; a MATLAB-written file is made by giving such a file
the header MATLAB writes, since the byte layout of a v5 file is otherwise the same.
"""

from __future__ import annotations

import logging

import numpy as np
import pytest
import scipy.io

from app.errors import SourceError
from app.imaging.matfile import MatSource, mat_layout
from app.imaging.source import FRAME_SHAPE
from app.imaging.sources import open_source

MATLAB_HEADER = b"MATLAB 5.0 MAT-file, Platform: GLNXA64, Created on: Mon Dec 21 10:00:00 2026"


def _as_matlab(path) -> None:
    """Give a scipy-written v5 file the header text MATLAB writes (116 bytes, space padded)."""
    data = bytearray(path.read_bytes())
    data[:116] = MATLAB_HEADER.ljust(116)
    path.write_bytes(bytes(data))


def _stack(n: int, shape=(60, 80), seed: int = 0) -> np.ndarray:
    return (np.random.default_rng(seed).random((n, *shape)) * 255).astype(np.uint8)


@pytest.mark.parametrize("compressed", [False, True])
def test_matlab_stack_has_its_frame_axis_last_with_masks_and_timestamps(tmp_path, compressed):
    frames = _stack(4)
    masks = np.zeros_like(frames)
    for k in range(4):
        masks[k, 20 + k : 30 + k, 30:45] = 1  # a different mask per frame: the order shows
    path = tmp_path / "sweep.mat"
    scipy.io.savemat(
        path,
        {
            "frames": np.moveaxis(frames, 0, -1),  # MATLAB's frames(:, :, k)
            "masks": np.moveaxis(masks, 0, -1).astype(bool),
            "timestamps_s": np.array([[0.0], [0.05], [0.1], [0.15]]),  # a column, as MATLAB saves t(:)
            "probe": {"name": "L7-4", "pitch_mm": 0.3},  # a struct beside the frames is not a frame
            "note": "simulated with Field II",
        },
        do_compression=compressed,
    )
    _as_matlab(path)
    with open_source(path, fps=0) as src:
        assert isinstance(src, MatSource)
        got = list(src)
    assert len(got) == 4
    for k, f in enumerate(got):
        assert f.image.shape == FRAME_SHAPE and f.meta["original_shape"] == (60, 80)
        np.testing.assert_array_equal(f.meta["native_image"], frames[k])
        assert f.truth is not None
    assert [round(f.timestamp_s, 3) for f in got] == [0.0, 0.05, 0.1, 0.15]
    rows = [np.nonzero(f.truth.mask)[0].min() for f in got]
    assert rows == sorted(rows) and len(set(rows)) == 4  # masks stay with their frames


def test_scipy_written_file_keeps_numpy_order_and_the_layout_option_overrides(tmp_path, caplog):
    frames = _stack(3, seed=1)
    path = tmp_path / "py.mat"
    scipy.io.savemat(path, {"images": frames, "fps": 12.5})
    assert mat_layout(path.read_bytes()[:116]) == "nhw"
    with open_source(path, fps=0) as src:
        got = [f.meta["native_image"] for f in src]
    np.testing.assert_array_equal(np.stack(got), frames)
    with open_source(path) as src:  # paced at the file's own rate
        stamps = [f.timestamp_s for f in src]
    assert np.diff(stamps) == pytest.approx([0.08, 0.08])
    # The same numpy-ordered array in a file that claims MATLAB: the option says what it is.
    _as_matlab(path)
    with caplog.at_level(logging.INFO, logger="app.imaging.matfile"), open_source(path, fps=0) as src:
        assert len(list(src)) == 80  # read as H x W x N: 80 "frames" of 3 x 60
    assert "frame axis last" in caplog.text and "layout=" in caplog.text
    with open_source(f"{path}?layout=nhw&fps=0") as src:
        np.testing.assert_array_equal(np.stack([f.meta["native_image"] for f in src]), frames)


def test_one_float_frame_in_decibels_is_scaled_to_grey(tmp_path):
    db = np.linspace(-60.0, 0.0, 90 * 70).reshape(90, 70)  # MATLAB's 20*log10(env/max(env(:)))
    path = tmp_path / "bmode.mat"
    scipy.io.savemat(path, {"bmode": db, "x_mm": np.arange(70.0)})
    _as_matlab(path)
    with open_source(path, fps=0) as src:
        (frame,) = list(src)
    native = frame.meta["native_image"]
    assert native.shape == (90, 70) and native.min() == 0 and native.max() == 255


def test_bad_mat_files_are_source_errors(tmp_path, caplog):
    good = tmp_path / "good.mat"
    scipy.io.savemat(good, {"frames": _stack(3)})
    data = good.read_bytes()
    cases = {
        "truncated.mat": data[: len(data) // 2],
        "junk.mat": b"not a MATLAB file " * 20,
        # a v7.3 header (version 0x0200) and a broken HDF5 file behind it
        "v73.mat": MATLAB_HEADER.replace(b"5.0", b"7.3").ljust(116) + bytes(8) + b"\x00\x02IM" + b"\x89HDF\r\n\x1a\n"
        + bytes(400),
    }  # fmt: skip
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
    with pytest.raises(SourceError, match="truncated"):
        open_source(tmp_path / "truncated.mat")
    with pytest.raises(SourceError, match="not a MATLAB file"):
        open_source(tmp_path / "junk.mat")
    with pytest.raises(SourceError, match="cannot read this HDF5 file"):  # v7.3 is HDF5: read as such
        open_source(tmp_path / "v73.mat")
    iq = tmp_path / "iq.mat"
    scipy.io.savemat(iq, {"IQ": np.ones((40, 30, 2), np.complex128)})
    with caplog.at_level(logging.WARNING), pytest.raises(SourceError, match=r"IQ or RF data.*abs\(IQ\)"):
        open_source(iq)
    with pytest.raises(SourceError, match="layout='whn'"):
        open_source(f"{good}?layout=whn")
    np.savez(tmp_path / "x.npz", frames=_stack(2))
    with pytest.raises(SourceError, match=r"unknown option\(s\) \['layout'\]"):
        open_source(f"{tmp_path / 'x.npz'}?layout=nhw")  # only a .mat has a layout
    with pytest.raises(SourceError, match="no such file"):
        open_source(tmp_path / "missing.mat")


def test_matlab_imread_colour_image_is_one_frame_unless_told(tmp_path, caplog):
    import logging

    rgb = np.stack([_stack(1, seed=s)[0] for s in (1, 2, 3)], axis=-1)  # H x W x 3 uint8, as imread gives
    path = tmp_path / "frame.mat"
    scipy.io.savemat(path, {"img": rgb})
    _as_matlab(path)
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
    doubles = tmp_path / "stack.mat"  # a simulator's 3-frame stack of doubles stays three frames
    scipy.io.savemat(doubles, {"bmode": rgb.astype(np.float64)})
    _as_matlab(doubles)
    with open_source(doubles, fps=0) as src:
        assert src.length == 3
    numpy_rgb = tmp_path / "numpy.mat"  # written by scipy: numpy's order, unless told it is one image
    scipy.io.savemat(numpy_rgb, {"img": rgb})
    with open_source(f"{numpy_rgb}?layout=hwc&fps=0") as src:
        assert src.length == 1
