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

        # A PLUS-style sequence metafile (640 x 480, raw: memory-mapped) and a multi-page TIFF stack.
        n_seq = n // 5
        big = np.repeat(np.repeat(frames[:n_seq], 7, axis=1), 10, axis=2)[:, :480, :640]
        mha = tmp_path / "clip.igs.mha"
        header = f"ObjectType = Image\nNDims = 3\nDimSize = 640 480 {n_seq}\nElementType = MET_UCHAR\n"
        header += "".join(f"Seq_Frame{i:04d}_Timestamp = {i / 30:.4f}\n" for i in range(n_seq))
        mha.write_bytes((header + "ElementDataFile = LOCAL\n").encode() + np.ascontiguousarray(big).tobytes())
        rate, _ = _drain_rate(mha, n_seq)
        out.append(
            Measurement(
                SUITE, "MetaImage sequence frames/s (640x480)", rate, "frames/s", SOURCE_TARGET_FPS, False,
                f"{n_seq} frames, raw, memory-mapped, INTER_AREA to 70x70",
            )
        )  # fmt: skip
        # A MATLAB v7 file (compressed, MATLAB's H x W x N order): read whole, then indexed.
        import scipy.io

        mat = tmp_path / "sweep.mat"
        scipy.io.savemat(mat, {"bmode": np.moveaxis(frames[:n_png], 0, -1)}, do_compression=True)
        rate, _ = _drain_rate(f"{mat}?layout=hwn", n_png)
        out.append(
            Measurement(
                SUITE, "MATLAB .mat frames/s", rate, "frames/s", SOURCE_TARGET_FPS, False,
                f"{n_png} 70x70 frames, compressed; the file is read whole at open (not timed)",
            )
        )  # fmt: skip
        # An HDF5 file as a Python simulator writes one (640 x 480, chunked per frame), read frame by frame.
        import h5py

        h5 = tmp_path / "sim.h5"
        with h5py.File(h5, "w") as f:
            f.create_dataset("frames", data=big, chunks=(1, *big.shape[1:]))
        rate, _ = _drain_rate(h5, n_seq)
        out.append(
            Measurement(
                SUITE, "HDF5 frames/s (640x480)", rate, "frames/s", SOURCE_TARGET_FPS, False,
                f"{n_seq} frames, one chunk a frame, read one at a time, INTER_AREA to 70x70",
            )
        )  # fmt: skip
        # A DICOM ultrasound cine loop as scanners export it (640 x 480, uncompressed), frame by frame.
        from pydicom.dataset import Dataset, FileMetaDataset
        from pydicom.uid import ExplicitVRLittleEndian, generate_uid

        ds = Dataset()
        ds.file_meta = FileMetaDataset()
        ds.file_meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds.file_meta.MediaStorageSOPClassUID = ds.SOPClassUID = "1.2.840.10008.5.1.4.1.1.3.1"
        ds.file_meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID = generate_uid()
        ds.Modality, ds.FrameTime = "US", 33.3
        ds.set_pixel_data(np.ascontiguousarray(big), "MONOCHROME2", 8)
        dcm = tmp_path / "loop.dcm"
        ds.save_as(dcm, enforce_file_format=True)
        del ds
        rate, _ = _drain_rate(dcm, n_seq)
        out.append(
            Measurement(
                SUITE, "DICOM cine loop frames/s (640x480)", rate, "frames/s", SOURCE_TARGET_FPS, False,
                f"{n_seq} frames, uncompressed, decoded one at a time, INTER_AREA to 70x70",
            )
        )  # fmt: skip
        tiff = tmp_path / "stack.tif"
        cv2.imwritemulti(str(tiff), list(frames[:n_png]))
        rate, _ = _drain_rate(tiff, n_png)
        out.append(
            Measurement(
                SUITE, "multi-page TIFF frames/s", rate, "frames/s", SOURCE_TARGET_FPS, False, f"{n_png} 70x70 pages"
            )
        )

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
