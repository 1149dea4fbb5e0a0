"""DICOM ultrasound images and cine loops as frame sources.

Files are written by ``pydicom`` (and JPEG frames by Pillow), as a scanner's export is laid
out: Ultrasound Multi-frame Image Storage, frame timing, ultrasound regions.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.encaps import encapsulate
from pydicom.uid import ExplicitVRLittleEndian, JPEGBaseline8Bit, RLELossless, generate_uid

from app.errors import SourceError
from app.imaging.dicom import DicomSource
from app.imaging.source import FRAME_SHAPE
from app.imaging.sources import open_source

US_MULTIFRAME = "1.2.840.10008.5.1.4.1.1.3.1"


def _us(frames: np.ndarray, photometric: str = "MONOCHROME2", bits: int = 8) -> Dataset:
    ds = Dataset()
    ds.file_meta = FileMetaDataset()
    ds.file_meta.MediaStorageSOPClassUID = US_MULTIFRAME
    ds.file_meta.MediaStorageSOPInstanceUID = generate_uid()
    ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds.SOPClassUID, ds.SOPInstanceUID = US_MULTIFRAME, ds.file_meta.MediaStorageSOPInstanceUID
    ds.Modality = "US"
    ds.set_pixel_data(frames, photometric, bits)
    return ds


def _region(x0: int, y0: int, x1: int, y1: int, delta_cm: tuple[float, float]) -> Dataset:
    r = Dataset()
    r.RegionSpatialFormat, r.RegionDataType, r.RegionFlags = 1, 1, 0
    r.RegionLocationMinX0, r.RegionLocationMinY0, r.RegionLocationMaxX1, r.RegionLocationMaxY1 = x0, y0, x1, y1
    r.PhysicalUnitsXDirection = r.PhysicalUnitsYDirection = 3  # cm
    r.PhysicalDeltaX, r.PhysicalDeltaY = delta_cm
    return r


def _encapsulate(ds: Dataset, frames: np.ndarray, syntax, image_format: str = "JPEG", **save) -> None:
    """Give ``ds`` the frames compressed one by one by Pillow, as a scanner's codec would."""
    from PIL import Image

    encoded = []
    for frame in frames:
        buf = io.BytesIO()
        Image.fromarray(frame).save(buf, format=image_format, **save)
        encoded.append(buf.getvalue())
    ds.PixelData = encapsulate(encoded)
    ds["PixelData"].VR = "OB"
    ds.file_meta.TransferSyntaxUID = syntax


def _gdcm_transcode(ds: Dataset, path, syntax: str, lossy: bool = False) -> None:
    """Save ``ds`` at ``path`` in the transfer syntax ``syntax`` (a GDCM name), encoded by GDCM."""
    import gdcm

    raw = path.with_name(path.stem + "_raw.dcm")
    ds.save_as(raw, enforce_file_format=True)
    reader = gdcm.ImageReader()
    reader.SetFileName(str(raw))
    assert reader.Read()
    change = gdcm.ImageChangeTransferSyntax()
    change.SetTransferSyntax(gdcm.TransferSyntax(getattr(gdcm.TransferSyntax, syntax)))
    change.SetInput(reader.GetImage())
    if lossy:
        codec = gdcm.JPEGCodec()
        codec.SetLossless(False)
        codec.SetQuality(90)
        change.SetUserCodec(codec)
    assert change.Change()
    writer = gdcm.ImageWriter()
    writer.SetFileName(str(path))
    writer.SetFile(reader.GetFile())
    writer.SetImage(change.GetOutput())
    assert writer.Write()
    raw.unlink()


def _loop(n: int = 5, shape=(60, 80), seed: int = 0) -> np.ndarray:
    return (np.random.default_rng(seed).random((n, *shape)) * 255).astype(np.uint8)


def test_grey_cine_loop_replays_every_frame_at_its_frame_time(tmp_path):
    frames = _loop()
    ds = _us(frames)
    ds.FrameTime = 40.0  # ms: 25 Hz
    path = tmp_path / "loop.dcm"
    ds.save_as(path, enforce_file_format=True)
    with open_source(path, fps=0) as src:
        assert isinstance(src, DicomSource)
        got = list(src)
    assert [f.meta["frame"] for f in got] == list(range(5))
    for k, f in enumerate(got):
        assert f.image.shape == FRAME_SHAPE and f.meta["original_shape"] == (60, 80)
        np.testing.assert_array_equal(f.meta["native_image"], frames[k])
    with open_source(path) as src:  # paced at the file's own rate
        stamps = [f.timestamp_s for f in src]
    assert np.diff(stamps) == pytest.approx([0.04] * 4)


def test_rle_loop_with_frame_time_vector_regions_and_masks_beside(tmp_path):
    frames = _loop(4, seed=1)
    ds = _us(frames)
    ds.FrameTimeVector = [0, 30, 35, 40]  # ms since the previous frame
    ds.SequenceOfUltrasoundRegions = [_region(5, 8, 74, 57, (0.02, 0.03))]
    ds.compress(RLELossless)
    path = tmp_path / "IM_0001"  # a scanner's export: no suffix, the DICM marker
    ds.save_as(path, enforce_file_format=True)
    masks = np.zeros(frames.shape, np.uint8)
    for k in range(4):
        masks[k, 20 + 2 * k : 30 + 2 * k, 30:45] = 1
    np.savez(tmp_path / "IM_0001_mask.npz", masks=masks)
    with open_source(path, fps=0) as src:
        got = list(src)
    assert [round(f.timestamp_s, 3) for f in got] == [0.0, 0.03, 0.065, 0.105]
    # cut to the ultrasound region (the scanner's text and scale bars lie outside it)
    np.testing.assert_array_equal(got[3].meta["native_image"], frames[3][8:58, 5:75])
    assert got[3].meta["crop_px"] == (5, 8) and got[3].meta["uncropped_shape"] == (60, 80)
    assert got[0].meta["us_region"] == (5, 8, 74, 57)
    assert got[0].meta["pixel_spacing_mm"] == pytest.approx((0.3, 0.2))  # (rows, columns)
    rows = [np.nonzero(f.truth.mask)[0].min() for f in got]
    assert rows == sorted(rows) and len(set(rows)) == 4  # each mask stays with its frame
    with open_source(f"{path}?crop=0&fps=0") as src:
        whole = list(src)
    np.testing.assert_array_equal(whole[3].meta["native_image"], frames[3])
    assert "crop_px" not in whole[3].meta
    with pytest.raises(SourceError, match=r"unknown option\(s\) \['crop'\]"):
        open_source(f"{tmp_path / 'IM_0001_mask.npz'}?crop=1")  # only a DICOM file is cropped
    np.savez(tmp_path / "IM_0001_mask.npz", masks=masks[:3])
    with pytest.raises(SourceError, match=r"masks have shape \(3, 60, 80\); expected \(4, 60, 80\)"):
        open_source(path)


def test_jpeg_colour_loop_as_scanners_export_it(tmp_path):

    frames = _loop(3, seed=2)
    rgb = np.repeat(frames[..., np.newaxis], 3, axis=-1)
    ds = _us(rgb, "RGB")
    _encapsulate(ds, rgb, JPEGBaseline8Bit, quality=95)
    ds.PhotometricInterpretation = "YBR_FULL_422"
    path = tmp_path / "colour.dcm"
    ds.save_as(path, enforce_file_format=True)
    with open_source(path, fps=0) as src:
        got = [f.meta["native_image"] for f in src]
    assert len(got) == 3
    for k in range(3):  # grey again, within JPEG's loss
        assert got[k].shape == (60, 80) and np.abs(got[k].astype(int) - frames[k]).mean() < 4


def test_monochrome1_and_12_bit_single_images(tmp_path):
    frame = _loop(1, seed=3)[0]
    inverted = _us(255 - frame, "MONOCHROME1")
    inverted.save_as(tmp_path / "m1.dcm", enforce_file_format=True)
    twelve = _us((frame.astype(np.uint16) * 16), "MONOCHROME2", bits=12)
    twelve.save_as(tmp_path / "b12.dcm", enforce_file_format=True)
    for name in ("m1.dcm", "b12.dcm"):
        with open_source(tmp_path / name, fps=0) as src:
            (got,) = list(src)
        assert "frame" not in got.meta
        assert np.abs(got.meta["native_image"].astype(int) - frame).max() <= 1, name


def test_bad_dicom_files_are_source_errors(tmp_path):
    ds = _us(_loop(3))
    good = tmp_path / "good.dcm"
    ds.save_as(good, enforce_file_format=True)
    data = good.read_bytes()
    (tmp_path / "cut.dcm").write_bytes(data[: len(data) - 60 * 80 * 2])  # the last two frames lost
    (tmp_path / "junk.dcm").write_bytes(b"not DICOM " * 50)
    report = Dataset()
    report.file_meta = FileMetaDataset()
    report.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    report.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.88.11"
    report.file_meta.MediaStorageSOPInstanceUID = generate_uid()
    report.Modality = "SR"
    report.save_as(tmp_path / "report.dcm", enforce_file_format=True)
    with pytest.raises(SourceError, match="not a readable DICOM image"):
        open_source(tmp_path / "junk.dcm")
    with pytest.raises(SourceError, match="without pixel data"):
        open_source(tmp_path / "report.dcm")
    got = []
    with (
        pytest.raises(SourceError, match="frame 1 cannot be decoded.*truncated"),
        open_source(tmp_path / "cut.dcm", fps=0) as src,
    ):
        got.extend(src)
    assert len(got) == 1  # the frame that is whole was delivered first
    export = tmp_path / "export"  # a scanner's export folder holding one loop: that loop is the source
    export.mkdir()
    good.rename(export / "IM_0001")
    with open_source(export, fps=0) as src:
        assert [f.meta["file"] for f in src] == ["IM_0001"] * 3
    (export / "IM_0002").write_bytes((export / "IM_0001").read_bytes())  # two loops: each a source of its own
    with pytest.raises(SourceError, match=r"holds 2 multi-frame file\(s\) \(IM_0001, IM_0002\)"):
        open_source(export).open()
    (tmp_path / "plain.bin").write_bytes(b"\0" * 200)
    with pytest.raises(SourceError, match="unknown file type '.bin'"):  # no marker: not taken for DICOM
        open_source(tmp_path / "plain.bin")


@pytest.mark.parametrize(
    "syntax",
    [
        "ExplicitVRLittleEndian",
        "ImplicitVRLittleEndian",
        "ExplicitVRBigEndian",
        "DeflatedExplicitVRLittleEndian",
        "RLELossless",
        "JPEGBaseline8Bit",
        "JPEGLSLossless",
        "JPEGLSNearLossless",
        "JPEG2000Lossless",
        "JPEG2000",
        "JPEGLosslessSV1",
        "JPEGLossless",
        "JPEGLosslessSV1_12bit",
    ],
)
def test_every_frame_matches_pydicoms_own_decoding(tmp_path, syntax):
    """The header is parsed once at open; each frame must still be the one pydicom decodes."""
    import pydicom
    from pydicom import uid

    frames = _loop(6, seed=4)
    if syntax == "ExplicitVRBigEndian":
        frames = frames.astype(np.uint16) * 16
    elif syntax == "JPEGLosslessSV1_12bit":  # every one of the 12 bits in use
        frames = frames.astype(np.uint16) * 16 + np.random.default_rng(5).integers(0, 16, frames.shape, np.uint16)
    ds = _us(frames, bits=12 if frames.dtype == np.uint16 else 8)
    path = tmp_path / "loop.dcm"
    if syntax.startswith("JPEGLossless"):  # encoded by GDCM (process 14), as some scanners export
        gdcm_name = "JPEGLosslessProcess14_1" if syntax.startswith("JPEGLosslessSV1") else "JPEGLosslessProcess14"
        _gdcm_transcode(ds, path, gdcm_name)
    elif syntax in ("RLELossless", "JPEGLSLossless"):  # encoded by pydicom (JPEG-LS through pyjpegls)
        ds.compress(getattr(uid, syntax))
    elif syntax == "JPEGLSNearLossless":
        ds.compress(uid.JPEGLSNearLossless, jls_error=2)
    elif syntax == "JPEGBaseline8Bit":
        _encapsulate(ds, frames, uid.JPEGBaseline8Bit, quality=90)
    elif syntax.startswith("JPEG2000"):
        lossy = {"quality_mode": "rates", "quality_layers": [2]} if syntax == "JPEG2000" else {}
        _encapsulate(ds, frames, getattr(uid, syntax), "JPEG2000", no_jp2=True, irreversible=bool(lossy), **lossy)
    else:
        ds.file_meta.TransferSyntaxUID = getattr(uid, syntax)
    if syntax in ("JPEGBaseline8Bit", "JPEG2000", "JPEGLSNearLossless"):
        ds.LossyImageCompression = "01"
    if not path.exists():
        ds.save_as(path, enforce_file_format=True, little_endian=syntax != "ExplicitVRBigEndian",
                   implicit_vr=syntax == "ImplicitVRLittleEndian")  # fmt: skip
    assert pydicom.dcmread(path).file_meta.TransferSyntaxUID == getattr(uid, syntax.removesuffix("_12bit"))
    expected = pydicom.dcmread(path).pixel_array
    if syntax == "JPEGLosslessSV1_12bit":  # lossless at 12 bits; the source scales to 8 bits (full scale 4095)
        np.testing.assert_array_equal(expected, frames)
        expected = frames = np.rint(frames * (255.0 / 4095.0)).astype(np.uint8)
    with open_source(f"{path}?fps=0&loop=1") as src:
        got = [src.read(timeout_s=5.0).meta["native_image"] for _ in range(9)]  # wraps round: frame 0 again
    for k, image in enumerate(got):
        np.testing.assert_array_equal(image, expected[k % 6], err_msg=f"frame {k}")
        error = np.abs(image.astype(int) - frames[k % 6])  # and the codec gives back what was written
        if syntax == "JPEGLSNearLossless":
            assert error.max() <= 2, f"frame {k}"
        elif syntax in ("JPEGBaseline8Bit", "JPEG2000"):
            assert error.mean() < 40, f"frame {k}"
        elif syntax != "ExplicitVRBigEndian":  # pydicom writes big-endian pixels unswapped; both reads agree
            assert error.max() == 0, f"frame {k}"


def _series_image(frame: np.ndarray, series: str, number: int | None, time: str | None = None) -> Dataset:
    ds = _us(frame)
    ds.SOPClassUID = ds.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.6.1"  # US Image Storage
    ds.SeriesInstanceUID = series
    if number is not None:
        ds.InstanceNumber = number
    if time is not None:
        ds.AcquisitionDate, ds.AcquisitionTime = "20261221", time
    return ds


def test_a_folder_of_single_frame_images_is_one_series_in_instance_order(tmp_path):
    frames = _loop(5, seed=5)
    export = tmp_path / "export"
    series = export / "DICOM" / "ST000" / "SE000"
    series.mkdir(parents=True)
    dicomdir = Dataset()  # the export's index file: DICOM, but no image
    dicomdir.file_meta = FileMetaDataset()
    dicomdir.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.1.3.10"
    dicomdir.file_meta.MediaStorageSOPInstanceUID = generate_uid()
    dicomdir.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    dicomdir.FileSetID = "EXPORT"
    dicomdir.save_as(export / "DICOMDIR", enforce_file_format=True)
    uid = generate_uid()
    # file names do not follow the frame order (IM_0001 is the fourth frame); times 40-60 ms apart
    times = ["101500.000", "101500.040", "101500.100", "101500.150", "101500.200"]
    for name, k in zip(["IM_0004", "IM_0010", "IM_0002", "IM_0001", "IM_0003"], range(5), strict=True):
        ds = _series_image(frames[k], uid, number=k + 1, time=times[k])
        ds.SequenceOfUltrasoundRegions = [_region(5, 8, 74, 57, (0.02, 0.03))]
        ds.save_as(series / name, enforce_file_format=True)
    mask = np.zeros((60, 80), np.uint8)
    mask[20:30, 30:45] = 255
    import cv2

    cv2.imwrite(str(series / "IM_0002_mask.png"), mask)  # the third frame's mask, beside its file
    with open_source(export, fps=0) as src:
        assert src.length == 5
        got = list(src)
    for k, f in enumerate(got):
        np.testing.assert_array_equal(f.meta["native_image"], frames[k][8:58, 5:75])  # each cut to its region
    assert [f.meta["file"] for f in got] == [f"DICOM/ST000/SE000/{n}" for n in
                                             ("IM_0004", "IM_0010", "IM_0002", "IM_0001", "IM_0003")]  # fmt: skip
    assert [round(f.timestamp_s, 3) for f in got] == [0.0, 0.04, 0.1, 0.15, 0.2]
    assert [f.truth is not None for f in got] == [False, False, True, False, False]
    assert got[2].truth.mask.any() and got[0].meta["pixel_spacing_mm"] == pytest.approx((0.3, 0.2))
    with open_source(f"{export}?crop=0&fps=0") as src:
        assert next(iter(src)).meta["native_image"].shape == (60, 80)
    with open_source(export) as src:  # paced by the acquisition times
        stamps = [f.timestamp_s for f in src]
    assert np.diff(stamps) == pytest.approx([0.04, 0.06, 0.05, 0.05])


def test_a_series_without_numbers_is_ordered_by_time_then_name(tmp_path):
    frames = _loop(3, seed=6)
    uid = generate_uid()
    for name, k, t in (("c.dcm", 0, "090000"), ("a.dcm", 1, "090001"), ("b.dcm", 2, "090002")):
        _series_image(frames[k], uid, None, t).save_as(tmp_path / name, enforce_file_format=True)
    with open_source(tmp_path, fps=0) as src:
        got = [f.meta["native_image"] for f in src]
    for k in range(3):
        np.testing.assert_array_equal(got[k], frames[k])
    plain = tmp_path / "plain"
    plain.mkdir()
    for name, k in (("im2.dcm", 0), ("im10.dcm", 1), ("im1.dcm", 2)):
        _series_image(frames[k], uid, None).save_as(plain / name, enforce_file_format=True)
    with open_source(plain, fps=0) as src:  # natural name order: im1, im2, im10
        got = [f.meta["native_image"] for f in src]
    for got_k, k in zip(got, (2, 0, 1), strict=True):
        np.testing.assert_array_equal(got_k, frames[k])


def test_folders_that_are_not_one_series_are_refused_naming_what_they_hold(tmp_path):
    frames = _loop(4, seed=7)
    two = tmp_path / "two_series"
    two.mkdir()
    for k, uid in enumerate((generate_uid(), generate_uid())):
        _series_image(frames[k], uid, 1).save_as(two / f"s{k}.dcm", enforce_file_format=True)
    with pytest.raises(SourceError, match=r"holds 2 series .*open one of the files"):
        open_source(two).open()
    loops = tmp_path / "loops"
    loops.mkdir()
    for k in range(2):
        _us(frames[2 * k : 2 * k + 2]).save_as(loops / f"IM_000{k}", enforce_file_format=True)
    with pytest.raises(SourceError, match=r"holds 2 multi-frame file\(s\) \(IM_0000, IM_0001\)"):
        open_source(loops).open()
    sizes = tmp_path / "sizes"
    sizes.mkdir()
    uid = generate_uid()
    _series_image(frames[0], uid, 1).save_as(sizes / "a.dcm", enforce_file_format=True)
    _series_image(frames[1][:50], uid, 2).save_as(sizes / "b.dcm", enforce_file_format=True)
    with pytest.raises(SourceError, match="different sizes"):
        open_source(sizes).open()
    mixed = tmp_path / "mixed"  # images beside DICOM files: the images are the frames, as before
    mixed.mkdir()
    import cv2

    cv2.imwrite(str(mixed / "a.png"), frames[0])
    _series_image(frames[1], uid, 1).save_as(mixed / "b.dcm", enforce_file_format=True)
    with open_source(mixed, fps=0) as src:
        assert src.length == 1


def test_a_codec_without_a_decoder_here_is_said_at_open_with_what_to_install(tmp_path):
    """12-bit lossy JPEG (process 4): GDCM writes it, but neither pydicom plugin here decodes it."""
    frames = _loop(2, seed=8).astype(np.uint16) * 16
    _gdcm_transcode(_us(frames, bits=12), tmp_path / "x12.dcm", "JPEGExtendedProcess2_4", lossy=True)
    with pytest.raises(SourceError, match=r"(?s)frame 0 cannot be decoded.*12-bit lossy JPEG.*pylibjpeg-libjpeg"):
        open_source(tmp_path / "x12.dcm")


def test_a_codec_with_no_decoder_installed_names_the_plugins(tmp_path):
    from pydicom import uid

    ds = _us(_loop(2, seed=8))
    ds.PixelData = encapsulate([b"\xff\x4f\xff\x51" + bytes(64)] * 2)  # HTJ2K code streams (no decoder here)
    ds["PixelData"].VR = "OB"
    ds.file_meta.TransferSyntaxUID = uid.HTJ2KLossless
    ds.save_as(tmp_path / "htj2k.dcm", enforce_file_format=True)
    with pytest.raises(SourceError, match=r"(?s)no decoder for High-Throughput JPEG 2000.*pylibjpeg-openjpeg"):
        open_source(tmp_path / "htj2k.dcm")


def test_frames_after_the_first_are_decoded_without_parsing_the_header_again(tmp_path, monkeypatch):
    from pydicom import pixels

    frames = _loop(4, seed=9)
    for name, ds in (("plain.dcm", _us(frames)), ("rle.dcm", _us(frames)), ("lossless.dcm", _us(frames))):
        if name == "rle.dcm":
            ds.compress(RLELossless)
        if name == "lossless.dcm":  # JPEG process 14, decoded by GDCM
            _gdcm_transcode(ds, tmp_path / name, "JPEGLosslessProcess14_1")
        else:
            ds.save_as(tmp_path / name, enforce_file_format=True)
        with open_source(tmp_path / name, fps=0) as src:

            def parse_again(*args, **kwargs):
                raise AssertionError("the file's header was parsed again for a frame")

            monkeypatch.setattr(pixels, "pixel_array", parse_again)  # the per-frame path pydicom offers
            got = [f.meta["native_image"] for f in src]
            monkeypatch.undo()
        np.testing.assert_array_equal(np.stack(got), frames)


def test_jpeg_frames_are_decoded_by_pillow_first_and_by_pydicoms_order_if_it_fails(tmp_path, monkeypatch, caplog):
    from pydicom import pixels

    frames = _loop(3, seed=11)
    ds = _us(frames)
    _encapsulate(ds, frames, JPEGBaseline8Bit, quality=95)
    ds.save_as(tmp_path / "jpeg.dcm", enforce_file_format=True)
    decoder = pixels.get_decoder(JPEGBaseline8Bit)
    if "pillow" not in decoder.available_plugins or len(decoder.available_plugins) < 2:
        pytest.skip("needs Pillow and a second JPEG plugin (GDCM)")
    used = []
    real = dict(decoder._available)  # pydicom's registry of the plugins' decode functions
    for name, fn in real.items():
        monkeypatch.setitem(decoder._available, name, lambda *a, _n=name, _f=fn, **k: used.append(_n) or _f(*a, **k))
    with open_source(tmp_path / "jpeg.dcm", fps=0) as src:
        first = [f.meta["native_image"] for f in src]
    assert set(used) == {"pillow"}  # faster than GDCM for 8-bit JPEG (18.5 against 5.6 ms a 640 x 480 frame)
    used.clear()

    def broken(*a, **k):
        raise RuntimeError("a decoder that fails")

    monkeypatch.setitem(decoder._available, "pillow", broken)
    with caplog.at_level("INFO"), open_source(tmp_path / "jpeg.dcm", fps=0) as src:
        again = [f.meta["native_image"] for f in src]
    assert "using pydicom's plugin order" in caplog.text and used and "pillow" not in used
    for a, b, want in zip(first, again, frames, strict=True):  # another libjpeg: within a grey level or two
        assert np.abs(a.astype(int) - b).max() <= 2 and np.abs(a.astype(int) - want).mean() < 4
