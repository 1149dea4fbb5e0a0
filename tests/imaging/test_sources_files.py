"""File, folder, video and camera sources; the URI factory; normalisation; replay controls."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.errors import SourceError, SourceTimeoutError
from app.imaging.source import FRAME_SHAPE, FrameSource, SourceState
from app.imaging.sources import (
    CameraSource,
    FolderSource,
    ImageNormalizer,
    NpzSource,
    VideoSource,
    make_source,
    mask_centroid_px,
    natural_key,
    open_source,
)


def _frames(n: int, seed: int = 0, shape=FRAME_SHAPE) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, *shape), dtype=np.uint8)


@pytest.fixture
def npz_path(tmp_path):
    frames = _frames(12)
    masks = np.zeros_like(frames)
    masks[:, 30:40, 20:30] = 1
    path = tmp_path / "clip.npz"
    np.savez(path, frames=frames, masks=masks)
    return path, frames, masks


def _write_video(path, n=8, size=(120, 90), fps=25.0):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for i in range(n):
        writer.write(np.full((size[1], size[0], 3), 20 + i * 25, np.uint8))
    writer.release()
    return path


# -- npz --------------------------------------------------------------------------------------


def test_npz_returns_every_frame_with_truth(npz_path):
    path, frames, masks = npz_path
    with open_source(path, fps=0) as src:
        assert isinstance(src, FrameSource)
        got = list(src)
        assert src.status().state is SourceState.ENDED
        assert src.read(0.1) is None  # an ended source keeps answering None
    assert len(got) == len(frames)
    for i, f in enumerate(got):
        assert f.index == i
        assert f.image.dtype == np.uint8 and f.image.shape == FRAME_SHAPE
        np.testing.assert_array_equal(f.image, frames[i])
        np.testing.assert_array_equal(f.truth.mask, masks[i])
        assert f.truth.centroid_px == pytest.approx((24.5, 34.5))
    ts = [f.timestamp_s for f in got]
    assert ts == sorted(ts)
    assert src.status().state is SourceState.CLOSED


def test_npz_labeled_and_volunteer_keys(tmp_path):
    frames = _frames(4)
    masks = np.ones_like(frames)
    path = tmp_path / "ds.npz"
    np.savez(path, frames=frames, masks=masks, volunteer=np.array([0, 0, 1, 1]), labeled=np.array([1, 0, 1, 0], bool))
    with open_source(path, fps=0) as src:
        got = list(src)
    assert [f.truth is not None for f in got] == [True, False, True, False]
    assert [f.meta["volunteer"] for f in got] == [0, 0, 1, 1]


def test_npz_replays_at_its_own_rate(tmp_path):
    path = tmp_path / "timed.npz"
    np.savez(path, frames=_frames(6), fps=np.array(50.0))
    with open_source(path) as src:
        t0 = time.monotonic()
        got = list(src)
        elapsed = time.monotonic() - t0
    assert len(got) == 6
    assert elapsed >= 5 / 50 * 0.9  # 5 intervals at 50 Hz
    assert got[-1].timestamp_s == pytest.approx(5 / 50)


def test_chosen_fps_from_uri(npz_path):
    path, frames, _ = npz_path
    with open_source(f"{path}?fps=100") as src:
        assert src.fps == 100.0
        t0 = time.monotonic()
        for _ in range(6):
            src.read(1.0)
        assert time.monotonic() - t0 >= 5 / 100 * 0.9


@pytest.mark.parametrize(
    ("content", "match"),
    [
        (b"PK\x03\x04 definitely not a zip", "cannot read"),
        (b"", "cannot read"),
    ],
)
def test_corrupt_npz_is_a_source_error(tmp_path, content, match):
    path = tmp_path / "bad.npz"
    path.write_bytes(content)
    with pytest.raises(SourceError, match=match):
        open_source(path)


def test_truncated_npz_is_a_source_error(tmp_path, npz_path):
    path, _, _ = npz_path
    data = path.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(SourceError):
        open_source(cut)


def test_npz_without_frames_or_wrong_masks(tmp_path):
    p = tmp_path / "noframes.npz"
    np.savez(p, volunteer=np.arange(2), a=_frames(2), b=_frames(2, seed=1))
    with pytest.raises(SourceError, match="no 'frames'.*several could be frames \\(a, b\\)"):
        open_source(p)
    p1 = tmp_path / "noimages.npz"
    np.savez(p1, fps=np.array(10.0))
    with pytest.raises(SourceError, match="no 'frames'"):
        open_source(p1)
    p2 = tmp_path / "badmasks.npz"
    np.savez(p2, frames=_frames(3), masks=np.zeros((2, 70, 70), np.uint8))
    with pytest.raises(SourceError, match="masks"):
        open_source(p2)


@pytest.mark.parametrize(
    ("arrays", "key"),
    [
        ({"images": 0, "mask": "m"}, "images"),  # another tool's names
        ({"arr_0": 0}, "arr_0"),  # np.savez(path, frames) without a name
        ({"stack": 0, "fps": np.array(10.0)}, "stack"),  # the only image stack
        ({"images": 0, "labels": 1}, "images"),  # a known name wins over another stack
    ],
)
def test_npz_frames_under_other_names(tmp_path, caplog, arrays, key):
    frames = {0: _frames(3), 1: _frames(3, seed=5)}
    masks = (frames[0] > 128).astype(np.uint8)
    path = tmp_path / "other.npz"
    np.savez(path, **{k: masks if v == "m" else frames[v] if isinstance(v, int) else v for k, v in arrays.items()})
    with open_source(path, fps=0) as src:
        got = list(src)
    np.testing.assert_array_equal(np.stack([f.image for f in got]), frames[0])
    assert f"frames from {key!r}" in caplog.text
    if "mask" in arrays:
        np.testing.assert_array_equal(got[1].truth.mask, masks[1])


def test_npy_file_is_a_frame_stack_or_one_frame(tmp_path):
    frames = _frames(4)
    np.save(tmp_path / "stack.npy", frames)
    np.save(tmp_path / "one.npy", frames[2])
    with open_source(tmp_path / "stack.npy", fps=0) as src:
        np.testing.assert_array_equal(np.stack([f.image for f in src]), frames)
    with open_source(tmp_path / "one.npy", fps=0) as src:
        (only,) = list(src)
    np.testing.assert_array_equal(only.image, frames[2])
    rgb = np.stack([frames[0], frames[1], frames[2]], axis=-1)  # (70, 70, 3): one colour image, not 70 frames
    np.save(tmp_path / "rgb.npy", rgb)
    mask = (frames[3] > 128).astype(np.uint8)
    np.savez(tmp_path / "rgb.npz", image=rgb, mask=mask)
    for name in ("rgb.npy", "rgb.npz"):
        with open_source(tmp_path / name, fps=0) as src:
            (only,) = list(src)
        grey = 0.299 * frames[0] + 0.587 * frames[1] + 0.114 * frames[2]  # RGB order, as numpy tools keep it
        assert np.abs(only.image.astype(float) - grey).max() <= 1.0, name
    np.testing.assert_array_equal(only.truth.mask, mask)  # the image's own (H, W) mask
    np.save(tmp_path / "objects.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(SourceError):
        open_source(tmp_path / "objects.npy")


def test_npy_frames_find_their_masks_in_a_file_beside_them(tmp_path):
    frames = _frames(4)
    masks = np.zeros_like(frames)
    masks[:, 30:40, 20:35] = 255  # drawn 0/255, as image tools save them
    for sub, frame_name, mask_name in (("a", "scan.npy", "scan_mask.npy"), ("b", "X.npy", "Y.npy"),
                                       ("c", "images.npy", "masks.npy")):  # fmt: skip
        (tmp_path / sub).mkdir()
        np.save(tmp_path / sub / frame_name, frames)
        np.save(tmp_path / sub / mask_name, masks)
        with open_source(tmp_path / sub / frame_name, fps=0) as src:
            got = list(src)
        np.testing.assert_array_equal(got[3].truth.mask, masks[3] > 0, err_msg=sub)
    (tmp_path / "d").mkdir()  # y.npy of class labels (N,), not masks: no truth, no error
    np.save(tmp_path / "d" / "x.npy", frames)
    np.save(tmp_path / "d" / "y.npy", np.arange(4))
    with open_source(tmp_path / "d" / "x.npy", fps=0) as src:
        assert all(f.truth is None for f in src)
    np.save(tmp_path / "a" / "scan_mask.npy", masks[:2])  # the project's own name: a mismatch is an error
    with pytest.raises(SourceError, match="mask"):
        open_source(tmp_path / "a" / "scan.npy")


@pytest.mark.parametrize("given", ["root", "images"])
def test_folder_with_a_mask_folder_beside_the_images(tmp_path, given):
    frames = _frames(3, seed=2)
    (tmp_path / "images" / "v1").mkdir(parents=True)
    (tmp_path / "masks" / "v1").mkdir(parents=True)
    for i, frame in enumerate(frames):
        cv2.imwrite(str(tmp_path / "images" / "v1" / f"f{i}.jpg"), frame, [cv2.IMWRITE_JPEG_QUALITY, 100])
        if i != 1:  # frame 1 has no mask
            mask = np.zeros(FRAME_SHAPE, np.uint8)
            mask[10 + i : 20 + i, 30:40] = 255
            cv2.imwrite(str(tmp_path / "masks" / "v1" / f"f{i}.png"), mask)
    with open_source(tmp_path if given == "root" else tmp_path / "images", fps=0) as src:
        got = list(src)
    assert [f.meta["file"].replace("\\", "/").split("/")[-1] for f in got] == ["f0.jpg", "f1.jpg", "f2.jpg"]
    assert all(f.meta["volunteer"] == "v1" for f in got)
    assert got[1].truth is None or got[1].truth.mask is None
    for i in (0, 2):
        rows = np.flatnonzero(got[i].truth.mask.any(axis=1))
        assert (rows.min(), rows.max()) == (10 + i, 19 + i)


def test_nan_frames_are_dropped_never_passed_on(tmp_path):
    frames = np.random.default_rng(1).random((5, 70, 70)).astype(np.float32)
    frames[2, 10, 10] = np.nan
    path = tmp_path / "f.npz"
    np.savez(path, frames=frames)
    with open_source(path, fps=0) as src:
        got = list(src)
        assert "NaN" in src.status().message
    assert [f.index for f in got] == [0, 1, 3, 4]
    for f in got:
        assert f.image.dtype == np.uint8
        np.testing.assert_array_equal(f.image, np.rint(frames[f.index] * 255).astype(np.uint8))


def test_keep_doubtful_delivers_flagged_blank_frames_in_file_order(tmp_path):
    # Tools that need one row per frame of the file (venibot segment) ask for doubtful frames.
    frames = np.random.default_rng(1).random((4, 70, 70)).astype(np.float32)
    frames[2, 10, 10] = np.inf
    path = tmp_path / "f.npz"
    np.savez(path, frames=frames)
    for options, uri in (({"keep_doubtful": True}, path), ({}, f"{path}?keep_doubtful=1")):
        with open_source(uri, fps=0, **options) as src:
            got = list(src)
            assert "flagged doubtful" in src.status().message
        assert [f.index for f in got] == [0, 1, 2, 3]
        assert "NaN/inf" in got[2].meta["doubtful"] and not got[2].image.any()
        assert got[2].image.shape == FRAME_SHAPE and got[2].image.dtype == np.uint8
        assert all("doubtful" not in got[i].meta for i in (0, 1, 3))


# -- normalisation --------------------------------------------------------------------------


def test_resize_and_grey_note_logged_once(caplog):
    norm = ImageNormalizer("test:", channel_order="bgr")
    colour = np.zeros((140, 100, 3), np.uint8)
    colour[..., 2] = 200  # red in BGR
    with caplog.at_level("WARNING"):
        for _ in range(5):
            image, meta = norm(colour)
    assert image.shape == FRAME_SHAPE and image.dtype == np.uint8
    assert meta["original_shape"] == (140, 100)
    assert meta["converted"] == "colour_to_grey"
    assert int(image[35, 35]) == round(0.299 * 200)
    resize_notes = [r for r in caplog.records if "resized" in r.getMessage()]
    assert len(resize_notes) == 1


def test_sixteen_bit_uses_the_data_bit_depth():
    norm = ImageNormalizer("test:")
    twelve_bit = np.full(FRAME_SHAPE, 4095, np.uint16)
    image, _ = norm(twelve_bit)
    assert int(image.max()) == 255  # 12-bit full scale, not 16x too dark
    half, _ = norm(np.full(FRAME_SHAPE, 2048, np.uint16))
    assert int(half[0, 0]) == round(2048 * 255 / 4095)


@pytest.mark.parametrize(
    "shape",
    [(70, 70), (1, 70, 70), (70, 70, 1), (1, 70, 70, 3), (70, 70, 3), (3, 70, 70), (1, 1, 70, 70)],
)
def test_igtl_like_shapes_become_frames(shape):
    a = np.full(shape, 100, np.uint8)
    image, _ = ImageNormalizer("test:")(a)
    assert image.shape == FRAME_SHAPE
    assert int(image[5, 5]) == 100


@pytest.mark.parametrize("bad", [np.zeros(5), np.zeros((0, 70)), np.array([["a"]], dtype=object)])
def test_non_images_are_refused(bad):
    with pytest.raises(SourceError):
        ImageNormalizer("test:")(bad)


@settings(max_examples=30, deadline=None)
@given(
    rows=st.integers(8, 200),
    cols=st.integers(8, 200),
    dtype=st.sampled_from([np.uint8, np.uint16, np.float32, np.float64, np.int16, np.bool_]),
)
def test_any_image_becomes_a_uint8_frame(rows, cols, dtype):
    a = (np.random.default_rng(rows * cols).random((rows, cols)) * 200).astype(dtype)
    image, _ = ImageNormalizer("prop:")(a)
    assert image.shape == FRAME_SHAPE and image.dtype == np.uint8


def test_natural_order_and_centroid():
    names = ["img10.png", "img2.png", "img1.png", "Img3.png"]
    assert sorted(names, key=natural_key) == ["img1.png", "img2.png", "Img3.png", "img10.png"]
    m = np.zeros(FRAME_SHAPE, np.uint8)
    assert mask_centroid_px(m) is None
    m[10, 20] = 1
    assert mask_centroid_px(m) == (20.0, 10.0)


# -- video and folders --------------------------------------------------------------------


def test_video_file_replays_resized_grey_at_its_fps(tmp_path):
    path = _write_video(tmp_path / "clip.avi", n=8, fps=25.0)
    with open_source(path) as src:
        assert isinstance(src, VideoSource)
        t0 = time.monotonic()
        got = list(src)
        elapsed = time.monotonic() - t0
    assert len(got) == 8
    assert elapsed >= 7 / 25 * 0.9
    for i, f in enumerate(got):
        assert f.image.shape == FRAME_SHAPE
        assert f.meta["original_shape"] == (90, 120)
        assert abs(int(f.image.mean()) - (20 + i * 25)) <= 3  # MJPG is lossy
        assert f.timestamp_s == pytest.approx(i / 25)


def test_video_seek_reads_the_right_frame(tmp_path):
    path = _write_video(tmp_path / "clip.avi", n=8)
    with open_source(path, fps=0) as src:
        src.seek(5)
        f = src.read(1.0)
        assert f.index == 5
        assert abs(int(f.image.mean()) - (20 + 5 * 25)) <= 3


def test_corrupt_video_is_a_source_error(tmp_path):
    path = tmp_path / "broken.mp4"
    path.write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"\x13" * 200)
    with pytest.raises(SourceError):
        open_source(path)


def test_folder_of_pngs_in_natural_order_with_masks(tmp_path):
    frames = _frames(3, shape=(35, 35))
    for i, name in enumerate(["f1", "f2", "f10"]):
        cv2.imwrite(str(tmp_path / f"{name}.png"), frames[i])
    mask = np.zeros((35, 35), np.uint8)
    mask[10:20, 10:20] = 255
    cv2.imwrite(str(tmp_path / "f2_mask.png"), mask)
    with open_source(tmp_path, fps=0) as src:
        assert isinstance(src, FolderSource)
        got = list(src)
    assert [f.meta["file"] for f in got] == ["f1.png", "f2.png", "f10.png"]
    assert got[0].truth is None and got[1].truth is not None
    assert set(np.unique(got[1].truth.mask)) == {0, 1}
    expected = cv2.resize(frames[0], (70, 70), interpolation=cv2.INTER_LINEAR)  # enlarged: interpolated, not blocky
    np.testing.assert_array_equal(got[0].image, expected)


def test_folder_nested_by_volunteer(tmp_path):
    for vol in ("v2", "v10"):
        (tmp_path / vol).mkdir()
        cv2.imwrite(str(tmp_path / vol / "a.png"), _frames(1)[0])
    with open_source(tmp_path, fps=0) as src:
        assert [f.meta["volunteer"] for f in src] == ["v2", "v10"]


def test_corrupt_image_in_folder_is_a_source_error(tmp_path):
    cv2.imwrite(str(tmp_path / "a1.png"), _frames(1)[0])
    (tmp_path / "a2.png").write_bytes(b"not a png")
    with open_source(tmp_path, fps=0) as src:
        assert src.read(1.0).index == 0
        with pytest.raises(SourceError, match="a2.png"):
            src.read(1.0)
        assert src.status().state is SourceState.ERROR


def test_multi_page_tiff_gives_every_page_with_its_mask_page(tmp_path):
    frames = _frames(4)
    masks = np.zeros_like(frames)
    for i in range(4):
        masks[i, 10 + 5 * i : 20 + 5 * i, 30:40] = 1
    assert cv2.imwritemulti(str(tmp_path / "stack.tif"), list(frames))
    assert cv2.imwritemulti(str(tmp_path / "stack_mask.tif"), list(masks * 255))
    cv2.imwrite(str(tmp_path / "z_single.tif"), frames[0])
    with open_source(tmp_path / "stack.tif", fps=0) as src:
        got = list(src)
    assert [f.meta["page"] for f in got] == [0, 1, 2, 3]
    for i, frame in enumerate(got):
        np.testing.assert_array_equal(frame.image, frames[i])
        np.testing.assert_array_equal(frame.truth.mask, masks[i])
    with open_source(tmp_path, fps=0) as src:  # a folder: the stack's pages, then the single file
        assert [(f.meta["file"], f.meta.get("page")) for f in src] == [("stack.tif", p) for p in range(4)] + [
            ("z_single.tif", None)
        ]


def test_long_tiff_stack_is_read_in_chunks_in_order_and_after_seeks(tmp_path, monkeypatch):
    import app.imaging.sources as sources

    monkeypatch.setattr(sources, "STACK_CHUNK_BYTES", 7 * FRAME_SHAPE[0] * FRAME_SHAPE[1])  # 7 pages a chunk
    frames = _frames(40)
    assert cv2.imwritemulti(str(tmp_path / "long.tif"), list(frames))
    with open_source(tmp_path / "long.tif", fps=0) as src:
        got = [f.image for f in src]
        assert len(got) == 40 and all((g == f).all() for g, f in zip(got, frames, strict=True))
        for index in (3, 38, 0, 21):  # backwards and forwards across chunks
            src.seek(index)
            np.testing.assert_array_equal(src.read(1.0).image, frames[index])
    # a folder of stacks holds the chunks of one stack (and its mask stack) at a time
    assert cv2.imwritemulti(str(tmp_path / "long2.tif"), list(frames[::-1]))
    assert cv2.imwritemulti(str(tmp_path / "long2_mask.tif"), [(f > 128).astype(np.uint8) for f in frames[::-1]])
    with open_source(tmp_path, fps=0) as src:
        got = list(src)
        assert len(src._reader._chunks) <= 2
    last = {(f.meta["file"], f.meta["page"]): f for f in got}[("long2.tif", 39)]
    assert len(got) == 80 and (last.image == frames[0]).all() and last.truth is not None


def test_tiff_stack_whose_mask_has_other_page_count_is_a_source_error(tmp_path):
    frames = _frames(3)
    assert cv2.imwritemulti(str(tmp_path / "s.tif"), list(frames))
    assert cv2.imwritemulti(str(tmp_path / "s_mask.tif"), [np.zeros(FRAME_SHAPE, np.uint8)] * 2)
    with open_source(tmp_path / "s.tif", fps=0) as src, pytest.raises(SourceError, match="2 page"):
        src.read(1.0)


def test_empty_folder_is_a_source_error(tmp_path):
    with pytest.raises(SourceError, match="no image files"):
        open_source(tmp_path)


# -- replay controls ----------------------------------------------------------------------


def test_pause_step_seek_resume(npz_path):
    path, frames, _ = npz_path
    src = NpzSource(path, fps=1000.0, paused=True)
    src.open()
    try:
        assert src.status().state is SourceState.PAUSED
        t0 = time.monotonic()
        with pytest.raises(SourceTimeoutError, match="paused"):
            src.read(0.05)
        assert time.monotonic() - t0 < 0.5
        src.step()
        assert src.read(0.1).index == 0
        with pytest.raises(SourceTimeoutError):
            src.read(0.02)
        src.step(2)
        assert [src.read(0.1).index, src.read(0.1).index] == [1, 2]
        src.seek(7)
        src.step()
        f = src.read(0.1)
        assert f.index == 7
        np.testing.assert_array_equal(f.image, frames[7])
        src.resume()
        assert src.status().state is SourceState.STREAMING
        assert [f.index for f in src] == [8, 9, 10, 11]
        assert src.status().state is SourceState.ENDED
        src.seek(0)  # seeking after the end replays, with the file's own timestamps
        again = src.read(0.5)
        assert again.index == 0 and again.timestamp_s == pytest.approx(0.0)
        with pytest.raises(SourceError, match="past the last"):
            src.seek(12)
        with pytest.raises(SourceError):
            src.step(0)
    finally:
        src.close()
    with pytest.raises(SourceError, match="closed"):
        src.read(0.1)


def test_loop_keeps_timestamps_increasing(npz_path):
    path, _, _ = npz_path
    with open_source(path, fps=0, loop=True) as src:
        got = [src.read(0.5) for _ in range(30)]
    assert [f.index for f in got[:14]] == [*range(12), 0, 1]
    assert got[12].meta["loop"] == 1
    ts = [f.timestamp_s for f in got]
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False))


def test_read_never_blocks_beyond_its_timeout(tmp_path):
    path = tmp_path / "slow.npz"
    np.savez(path, frames=_frames(3), fps=np.array(0.5))  # one frame every 2 s
    with open_source(path) as src:
        src.read(0.5)
        t0 = time.monotonic()
        with pytest.raises(SourceTimeoutError, match="due in"):
            src.read(0.1)
        assert time.monotonic() - t0 < 0.6


def test_listeners_see_state_changes(npz_path):
    path, _, _ = npz_path
    src = make_source(path, fps=0)
    seen = []
    unsubscribe = src.subscribe(lambda s: seen.append(s.state))
    src.open()
    src.pause()
    src.resume()
    unsubscribe()
    src.close()
    assert SourceState.STREAMING in seen and SourceState.PAUSED in seen
    assert SourceState.CLOSED not in seen


# -- factory ------------------------------------------------------------------------------


@pytest.mark.parametrize("uri", ["foo://bar", "rtsp://cam/1", "nosuchscheme:3"])
def test_unknown_scheme_lists_what_is_supported(uri):
    with pytest.raises(SourceError, match="supported sources"):
        make_source(uri)


def test_missing_file_and_unknown_extension(tmp_path):
    with pytest.raises(SourceError, match="no such file"):
        open_source(tmp_path / "nope.npz")
    odd = tmp_path / "notes.txt"
    odd.write_text("hi")
    with pytest.raises(SourceError, match="unknown file type"):
        open_source(odd)


def test_bad_query_options(npz_path):
    path, _, _ = npz_path
    with pytest.raises(SourceError, match="fps"):
        make_source(f"{path}?fps=fast")
    with pytest.raises(SourceError, match="unknown option"):
        make_source(f"{path}?colour=1")
    with pytest.raises(SourceError, match="fps"):
        make_source(path, fps=-1)


# -- camera -------------------------------------------------------------------------------


def test_absent_camera_is_a_clear_error_not_a_hang():
    t0 = time.monotonic()
    with pytest.raises(SourceError, match="camera"):
        open_source("camera:57", open_timeout_s=3.0)
    assert time.monotonic() - t0 < 4.0


def test_camera_that_never_opens_times_out():
    class Hanging:
        def __init__(self):
            time.sleep(5)

    src = CameraSource(0, open_timeout_s=0.2, capture_factory=Hanging)
    t0 = time.monotonic()
    with pytest.raises(SourceError, match="did not open"):
        src.open()
    assert time.monotonic() - t0 < 1.0
    assert src.status().state is SourceState.ERROR


def test_camera_grabber_delivers_and_recovers(tmp_path):
    video = _write_video(tmp_path / "cam.avi", n=5)
    src = CameraSource(0, capture_factory=lambda: cv2.VideoCapture(str(video)), max_backoff_s=0.2)
    with src:
        first = src.read(2.0)
        assert first.image.shape == FRAME_SHAPE
        # the "camera" runs out after 5 frames: the grabber reopens it and frames keep coming
        indices = [src.read(3.0).index for _ in range(8)]
    assert indices == sorted(indices) and indices[-1] >= 6
    assert src.status().state is SourceState.CLOSED


def test_sim_uris_go_to_the_simulator_source():
    sim_source = pytest.importorskip("app.imaging.sim_source")
    src = make_source("sim:?seed=4")
    assert isinstance(src, sim_source.SimSource)
    with pytest.raises(SourceError):
        make_source("sim:?no_such_option=1")


def test_open_after_a_failed_open_tries_again(tmp_path):
    path = tmp_path / "later.npz"
    src = NpzSource(path)
    with pytest.raises(SourceError):
        src.open()
    assert src.status().state is SourceState.ERROR
    np.savez(path, frames=_frames(2))
    src.open()
    try:
        assert src.status().state is SourceState.STREAMING
    finally:
        src.close()


@pytest.mark.parametrize("compressed", [False, True])
def test_npz_stored_members_are_memory_mapped(tmp_path, compressed):
    from app.imaging.sources import load_npz

    frames = _frames(9)
    fortran = np.asfortranarray(np.ones((9, 70, 70), np.uint8))
    path = tmp_path / "big.npz"
    (np.savez_compressed if compressed else np.savez)(path, frames=frames, masks=fortran, fps=np.array(25.0))
    data = load_npz(path, mmap=("frames", "masks"))
    assert isinstance(data["frames"], np.memmap) is (not compressed)
    np.testing.assert_array_equal(data["frames"], frames)
    np.testing.assert_array_equal(data["masks"], fortran)
    assert float(data["fps"]) == 25.0
    with open_source(path, fps=0) as src:
        got = list(src)
    assert len(got) == 9
    np.testing.assert_array_equal(got[4].image, frames[4])


def test_npz_with_python_objects_is_refused(tmp_path):
    path = tmp_path / "pickle.npz"
    np.savez(path, frames=np.array([{"a": 1}], dtype=object))
    with pytest.raises(SourceError):
        open_source(path)


def test_close_from_another_thread_wakes_a_waiting_reader(tmp_path):
    import threading

    path = tmp_path / "slow2.npz"
    np.savez(path, frames=_frames(3), fps=np.array(0.2))
    src = open_source(path)
    src.read(0.5)
    errors = []

    def reader():
        try:
            src.read(5.0)
        except SourceError as exc:
            errors.append(exc)

    t = threading.Thread(target=reader)
    t.start()
    time.sleep(0.1)
    t0 = time.monotonic()
    src.close()
    t.join(2.0)
    assert not t.is_alive() and time.monotonic() - t0 < 1.0
    assert errors and "closed" in str(errors[0])


def test_masks_of_other_tools_are_found_and_binarised_as_drawn(tmp_path):
    from app.imaging.sources import binarize_mask

    hard = np.zeros((3, 70, 70), np.uint8)
    hard[:, 20:40, 25:45] = 1
    soft = np.stack([cv2.GaussianBlur(h.astype(np.float32), (5, 5), 2.0) for h in hard])  # in [0, 1]
    np.savez(tmp_path / "xy.npz", x=_frames(3), y=soft)  # an ML pair: probabilities, not labels
    with open_source(tmp_path / "xy.npz", fps=0) as src:
        got = [f.truth.mask for f in src]
    np.testing.assert_array_equal(got[1], (soft[1] >= 0.5).astype(np.uint8))
    assert abs(int(got[1].sum()) - int(hard[1].sum())) < 0.1 * hard[1].sum()  # not bloated by the soft rim
    jpeg_like = (soft * 255).round().astype(np.uint8)  # a 0..255 drawing with anti-aliased edges
    np.savez(tmp_path / "gt.npz", images=_frames(3), gt=jpeg_like, labels_table=np.arange(3))
    with open_source(tmp_path / "gt.npz", fps=0) as src:
        got = [f.truth.mask for f in src]
    np.testing.assert_array_equal(got[2], (jpeg_like[2] >= 128).astype(np.uint8))
    np.savez(tmp_path / "none.npz", frames=_frames(3), y=np.arange(3))  # a per-frame vector is not a mask
    with open_source(tmp_path / "none.npz", fps=0) as src:
        assert all(f.truth is None for f in src)
    labels = np.array([[0, 1, 2], [0, 0, 3]], np.uint8)  # a label map: every class is vein
    np.testing.assert_array_equal(binarize_mask(labels), [[0, 1, 1], [0, 0, 1]])
    np.testing.assert_array_equal(binarize_mask(np.array([[0, 255], [255, 0]], np.uint8)), [[0, 1], [1, 0]])
    np.testing.assert_array_equal(binarize_mask(np.array([[0.0, 255.0], [np.nan, 3.0]])), [[0, 1], [0, 1]])
    np.testing.assert_array_equal(binarize_mask(np.array([[0.2, 0.7], [np.nan, 0.5]])), [[0, 1], [0, 1]])
    np.testing.assert_array_equal(binarize_mask(np.array([[True, False]])), [[1, 0]])


def test_folder_masks_under_other_tools_names(tmp_path):
    frames = _frames(4, seed=3)
    names = ["a", "b", "c", "d_gt"]  # d_gt has no frame "d": a frame, not a mask
    for name, frame in zip(names, frames, strict=True):
        cv2.imwrite(str(tmp_path / f"{name}.png"), frame)
    for k, (name, end) in enumerate([("a", "_label"), ("b", "_gt"), ("c", "_seg")]):
        mask = np.zeros(FRAME_SHAPE, np.uint8)
        mask[10 + 5 * k : 20 + 5 * k, 30:40] = 255
        cv2.imwrite(str(tmp_path / f"{name}{end}.png"), mask)
    with open_source(tmp_path, fps=0) as src:
        got = list(src)
    assert [f.meta["file"] for f in got] == ["a.png", "b.png", "c.png", "d_gt.png"]
    for k in range(3):
        assert np.flatnonzero(got[k].truth.mask.any(axis=1)).min() == 10 + 5 * k
    assert got[3].truth is None
    other = tmp_path / "other"  # a mask folder whose files carry the _mask ending
    (other / "images").mkdir(parents=True)
    (other / "labels").mkdir()
    cv2.imwrite(str(other / "images" / "001.png"), frames[0])
    cv2.imwrite(str(other / "labels" / "001_mask.png"), np.full(FRAME_SHAPE, 255, np.uint8))
    with open_source(other, fps=0) as src:
        (only,) = list(src)
    assert only.truth.mask.all()


@pytest.mark.parametrize("name", ["vessel", "vein", "truth", "gt_masks", "targets"])
def test_masks_under_a_simulators_names_are_found_and_not_taken_for_frames(tmp_path, name):
    masks = np.zeros((3, 70, 70), np.uint8)
    masks[:, 20:30, 30:45] = 1
    np.savez(tmp_path / "a.npz", bscan_stack=_frames(3), **{name: masks})  # frames under no known name
    with open_source(tmp_path / "a.npz", fps=0) as src:
        got = list(src)
    assert len(got) == 3 and all(f.truth is not None for f in got)
    np.testing.assert_array_equal(got[0].truth.mask, masks[0])


@pytest.mark.parametrize("end", ["_truth", "_vein", "_vessel"])
def test_folder_masks_named_for_the_vein_count_beside_their_frame(tmp_path, end):
    frames = _frames(2, seed=4)
    cv2.imwrite(str(tmp_path / "f0.png"), frames[0])
    cv2.imwrite(str(tmp_path / f"f1{end}.png"), frames[1])  # no frame "f1": a frame of its own
    mask = np.zeros(FRAME_SHAPE, np.uint8)
    mask[30:40, 20:50] = 255
    cv2.imwrite(str(tmp_path / f"f0{end}.png"), mask)
    with open_source(tmp_path, fps=0) as src:
        got = list(src)
    assert [f.meta["file"] for f in got] == ["f0.png", f"f1{end}.png"]
    np.testing.assert_array_equal(got[0].truth.mask, (mask > 0).astype(np.uint8))
    assert got[1].truth is None
