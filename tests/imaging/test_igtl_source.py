"""OpenIGTLink client source against a pyigtl server on 127.0.0.1, and the publisher."""

from __future__ import annotations

import signal
import socket
import threading
import time
from contextlib import contextmanager

import numpy as np
import pyigtl
import pytest

from app.errors import PublishError, SourceError, SourceTimeoutError
from app.imaging.igtl import DEFAULT_PORT, IgtlDevice, IgtlPublisher, IgtlSource, parse_igtl_uri
from app.imaging.source import FRAME_SHAPE, SourceState
from app.imaging.sources import make_source

pytestmark = pytest.mark.timeout(60)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def plus_like_server(port: int):
    """A pyigtl server standing in for PLUS; restores the signal handlers pyigtl replaces."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
    try:
        yield server
    finally:
        server.stop()
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def wait_connected(src: IgtlSource, server=None, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if src.connected and (server is None or server.is_connected()):
            return
        time.sleep(0.01)
    raise AssertionError(f"not connected: {src.status()}")


def image(value: int = 0) -> np.ndarray:
    a = np.arange(70 * 70, dtype=np.uint16).reshape(FRAME_SHAPE) % 251
    return ((a + value) % 256).astype(np.uint8)


def send_image(server, device="Image_Reference", value=0, layout="plus"):
    a = image(value)
    data = a[np.newaxis] if layout == "plus" else a
    server.send_message(pyigtl.ImageMessage(data, device_name=device), wait=False)


def read_frame(src, timeout_s=3.0):
    return src.read(timeout_s)


def test_uri_parsing():
    assert parse_igtl_uri("igtl://plus.local") == ("plus.local", DEFAULT_PORT, {})
    assert parse_igtl_uri("igtl://127.0.0.1:1234?device=Image_Probe") == ("127.0.0.1", 1234, {"device": "Image_Probe"})
    for bad in ("igtl://", "igtl://host:99999", "igtl://host:abc"):
        with pytest.raises(SourceError):
            parse_igtl_uri(bad)
    with pytest.raises(SourceError, match="unknown option"):
        make_source("igtl://127.0.0.1:5?colour=red")


def test_receives_frames_from_a_pyigtl_server():
    port = free_port()
    with plus_like_server(port) as server, make_source(f"igtl://127.0.0.1:{port}") as src:
        wait_connected(src, server)
        server.send_message(pyigtl.TransformMessage(np.eye(4), device_name="ProbeToReference"), wait=False)
        time.sleep(0.1)
        for v in range(3):
            send_image(server, value=v)
        frames = [read_frame(src) for _ in range(3)]
        # a 2-D array packed by pyigtl itself arrives as (rows, cols, 1)
        send_image(server, value=9, layout="2d")
        last = read_frame(src)
        status = src.status()
    for v, f in enumerate(frames):
        assert f.index == v
        assert f.image.shape == FRAME_SHAPE and f.image.dtype == np.uint8
        np.testing.assert_array_equal(f.image, image(v))
        assert f.meta["device"] == "Image_Reference"
        assert f.meta["received_shape"] == (1, 70, 70)
        np.testing.assert_allclose(f.meta["transforms"]["ProbeToReference"], np.eye(4))
    np.testing.assert_array_equal(last.image, image(9))
    assert last.meta["received_shape"] == (70, 70, 1)
    assert status.state is SourceState.STREAMING
    assert "Image_Reference" in status.message and "ProbeToReference" in status.message
    assert src.status().state is SourceState.CLOSED


def test_first_image_device_is_used_and_names_listed():
    port = free_port()
    with plus_like_server(port) as server, IgtlSource(port=port) as src:
        wait_connected(src, server)
        send_image(server, device="Image_Probe", value=1)
        first = read_frame(src)
        send_image(server, device="Image_Other", value=2)
        send_image(server, device="Image_Probe", value=3)
        second = read_frame(src)
        assert src.active_device == "Image_Probe"
        assert set(src.image_devices()) == {"Image_Probe", "Image_Other"}
    assert first.meta["device"] == second.meta["device"] == "Image_Probe"
    np.testing.assert_array_equal(second.image, image(3))


def test_device_name_mismatch_is_said_clearly():
    port = free_port()
    with plus_like_server(port) as server, make_source(f"igtl://127.0.0.1:{port}?device=Image_Probe") as src:
        wait_connected(src, server)
        for v in range(3):
            send_image(server, device="Image_Reference", value=v)
        time.sleep(0.2)
        t0 = time.monotonic()
        with pytest.raises(SourceTimeoutError) as info:
            src.read(0.3)
        assert time.monotonic() - t0 < 1.0
        message = str(info.value)
        assert "'Image_Probe'" in message and "Image_Reference" in message and "device=Image_Reference" in message
        assert "device=Image_Reference" in src.status().message
        send_image(server, device="Image_Probe", value=5)
        np.testing.assert_array_equal(read_frame(src).image, image(5))


def test_no_server_is_connecting_and_read_times_out():
    port = free_port()
    with IgtlSource(port=port, max_backoff_s=0.2) as src:
        assert src.status().state is SourceState.CONNECTING
        t0 = time.monotonic()
        with pytest.raises(SourceTimeoutError, match="not connected"):
            src.read(0.3)
        assert time.monotonic() - t0 < 0.8
        assert "Connection refused" in src.status().message or "cannot connect" in src.status().message


def test_server_drop_then_reconnect():
    port = free_port()
    src = IgtlSource(port=port, initial_backoff_s=0.05, max_backoff_s=0.2)
    try:
        with plus_like_server(port) as server:
            src.open()
            wait_connected(src, server)
            send_image(server, value=1)
            assert read_frame(src).index == 0
        # the server is gone: the source notices and reconnects with backoff
        deadline = time.monotonic() + 5
        while src.connected and time.monotonic() < deadline:
            time.sleep(0.01)
        assert not src.connected
        assert src.status().state is SourceState.CONNECTING
        with pytest.raises(SourceTimeoutError):
            src.read(0.2)
        with plus_like_server(port) as server:
            wait_connected(src, server)
            send_image(server, value=2)
            f = read_frame(src)
            assert f.index == 1
            np.testing.assert_array_equal(f.image, image(2))
            assert src.status().state is SourceState.STREAMING
    finally:
        src.close()


def test_garbage_from_the_server_resets_the_link_without_crashing(caplog):
    port = free_port()
    with socket.socket() as srv:
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(1)
        srv.settimeout(5)
        with IgtlSource(port=port, max_backoff_s=0.2) as src:
            conn, _ = srv.accept()
            # a header announcing an absurd body size
            conn.sendall(
                b"\x00\x01IMAGE\x00\x00\x00\x00\x00\x00\x00" + b"x" * 20 + b"\x00" * 8 + b"\xff" * 8 + b"\x00" * 8
            )
            conn2, _ = srv.accept()  # it dropped the link and came back
            assert any("exceeds" in r.getMessage() for r in caplog.records)
            with pytest.raises(SourceTimeoutError):
                src.read(0.1)
            conn.close()
            conn2.close()


def test_close_is_prompt_and_idempotent():
    port = free_port()
    src = IgtlSource(port=port)
    src.open()
    t0 = time.monotonic()
    src.close()
    src.close()
    assert time.monotonic() - t0 < 3.5
    with pytest.raises(SourceError, match="closed"):
        src.read(0.1)


# -- publisher ------------------------------------------------------------------------------


def test_publisher_to_pyigtl_client():
    probe_T_tip = np.eye(4)
    probe_T_tip[:3, 3] = (1.0, 2.0, 15.0)
    ref_T_probe = np.eye(4)
    ref_T_probe[:3, 3] = (100.0, -20.0, 5.0)
    mask = np.zeros(FRAME_SHAPE, np.uint8)
    mask[30:40, 30:40] = 1
    with IgtlPublisher(port=0) as pub:
        client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=pub.port)
        try:
            assert pub.wait_for_clients(1, timeout_s=5)
            pub.publish(image=image(4), mask=mask, probe_T_needle_tip=probe_T_tip, reference_T_probe=ref_T_probe)
            assert pub.flush(3.0)
            got = {d: client.wait_for_message(str(d), timeout=3) for d in IgtlDevice}
        finally:
            client.stop()
        status = pub.status()
    assert all(m is not None for m in got.values()), got
    img = got[IgtlDevice.IMAGE]
    assert img.image.shape == (1, 70, 70)
    np.testing.assert_array_equal(img.image[0], image(4))
    np.testing.assert_array_equal(got[IgtlDevice.MASK].image[0], mask)
    np.testing.assert_allclose(got[IgtlDevice.NEEDLE_TIP_TO_PROBE].matrix, probe_T_tip, atol=1e-5)
    np.testing.assert_allclose(got[IgtlDevice.PROBE_TO_REFERENCE].matrix, ref_T_probe, atol=1e-5)
    # the image is placed in the reference frame in mm: pixel spacing of a 14.4 x 24 mm view
    ijk = img.ijk_to_world_matrix
    assert np.linalg.norm(ijk[:3, 0]) == pytest.approx(14.4 / 70, rel=1e-5)
    assert np.linalg.norm(ijk[:3, 1]) == pytest.approx(24.0 / 70, rel=1e-5)
    assert status.messages_queued == 4 and status.bytes_sent > 2 * 4900


def test_publisher_to_our_own_source_and_bad_input():
    with IgtlPublisher(port=0) as pub, IgtlSource(port=pub.port) as src:
        wait_connected(src)
        assert pub.wait_for_clients(1, 5)
        for v in range(5):
            pub.publish(image=image(v))
        frames = [read_frame(src) for _ in range(5)]
        assert [f.index for f in frames] == list(range(5))
        np.testing.assert_array_equal(frames[-1].image, image(4))
        with pytest.raises(PublishError, match="4x4"):
            pub.publish(probe_T_needle_tip=np.eye(3))
        with pytest.raises(PublishError, match="last row"):
            pub.publish(reference_T_probe=np.ones((4, 4)))
        bad = np.eye(4)
        bad[0, 3] = np.nan
        with pytest.raises(PublishError):
            pub.publish(reference_T_probe=bad)
        with pytest.raises(PublishError, match="NaN"):
            pub.publish(image=np.full(FRAME_SHAPE, np.nan))


def test_publisher_without_clients_drops_and_port_in_use():
    with IgtlPublisher(port=0) as pub:
        pub.publish(image=image())
        assert pub.status().messages_dropped == 1 and pub.status().clients == 0
        with pytest.raises(PublishError, match="in use|cannot serve"):
            IgtlPublisher(port=pub.port)


def test_publisher_client_mode_connects_to_a_server():
    port = free_port()
    with plus_like_server(port) as server, IgtlPublisher(port=port, mode="client", max_backoff_s=0.2) as pub:
        assert pub.wait_for_clients(1, 5)
        pub.publish_transform("NeedleTipToProbe", np.eye(4))
        msg = server.wait_for_message("NeedleTipToProbe", timeout=3)
    assert msg is not None and msg.message_type == "TRANSFORM"


@pytest.mark.parametrize(
    ("dtype", "scale"),
    [(np.uint16, 4095 / 255), (np.float32, 1 / 255)],
)
def test_sixteen_bit_and_float_images_are_scaled(dtype, scale):
    port = free_port()
    with plus_like_server(port) as server, IgtlSource(port=port) as src:
        wait_connected(src, server)
        values = (image(0).astype(np.float64) * scale).astype(dtype)
        values.flat[0] = 4095 if dtype == np.uint16 else 1.0  # the full-scale pixel fixes the range
        server.send_message(pyigtl.ImageMessage(values[np.newaxis], device_name="Image_Reference"), wait=False)
        f = read_frame(src)
    expected = image(0).astype(np.int16)
    diff = np.abs(f.image.astype(np.int16) - expected)
    assert diff.flat[1:].max() <= 1
    assert f.image.flat[0] == 255


def test_options_a_source_does_not_take_are_source_errors():
    with pytest.raises(SourceError, match="bad option"):
        make_source("igtl://127.0.0.1:5", fps=0)


def test_a_stalled_viewer_never_blocks_publishing():
    with (
        IgtlPublisher(port=0, max_backlog_bytes=64 * 1024) as pub,
        socket.create_connection(("127.0.0.1", pub.port)) as c,
    ):
        c.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        assert pub.wait_for_clients(1, 5)
        # ~10 MB, far more than the socket buffers and the backlog, to a viewer that never
        # reads: a publisher that waited on it would hang here for good. The bound is for
        # that hang only (a loaded CI machine may take several seconds), not a speed target.
        publisher = threading.Thread(
            target=lambda: [pub.publish_image(image(v % 256)) for v in range(2000)], daemon=True
        )
        publisher.start()
        publisher.join(timeout=120)
        assert not publisher.is_alive(), "publish_image blocked on a stalled viewer"
        status = pub.status()
        assert status.messages_dropped > 0 and status.clients == 1


def test_a_message_stalled_half_way_resets_the_link(caplog):
    port = free_port()
    header_and_half = pyigtl.ImageMessage(image()[np.newaxis], device_name="Image_Reference").pack()[:2000]
    with socket.socket() as srv:
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(2)
        srv.settimeout(5)
        with IgtlSource(port=port, stall_timeout_s=0.3, initial_backoff_s=0.05) as src:
            conn, _ = srv.accept()
            conn.sendall(header_and_half)
            t0 = time.monotonic()
            conn2, _ = srv.accept()  # the source gave up on the stalled message and reconnected
            assert time.monotonic() - t0 < 3.0
            assert any("stalled" in r.getMessage() for r in caplog.records)
            with pytest.raises(SourceTimeoutError):  # the torn message never became a frame
                src.read(0.1)
            conn.close()
            conn2.close()


def test_mask_device_can_be_selected():
    mask = np.zeros(FRAME_SHAPE, np.uint8)
    mask[5:9, 5:9] = 1
    with IgtlPublisher(port=0) as pub, make_source(f"igtl://127.0.0.1:{pub.port}?device=Mask_Reference") as src:
        wait_connected(src)
        assert pub.wait_for_clients(1, 5)
        pub.publish(image=image(1), mask=mask)
        f = read_frame(src)
    assert f.meta["device"] == "Mask_Reference"
    np.testing.assert_array_equal(f.image, mask)


def test_header_v2_metadata_and_unknown_message_types():
    import struct

    from pyigtl.messages import CRC64

    port = free_port()
    with plus_like_server(port) as server, IgtlSource(port=port) as src:
        wait_connected(src, server)
        # an OpenIGTLink v3 peer: STATUS (unknown to pyigtl) then IMAGE with header v2 + metadata
        body = struct.pack(">HQ20s", 1, 0, b"OK") + b"\0"
        header = struct.pack(">H12s20sIIQQ", 1, b"STATUS", b"Server", 0, 0, len(body), CRC64(body))
        msg = pyigtl.ImageMessage(image(3)[np.newaxis], device_name="Image_Reference")
        msg.header_version = 2
        msg.metadata = {"Vendor": "test"}
        server.send_message(pyigtl.StringMessage("hello", device_name="Note"), wait=False)

        class Raw(pyigtl.MessageBase):
            def __init__(self, data):
                super().__init__()
                self._data = data
                self._valid_message = True

            def pack(self):  # prepacked bytes, sent as they are by the server's queue
                return self._data

        server.send_message(Raw(header + body), wait=False)
        server.send_message(msg, wait=False)
        f = read_frame(src)
        seen = src.devices_seen()
    np.testing.assert_array_equal(f.image, image(3))
    assert seen["Server"] == {"STATUS": 1} and seen["Note"] == {"STRING": 1}


def _label(k: int) -> np.ndarray:
    m = np.zeros((1, *FRAME_SHAPE), np.uint8)
    m[0, 10 + 5 * k : 20 + 5 * k, 30:40] = 1
    return m


def test_mask_device_pairs_label_images_with_their_frames_by_timestamp():
    port = free_port()
    uri = f"igtl://127.0.0.1:{port}?device=Image_Reference&mask_device=Mask_Reference&mask_wait_s=0.3"
    with plus_like_server(port) as server, make_source(uri) as src:
        wait_connected(src, server)
        t0 = time.time()
        for k in range(4):
            t = t0 + 0.04 * k
            frame = pyigtl.ImageMessage(image(k)[np.newaxis], device_name="Image_Reference", timestamp=t)
            label = pyigtl.ImageMessage(_label(k), device_name="Mask_Reference", timestamp=t)
            if k == 2:
                order = [frame]  # frame 2 comes without its mask
            elif k == 1:
                order = [label, frame]  # the mask may come first
            else:
                order = [frame, label]
            for msg in order:
                server.send_message(msg, wait=False)
            time.sleep(0.05)
        frames = [read_frame(src) for _ in range(4)]
        status = src.status()
    assert [f.index for f in frames] == [0, 1, 2, 3]
    for k in (0, 1, 3):
        np.testing.assert_array_equal(frames[k].image, image(k))
        np.testing.assert_array_equal(frames[k].truth.mask, _label(k)[0])  # each frame its own mask
    assert frames[2].truth is None  # no mask came: on without one, after the wait
    assert "masks from 'Mask_Reference': 3 of 4 frames paired" in status.message
    with pytest.raises(SourceError, match="both 'Image_Reference'"):
        make_source(f"igtl://127.0.0.1:{port}?device=Image_Reference&mask_device=Image_Reference")


def test_publisher_frames_and_masks_reach_our_source_as_truth():
    with IgtlPublisher(port=0) as pub, IgtlSource(port=pub.port, mask_device=IgtlDevice.MASK) as src:
        wait_connected(src)
        assert pub.wait_for_clients(1, 5)
        for k in range(5):
            pub.publish(image=image(k), mask=_label(k)[0], timestamp_s=1000.0 + k)
        frames = [read_frame(src) for _ in range(5)]
    for k, f in enumerate(frames):
        np.testing.assert_array_equal(f.image, image(k))
        np.testing.assert_array_equal(f.truth.mask, _label(k)[0])


def test_a_slicer_label_map_of_several_structures_gives_the_vein_of_mask_label():
    port = free_port()
    uri = f"igtl://127.0.0.1:{port}?device=Image_Reference&mask_device=Mask_Reference&mask_wait_s=0.3&mask_label=2"
    labels = np.zeros((1, *FRAME_SHAPE), np.uint8)
    labels[0, 10:20, 10:20] = 1  # artery
    labels[0, 40:50, 30:45] = 2  # vein
    with plus_like_server(port) as server, make_source(uri) as src:
        wait_connected(src, server)
        t = time.time()
        server.send_message(pyigtl.ImageMessage(image(0)[np.newaxis], device_name="Image_Reference", timestamp=t))
        server.send_message(pyigtl.ImageMessage(labels, device_name="Mask_Reference", timestamp=t))
        f = read_frame(src)
    np.testing.assert_array_equal(f.truth.mask, (labels[0] == 2).astype(np.uint8))
    assert f.truth.centroid_px == pytest.approx((37.0, 44.5))
    with pytest.raises(SourceError, match="mask_label must be a whole number"):
        make_source(f"igtl://127.0.0.1:{port}?mask_device=M&mask_label=vein")


def test_the_image_matrix_gives_the_pixel_spacing_and_an_identity_gives_none():
    port = free_port()
    ijk = np.diag([0.3, 0.3125, 1.0, 1.0])  # i (columns) 0.3 mm, j (rows) 0.3125 mm
    with plus_like_server(port) as server, make_source(f"igtl://127.0.0.1:{port}?device=Image_Reference") as src:
        wait_connected(src, server)
        server.send_message(
            pyigtl.ImageMessage(image(0)[np.newaxis], device_name="Image_Reference", ijk_to_world_matrix=ijk)
        )
        scaled = read_frame(src)
        server.send_message(pyigtl.ImageMessage(image(1)[np.newaxis], device_name="Image_Reference"))
        plain = read_frame(src)
    assert scaled.meta["pixel_spacing_mm"] == pytest.approx((0.3125, 0.3))
    assert "pixel_spacing_mm" not in plain.meta and plain.meta["spacing_mm"] == pytest.approx((1.0, 1.0))


def test_a_roi_cuts_a_servers_screens_and_a_roi_that_does_not_fit_is_the_reason_given():
    screen = np.zeros((120, 160), np.uint8)
    screen[20:90, 30:100] = image(3)  # the picture inside a grabbed screen
    port = free_port()
    with plus_like_server(port) as server, make_source(f"igtl://127.0.0.1:{port}?roi=30,20,100,90") as src:
        wait_connected(src, server)
        server.send_message(pyigtl.ImageMessage(screen[np.newaxis], device_name="Image_Reference"), wait=False)
        f = read_frame(src)
    np.testing.assert_array_equal(f.image, image(3))
    assert f.meta["crop_px"] == (30, 20) and f.meta["uncropped_shape"] == (120, 160)
    port = free_port()
    with plus_like_server(port) as server, make_source(f"igtl://127.0.0.1:{port}?roi=30,20,200,90") as src:
        wait_connected(src, server)
        server.send_message(pyigtl.ImageMessage(screen[np.newaxis], device_name="Image_Reference"), wait=False)
        with pytest.raises(SourceError, match=r"1 message\(s\) refused, the first: .*roi=30,20,200,90.* lies outside"):
            src.read(1.0)
