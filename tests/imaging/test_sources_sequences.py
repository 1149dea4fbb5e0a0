"""MetaImage and NRRD sequence files (PLUS, Slicer, ITK) as frame sources.

Files are written by other projects' writers (``metaimageio``, ``pynrrd``) and by hand in
the layout PLUS writes, so the reader is checked against more than itself.
"""

from __future__ import annotations

import zlib

import metaimageio
import nrrd
import numpy as np
import pytest

from app.errors import SourceError
from app.imaging.sequences import SequenceSource, read_sequence
from app.imaging.source import FRAME_SHAPE
from app.imaging.sources import open_source


def _stack(n: int = 5, shape=(60, 80), dtype=np.uint8, seed: int = 0) -> np.ndarray:
    top = np.iinfo(dtype).max if np.issubdtype(dtype, np.integer) else 1.0
    return (np.random.default_rng(seed).random((n, *shape)) * top).astype(dtype)


def _plus_mha(path, frames: np.ndarray, timestamps, status=None, compressed=False, orientation="MF") -> None:
    """A sequence metafile as PLUS writes one (``vtkPlusMetaImageSequenceIO``)."""
    n, h, w = frames.shape
    data = frames.astype("<u1").tobytes()
    if compressed:
        data = zlib.compress(data)
    lines = [
        "ObjectType = Image",
        "NDims = 3",
        "AnatomicalOrientation = RAI",
        "BinaryData = True",
        "BinaryDataByteOrderMSB = False",
        "CenterOfRotation = 0 0 0",
        f"CompressedData = {compressed}",
        *([f"CompressedDataSize = {len(data)}"] if compressed else []),
        f"DimSize = {w} {h} {n}",
        "ElementNumberOfChannels = 1",
        "ElementSpacing = 0.3 0.3 1",
        "Offset = 0 0 0",
        "TransformMatrix = 1 0 0 0 1 0 0 0 1",
        f"UltrasoundImageOrientation = {orientation}",
        "UltrasoundImageType = BRIGHTNESS",
        "ElementType = MET_UCHAR",
    ]
    for i, t in enumerate(timestamps):
        lines += [
            f"Seq_Frame{i:04d}_FrameNumber = {i}",
            f"Seq_Frame{i:04d}_ProbeToTrackerTransform = 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1",
            f"Seq_Frame{i:04d}_ProbeToTrackerTransformStatus = OK",
            f"Seq_Frame{i:04d}_Timestamp = {t}",
            f"Seq_Frame{i:04d}_ImageStatus = {'OK' if status is None else status[i]}",
        ]
    lines.append("ElementDataFile = LOCAL")
    path.write_bytes(("\n".join(lines) + "\n").encode() + data)


@pytest.mark.parametrize("compressed", [False, True])
def test_plus_sequence_metafile_with_timestamps_and_an_invalid_frame(tmp_path, compressed):
    frames = _stack(4, FRAME_SHAPE)
    path = tmp_path / "scan.igs.mha"
    _plus_mha(path, frames, [10.0, 10.05, 10.1, 10.15], status=["OK", "OK", "INVALID", "OK"], compressed=compressed)
    with open_source(path, fps=0) as src:
        assert isinstance(src, SequenceSource)
        got = list(src)
    assert [f.index for f in got] == [0, 1, 3]  # the frame PLUS marked invalid is never passed on
    np.testing.assert_array_equal(got[2].image, frames[3])
    assert [round(f.timestamp_s, 3) for f in got] == [10.0, 10.05, 10.15]
    with open_source(path, fps=0, keep_doubtful=True) as src:
        kept = list(src)
    assert [f.index for f in kept] == [0, 1, 2, 3] and "ImageStatus" in kept[2].meta["doubtful"]
    assert not kept[2].image.any()


def test_metaimage_written_by_metaimageio_16_bit_big_endian_and_zlib(tmp_path):
    frames = _stack(3, (90, 120), np.uint16)
    metaimageio.write(tmp_path / "z.mha", frames, CompressedData=True)
    # metaimageio 1.3 sets BinaryDataByteOrderMSB without swapping the bytes, so this one is by hand
    header = "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = True\n"
    header += "DimSize = 120 90 3\nElementType = MET_USHORT\nElementDataFile = LOCAL\n"
    (tmp_path / "be.mha").write_bytes(header.encode() + frames.astype(">u2").tobytes())
    for name in ("be.mha", "z.mha"):
        np.testing.assert_array_equal(read_sequence(tmp_path / name).frames, frames)
    with open_source(tmp_path / "be.mha", fps=0) as src:
        got = list(src)
    assert len(got) == 3 and got[0].image.shape == FRAME_SHAPE and got[0].meta["original_shape"] == (90, 120)


def test_metaimage_header_with_separate_raw_file_and_masks_beside(tmp_path):
    frames, masks = _stack(2, FRAME_SHAPE), np.zeros((2, *FRAME_SHAPE), np.uint8)
    masks[:, 30:40, 20:35] = 1
    metaimageio.write(tmp_path / "clip.mhd", frames)
    metaimageio.write(tmp_path / "clip_mask.mhd", masks)
    assert (tmp_path / "clip.raw").is_file() or (tmp_path / "clip.zraw").is_file()  # detached data
    with open_source(tmp_path / "clip.mhd", fps=0) as src:
        got = list(src)
    np.testing.assert_array_equal(got[1].truth.mask, masks[1])
    assert got[1].truth.centroid_px == pytest.approx((27.0, 34.5))


def test_a_slicer_label_map_beside_an_nrrd_is_its_masks(tmp_path):
    frames, masks = _stack(2, (50, 64)), np.zeros((2, 50, 64), np.uint16)
    masks[:, 10:20, 30:40] = 3  # a label value, not 1
    nrrd.write(str(tmp_path / "s.nrrd"), frames.transpose(2, 1, 0))
    nrrd.write(str(tmp_path / "s-label.nrrd"), masks.transpose(2, 1, 0))  # 3D Slicer's name for a label map
    with open_source(tmp_path / "s.nrrd", fps=0) as src:
        got = list(src)
    np.testing.assert_array_equal(got[0].meta["native_mask"], (masks[0] > 0).astype(np.uint8))


def test_a_drawn_mask_with_soft_edges_is_cut_at_half_its_top_as_other_sources_cut_it(tmp_path):
    import cv2

    frames = _stack(2, FRAME_SHAPE)
    hard = np.zeros((2, *FRAME_SHAPE), np.uint8)
    hard[:, 30:40, 20:35] = 255
    soft = np.stack([cv2.GaussianBlur(m, (7, 7), 2.0) for m in hard])  # anti-aliased, as a drawing tool saves it
    assert ((soft > 0) & (soft < 255)).sum() > 100
    metaimageio.write(tmp_path / "clip.mha", frames)
    metaimageio.write(tmp_path / "clip_mask.mha", soft)
    np.savez(tmp_path / "clip.npz", frames=frames, masks=soft)
    masks = {}
    for name in ("clip.mha", "clip.npz"):
        with open_source(tmp_path / name, fps=0) as src:
            masks[name] = np.stack([f.truth.mask for f in src])
    np.testing.assert_array_equal(masks["clip.mha"], (soft >= 128).astype(np.uint8))  # not every non-zero pixel
    np.testing.assert_array_equal(masks["clip.mha"], masks["clip.npz"])


@pytest.mark.parametrize("encoding", ["raw", "gzip", "bzip2", "ascii"])
def test_nrrd_written_by_pynrrd(tmp_path, encoding):
    frames = _stack(3, (50, 64))
    # pynrrd takes the array fastest axis first (Fortran order): x, y, frame
    nrrd.write(str(tmp_path / "s.nrrd"), frames.transpose(2, 1, 0), header={"encoding": encoding})
    np.testing.assert_array_equal(read_sequence(tmp_path / "s.nrrd").frames, frames)


def test_nrrd_colour_frames_and_detached_header(tmp_path):
    rgb = _stack(2, (40, 40, 3))
    nrrd.write(
        str(tmp_path / "c.nrrd"), rgb.transpose(3, 2, 1, 0), header={"kinds": ["RGB-color", "domain", "domain", "list"]}
    )
    np.testing.assert_array_equal(read_sequence(tmp_path / "c.nrrd").frames, rgb)
    frames = _stack(2, (30, 20), np.float32)
    nrrd.write(str(tmp_path / "d.nhdr"), frames.transpose(2, 1, 0), detached_header=True)
    np.testing.assert_array_equal(read_sequence(tmp_path / "d.nhdr").frames, frames)
    with open_source(tmp_path / "d.nhdr", fps=0) as src:
        assert len(list(src)) == 2


def test_truncated_and_malformed_sequences_are_source_errors(tmp_path):
    frames = _stack(4, FRAME_SHAPE)
    _plus_mha(tmp_path / "ok.mha", frames, [0, 1, 2, 3])
    whole = (tmp_path / "ok.mha").read_bytes()
    (tmp_path / "cut.mha").write_bytes(whole[: len(whole) - 100])
    with pytest.raises(SourceError, match="truncated"):
        open_source(tmp_path / "cut.mha")
    _plus_mha(tmp_path / "zcut.mha", frames, [0, 1, 2, 3], compressed=True)
    zwhole = (tmp_path / "zcut.mha").read_bytes()
    (tmp_path / "zcut.mha").write_bytes(zwhole[: len(zwhole) - 50])
    with pytest.raises(SourceError, match="zcut.mha"):
        open_source(tmp_path / "zcut.mha")
    (tmp_path / "text.mha").write_text("hello\nworld\n")
    with pytest.raises(SourceError, match="not a MetaImage"):
        open_source(tmp_path / "text.mha")
    (tmp_path / "bad.nrrd").write_bytes(b"PNG\x00 not nrrd")
    with pytest.raises(SourceError, match="not an NRRD"):
        open_source(tmp_path / "bad.nrrd")
    (tmp_path / "odd.mha").write_bytes(whole.replace(b"MET_UCHAR", b"MET_STRING"))
    with pytest.raises(SourceError, match="ElementType"):
        open_source(tmp_path / "odd.mha")


def test_timestamps_that_go_back_are_dropped_not_trusted(tmp_path, caplog):
    _plus_mha(tmp_path / "t.mha", _stack(3, FRAME_SHAPE), [5.0, 4.0, 6.0])
    seq = read_sequence(tmp_path / "t.mha")
    assert seq.timestamps_s is None and "not increasing" in caplog.text


@pytest.mark.parametrize("header_size", ["10", "-1"])
def test_metaimage_raw_file_with_a_header_of_its_own(tmp_path, header_size):
    frames = _stack(2, (30, 40))
    (tmp_path / "h.raw").write_bytes(b"JUNKHEADER" + frames.tobytes())
    (tmp_path / "h.mhd").write_text(
        f"NDims = 3\nDimSize = 40 30 2\nElementType = MET_UCHAR_ARRAY\nHeaderSize = {header_size}\n"
        "ElementDataFile = h.raw\n"
    )
    np.testing.assert_array_equal(read_sequence(tmp_path / "h.mhd").frames, frames)
