"""Frame sources: npz / video / folder / recording replay and OpenIGTLink frames/s; recorder write rate."""

from __future__ import annotations

import signal
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from app.bench import Measurement

SUITE = "imaging_sources"
#: Issue 3: file and OpenIGTLink sources deliver at least this many frames per second.
SOURCE_TARGET_FPS = 200.0


def _frames(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, 70, 70), dtype=np.uint8)


def _drain_rate(uri_or_source, n_expected: int) -> tuple[float, int]:
    """Open, read everything as fast as possible, return (frames/s, frames)."""
    from app.imaging.sources import open_source

    src = open_source(uri_or_source, fps=0)
    try:
        t0 = time.perf_counter()
        count = 0
        while src.read(5.0) is not None:
            count += 1
        elapsed = time.perf_counter() - t0
    finally:
        src.close()
    if count != n_expected:
        raise RuntimeError(f"bench source {uri_or_source} gave {count} frames, expected {n_expected}")
    return count / elapsed, count


def _write_video(path: Path, n: int, size: tuple[int, int]) -> None:
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    if not writer.isOpened():
        raise RuntimeError("OpenCV cannot write an MJPG test video here")
    # What a frame grabber sees: a 70x70 scan shown enlarged (pure noise at full size would
    # time the JPEG decoder on incompressible data, which no scanner produces).
    smalls = _frames(min(n, 64), seed=1)
    for i in range(n):
        big = cv2.resize(smalls[i % len(smalls)], size, interpolation=cv2.INTER_CUBIC)
        writer.write(cv2.cvtColor(big, cv2.COLOR_GRAY2BGR))
    writer.release()


def _record(path: Path, frames: np.ndarray) -> float:
    """Write every frame with a truth mask and an estimate; frames/s including the final fsync."""
    from app.imaging.recording import SessionRecorder
    from app.imaging.source import Frame, GroundTruth

    mask = np.zeros((70, 70), np.uint8)
    mask[30:40, 30:40] = 1
    truth = GroundTruth(mask=mask, centroid_px=(34.5, 34.5), centroid_base_m=(0.1, 0.0, 0.2))
    t0 = time.perf_counter()
    with SessionRecorder(path, source_uri="bench") as rec:
        for i, image in enumerate(frames):
            rec.record_frame(
                Frame(image=image, timestamp_s=i / 30, index=i, truth=truth), mask=mask, centroid_px=(34.0, 35.0)
            )
            if i % 4 == 0:
                rec.record_axes({"axes": {str(a): {"position": float(i)} for a in range(1, 7)}})
    return len(frames) / (time.perf_counter() - t0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _igtl_rate(n: int, deadline_s: float) -> tuple[float, int, int]:
    """Frames/s delivered by IgtlSource from a local pyigtl server sending ``n`` IMAGE messages.

    Returns (frames/s between the first and last frame received, frames received, dropped).
    """
    import pyigtl

    from app.imaging.igtl import IgtlSource

    port = _free_port()
    in_main = threading.current_thread() is threading.main_thread()
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)} if in_main else {}
    server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
    src = IgtlSource(port=port)
    stop = threading.Event()
    try:
        src.open()
        t_end = time.monotonic() + 5.0
        while not (src.connected and server.is_connected()) and time.monotonic() < t_end:
            time.sleep(0.01)
        if not src.connected:
            raise RuntimeError(f"bench: IgtlSource did not connect: {src.status().message}")
        frames = _frames(64, seed=2)
        messages = [pyigtl.ImageMessage(f[np.newaxis], device_name="Image_Reference") for f in frames]

        def produce() -> None:
            # pyigtl's queue silently drops beyond 100 messages: keep it below that
            for i in range(n):
                while len(server.outgoing_messages) > 50:
                    if stop.wait(0.0005):
                        return
                server.send_message(messages[i % len(messages)], wait=False)

        producer = threading.Thread(target=produce, daemon=True)
        received = 0
        first = last = 0.0
        producer.start()
        limit = time.monotonic() + deadline_s
        while received < n and time.monotonic() < limit:
            try:
                src.read(0.5)
            except Exception:
                if not producer.is_alive():
                    break
                continue
            last = time.perf_counter()
            if received == 0:
                first = last
            received += 1
        stop.set()
        producer.join(2.0)
        dropped = src.dropped_frames
    finally:
        src.close()
        server.stop()
        for sig, handler in saved.items():
            signal.signal(sig, handler)
    rate = (received - 1) / (last - first) if received > 1 and last > first else 0.0
    return rate, received, dropped


def run(quick: bool) -> list[Measurement]:
    import cv2

    from app.imaging.recording import RecordingReader

    n = 500 if quick else 3000
    out: list[Measurement] = []
    with tempfile.TemporaryDirectory(prefix="venibot-bench-sources-") as tmp:
        tmp_path = Path(tmp)
        frames = _frames(n)
        masks = (frames > 200).astype(np.uint8)
        npz = tmp_path / "frames.npz"
        np.savez(npz, frames=frames, masks=masks)
        rate, _ = _drain_rate(npz, n)
        out.append(
            Measurement(
                SUITE,
                "npz source frames/s",
                rate,
                "frames/s",
                SOURCE_TARGET_FPS,
                False,
                f"{n} frames with masks, fps=0",
            )
        )

        rec_path = tmp_path / "rec"
        write_rate = _record(rec_path, frames)
        out.append(
            Measurement(
                SUITE,
                "recorder write rate",
                write_rate,
                "frames/s",
                None,
                False,
                f"{n} frames + truth + mask + axes every 4th, incl. close/fsync",
            )
        )
        reader = RecordingReader(rec_path)
        n_rec = len(reader)
        reader.close()
        rate, _ = _drain_rate(rec_path, n_rec)
        out.append(
            Measurement(
                SUITE,
                "recording replay frames/s",
                rate,
                "frames/s",
                SOURCE_TARGET_FPS,
                False,
                f"{n_rec} frames, CRC checked, timeline attached",
            )
        )

        n_video = n // 5
        video = tmp_path / "clip.avi"
        _write_video(video, n_video, (640, 480))
        rate, _ = _drain_rate(video, n_video)
        out.append(
            Measurement(
                SUITE,
                "video source frames/s (640x480 MJPG, grabber-like)",
                rate,
                "frames/s",
                SOURCE_TARGET_FPS,
                False,
                f"{n_video} frames decoded, grey + INTER_AREA to 70x70",
            )
        )

        folder = tmp_path / "pngs"
        folder.mkdir()
        n_png = n // 5
        for i in range(n_png):
            cv2.imwrite(str(folder / f"f{i}.png"), frames[i])
        rate, _ = _drain_rate(folder, n_png)
        out.append(
            Measurement(
                SUITE, "folder source frames/s (PNG)", rate, "frames/s", SOURCE_TARGET_FPS, False, f"{n_png} 70x70 PNGs"
            )
        )

        # Files from other tools at a scanner's 640 x 480 (raw MetaImage memory-mapped; HDF5 and
        # DICOM read a frame at a time), a MATLAB v7 file and a multi-page TIFF at 70 x 70.
        n_seq = n // 5
        big = np.ascontiguousarray(np.repeat(np.repeat(frames[:n_seq], 7, axis=1), 10, axis=2)[:, :480, :640])
        written = _other_tool_files(tmp_path, big, frames[:n_png])
        for name, uri, count, detail in written:
            rate, _ = _drain_rate(uri, count)
            out.append(Measurement(SUITE, name, rate, "frames/s", SOURCE_TARGET_FPS, False, detail))

    n_igtl = 500 if quick else 3000
    rate, received, dropped = _igtl_rate(n_igtl, deadline_s=30.0)
    out.append(
        Measurement(
            SUITE,
            "OpenIGTLink source frames/s (local pyigtl server)",
            rate,
            "frames/s",
            SOURCE_TARGET_FPS,
            False,
            f"{received}/{n_igtl} IMAGE messages received, {dropped} dropped by the reader queue",
        )
    )
    return out


def _jpeg_loop(uncompressed, frames: np.ndarray):
    """``uncompressed`` (a DICOM loop) with its frames as baseline JPEG, as most scanners export."""
    import io

    from PIL import Image
    from pydicom.encaps import encapsulate
    from pydicom.uid import JPEGBaseline8Bit

    ds = uncompressed.copy()
    encoded = []
    for frame in frames:
        buf = io.BytesIO()
        Image.fromarray(frame).save(buf, format="JPEG", quality=90)
        encoded.append(buf.getvalue())
    ds.PixelData = encapsulate(encoded)
    ds["PixelData"].VR = "OB"
    ds.file_meta.TransferSyntaxUID = JPEGBaseline8Bit
    ds.LossyImageCompression = "01"
    return ds


def _other_tool_files(tmp_path: Path, big: np.ndarray, small: np.ndarray) -> list[tuple[str, str, int, str]]:
    """Write the files other tools make; ``(measurement, uri, frames, detail)`` for each."""
    import cv2
    import h5py
    import scipy.io
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import ExplicitVRLittleEndian, generate_uid

    n_big, n_small = len(big), len(small)
    mha = tmp_path / "clip.igs.mha"  # PLUS's sequence metafile
    header = f"ObjectType = Image\nNDims = 3\nDimSize = 640 480 {n_big}\nElementType = MET_UCHAR\n"
    header += "".join(f"Seq_Frame{i:04d}_Timestamp = {i / 30:.4f}\n" for i in range(n_big))
    mha.write_bytes((header + "ElementDataFile = LOCAL\n").encode() + big.tobytes())
    h5 = tmp_path / "sim.h5"  # as a Python simulator writes one, one chunk a frame
    with h5py.File(h5, "w") as f:
        f.create_dataset("frames", data=big, chunks=(1, *big.shape[1:]))
    ds = Dataset()  # a scanner's DICOM cine loop, uncompressed
    ds.file_meta = FileMetaDataset()
    ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds.file_meta.MediaStorageSOPClassUID = ds.SOPClassUID = "1.2.840.10008.5.1.4.1.1.3.1"
    ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID = generate_uid()
    ds.Modality, ds.FrameTime = "US", 33.3
    ds.set_pixel_data(big, "MONOCHROME2", 8)
    dcm = tmp_path / "loop.dcm"
    ds.save_as(dcm, enforce_file_format=True)
    jpeg = _jpeg_loop(ds, big)
    jpeg_dcm = tmp_path / "jpeg_loop.dcm"
    jpeg.save_as(jpeg_dcm, enforce_file_format=True)
    series = tmp_path / "series"  # the same loop exported one file a frame
    series.mkdir()
    n_series = min(n_big, 100)
    for k in range(n_series):
        one = ds.copy()
        one.SOPClassUID = one.file_meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.6.1"  # US Image
        one.SOPInstanceUID = one.file_meta.MediaStorageSOPInstanceUID = generate_uid()
        one.SeriesInstanceUID, one.InstanceNumber = "1.2.3.4", k + 1
        one.set_pixel_data(big[k], "MONOCHROME2", 8)
        one.pop("NumberOfFrames", None)
        one.save_as(series / f"IM_{k + 1:04d}", enforce_file_format=True)
    import nibabel

    voxels = np.ascontiguousarray(np.moveaxis(big, 0, -1).swapaxes(0, 1))  # x x y x N, as ITK lays it out
    nii, nii_gz = tmp_path / "sweep.nii", tmp_path / "sweep.nii.gz"
    for path in (nii, nii_gz):
        nibabel.save(nibabel.Nifti1Image(voxels, np.eye(4)), path)
    mat = tmp_path / "sweep.mat"  # MATLAB's H x W x N, compressed
    scipy.io.savemat(mat, {"bmode": np.moveaxis(small, 0, -1)}, do_compression=True)
    tiff = tmp_path / "stack.tif"
    cv2.imwritemulti(str(tiff), list(small))
    to70 = "INTER_AREA to 70x70"
    return [
        ("MetaImage sequence frames/s (640x480)", str(mha), n_big, f"{n_big} frames, raw, memory-mapped, {to70}"),
        ("HDF5 frames/s (640x480)", str(h5), n_big, f"{n_big} frames, read one at a time, {to70}"),
        ("DICOM cine loop frames/s (640x480)", str(dcm), n_big, f"{n_big} frames, decoded one at a time, {to70}"),
        ("DICOM JPEG cine loop frames/s (640x480)", str(jpeg_dcm), n_big,
         f"{n_big} baseline JPEG frames (Pillow), decoded one at a time, {to70}"),
        ("DICOM series folder frames/s (640x480)", str(series), n_series,
         f"{n_series} single-frame files, headers read at open (not timed), {to70}"),
        ("NIfTI frames/s (640x480)", str(nii), n_big, f"{n_big} frames, memory-mapped, {to70}"),
        ("NIfTI .nii.gz frames/s (640x480)", str(nii_gz), n_big,
         f"{n_big} frames, decompressed whole at open (not timed), {to70}"),
        ("MATLAB .mat frames/s", f"{mat}?layout=hwn", n_small,
         f"{n_small} 70x70 frames, compressed; the file is read whole at open (not timed)"),
        ("multi-page TIFF frames/s", str(tiff), n_small, f"{n_small} 70x70 pages"),
    ]  # fmt: skip
