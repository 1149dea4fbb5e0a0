"""Inference engine: preprocessing, mapping back, bad frames, weights refusal, fast back-ends."""

import logging

import numpy as np
import pytest
import torch

from app.errors import SegmentationError, WeightsError
from app.segmentation import runtime
from app.segmentation.cpu import native_bf16
from app.segmentation.inference import (
    SegmentationResult,
    Segmenter,
    _map_centroid,
    simulated_calibration_frames,
    to_grey,
)
from app.segmentation.model import build_model
from app.segmentation.postprocess import Verdict
from app.segmentation.weights import save_weights


def _model(seed: int):
    torch.manual_seed(seed)
    m = build_model()
    with torch.no_grad():  # non-trivial BN statistics and affine terms, so folding them is exercised
        for mod in m.modules():
            if isinstance(mod, torch.nn.BatchNorm2d):
                mod.running_mean.uniform_(-0.2, 0.2)
                mod.running_var.uniform_(0.5, 2.0)
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.uniform_(-0.1, 0.1)
    return m.eval()


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    return save_weights(tmp_path_factory.mktemp("w") / "w.safetensors", _model(3))


@pytest.fixture(scope="module")
def pair_weights(tmp_path_factory):
    path = tmp_path_factory.mktemp("w") / "mt.safetensors"
    return save_weights(path, {"teacher": _model(4), "student": _model(5)}, primary="teacher")


@pytest.fixture(scope="module")
def frames():
    return simulated_calibration_frames(4, seed=11)


def dark_disk_frame(shape, center_xy, radius):
    yy, xx = np.mgrid[: shape[0], : shape[1]]
    img = np.full(shape, 200, np.uint8)
    img[(xx - center_xy[0]) ** 2 + (yy - center_xy[1]) ** 2 <= radius**2] = 10
    return img


def oracle(batch):
    """Probability = darkness: lets the tests check everything around the network exactly."""
    return (1.0 - batch[:, 0]).astype(np.float32)


@pytest.fixture(scope="module")
def fp32_segmenter(weights):
    return Segmenter(weights, backend="torch-fp32")


@pytest.fixture(scope="module")
def oracle_segmenter(weights):
    seg = Segmenter(weights, backend="torch-fp32")
    seg._runner = oracle
    return seg


@pytest.mark.parametrize("shape", [(70, 70), (64, 64), (140, 210), (35, 50)])
def test_mask_and_centroid_come_back_at_input_size(oracle_segmenter, shape):
    h, w = shape
    center = (0.55 * w, 0.4 * h)
    radius = 0.15 * min(h, w)
    res = oracle_segmenter.segment(dark_disk_frame(shape, center, radius))
    assert res.mask.shape == shape and res.probability.shape == shape and res.mask.dtype == np.uint8
    assert res.accepted, res
    # Resampling to 64x64 and back costs at most about one input pixel per 64/side.
    tol = 0.6 + 0.5 * max(h, w) / 64
    assert res.centroid_px == pytest.approx(center, abs=tol)
    rows, cols = np.nonzero(res.mask)
    assert (cols.mean(), rows.mean()) == pytest.approx(center, abs=tol + 0.5)
    assert bool(res.notes) == (shape not in ((70, 70), (64, 64)))


def test_small_frames_are_delineated_at_their_own_size(oracle_segmenter):
    from app.segmentation.postprocess import postprocess

    # A disk off the 64 x 64 grid: the mask must be the chain on the frame-size probabilities.
    img = dark_disk_frame((70, 70), (31.4, 22.7), 5.3)
    res = oracle_segmenter.segment(img)
    again = postprocess(res.probability, oracle_segmenter.config)
    assert np.array_equal(res.mask, again.mask)
    assert res.centroid_px == pytest.approx(again.centroid_px)
    assert abs(res.centroid_px[0] - 31.4) < 0.3 and abs(res.centroid_px[1] - 22.7) < 0.3


@pytest.mark.parametrize("shape", [(512, 384), (256, 256)])
def test_large_frames_keep_a_fine_boundary(oracle_segmenter, shape):
    from app.segmentation.metrics import dice

    # Chosen at 64 x 64, drawn along the upsampled probabilities: no 8-px staircase.
    center = (0.39 * shape[1], 0.59 * shape[0])
    img = dark_disk_frame(shape, center, 0.035 * max(shape))
    res = oracle_segmenter.segment(img)
    assert dice(res.mask, (img < 100).astype(np.uint8)) > 0.93
    assert res.centroid_px == pytest.approx(center, abs=0.5)


def test_centroid_mapping_is_through_pixel_centres():
    assert _map_centroid((31.5, 31.5), (70, 70)) == pytest.approx((34.5, 34.5))  # image centre to image centre
    assert _map_centroid((0.0, 0.0), (128, 128)) == pytest.approx((0.5, 0.5))


def test_colour_frames_converted_like_grey(oracle_segmenter, caplog):
    grey = dark_disk_frame((70, 70), (30, 40), 8)
    with caplog.at_level(logging.WARNING):
        rgb = oracle_segmenter.segment(np.dstack([grey] * 3))
        rgba = oracle_segmenter.segment(np.dstack([grey] * 3 + [np.full_like(grey, 255)]))
    ref = oracle_segmenter.segment(grey)
    assert np.array_equal(rgb.mask, ref.mask) and np.array_equal(rgba.mask, ref.mask)
    assert rgb.centroid_px == pytest.approx(ref.centroid_px)
    assert any("grey" in n for n in rgb.notes)
    assert sum("converted to grey" in r.message for r in caplog.records) == 1  # noted once


def test_batch_axis_and_channel_first_frames_read_as_one_frame(oracle_segmenter):
    grey = dark_disk_frame((70, 80), (30, 40), 8)
    ref = oracle_segmenter.segment(grey)
    for image in (grey[None], np.stack([grey] * 3), np.stack([grey] * 3)[None]):
        res = oracle_segmenter.segment(image)
        assert res.mask.shape == (70, 80) and np.array_equal(res.mask, ref.mask), image.shape


@pytest.mark.parametrize(
    "image",
    [
        np.full((70, 70), np.nan, np.float32),
        np.where(np.eye(70) > 0, np.nan, 100.0),
        np.zeros((70, 70), np.uint8),
        np.full((70, 70), 255, np.uint8),
        np.zeros((0, 0), np.uint8),
        np.full((70, 70, 3), 7, np.uint8),
    ],
    ids=["nan", "some-nan", "black", "white", "empty", "constant-colour"],
)
def test_doubtful_frames_give_no_vein_zero_confidence(fp32_segmenter, image):
    res = fp32_segmenter.segment(image)
    assert isinstance(res, SegmentationResult)
    assert res.verdict is Verdict.INVALID_INPUT and res.reason == "invalid_input"
    assert res.confidence == 0.0 and not res.accepted and res.centroid_px is None
    assert res.mask.shape == image.shape[:2] and res.mask.sum() == 0


@pytest.mark.parametrize("bad", [np.zeros(70), np.zeros((2, 70, 70, 1)), np.zeros((70, 70, 2)), np.array([["a"]])])
def test_non_images_raise_segmentation_error(bad):
    with pytest.raises(SegmentationError, match="frame must be"):
        to_grey(bad)


def test_stream_listeners_and_snapshot(oracle_segmenter, tmp_path):
    from app.imaging.sources import open_source

    imgs = np.stack([dark_disk_frame((70, 70), (20 + 3 * i, 30), 7) for i in range(5)])
    np.savez(tmp_path / "f.npz", frames=imgs)
    seen = []
    before = oracle_segmenter.snapshot()
    unsubscribe = oracle_segmenter.subscribe(seen.append)
    with open_source(tmp_path / "f.npz", fps=0) as src:
        out = list(oracle_segmenter.segment_stream(src, max_frames=4))
    unsubscribe()
    assert [f.index for f, _ in out] == [0, 1, 2, 3]
    assert [r for _, r in out] == seen
    xs = [r.centroid_px[0] for _, r in out]
    assert np.all(np.diff(xs) > 2)  # follows the vein moving right
    snap = oracle_segmenter.snapshot()
    assert snap.frames - before.frames == 4 and snap.accepted - before.accepted == 4
    assert snap.last is seen[-1] and snap.backend == "torch-fp32"
    oracle_segmenter.segment(imgs[0])
    assert len(seen) == 4  # unsubscribed


def test_stream_native_segments_frames_at_the_size_they_were_read(oracle_segmenter, tmp_path):
    from app.imaging.sources import open_source

    # A thin dark slit two rows of 140 tall: one row at 70 x 70, where its boundary is coarse.
    imgs = np.full((2, 140, 140), 200, np.uint8)
    imgs[:, 60:62, 40:100] = 10
    imgs[1, 20:40, 20:40] = 10  # and a disk-like square
    np.savez(tmp_path / "big.npz", frames=imgs)
    with open_source(tmp_path / "big.npz", fps=0) as src:
        frames = list(src)
    assert frames[0].image.shape == (70, 70) and frames[0].meta["native_image"].shape == (140, 140)
    np.testing.assert_array_equal(frames[0].meta["native_image"], imgs[0])

    class Replay:
        def __init__(self):
            self.queue = list(frames)

        def read(self, timeout_s):
            return self.queue.pop(0) if self.queue else None

    views = [r for _, r in oracle_segmenter.segment_stream(Replay())]
    native = [r for _, r in oracle_segmenter.segment_stream(Replay(), native=True)]
    assert all(r.mask.shape == (70, 70) for r in views)  # what a view overlays on frame.image
    assert all(r.mask.shape == (140, 140) for r in native)
    for view, full in zip(views, native, strict=True):
        assert (view.centroid_px is None) == (full.centroid_px is None)
    # The native square is delineated on its own grid: exact to a pixel at 140 x 140.
    ys, xs = np.nonzero(native[1].mask)
    assert (ys.min(), ys.max(), xs.min(), xs.max()) == pytest.approx((20, 39, 20, 39), abs=1)


def test_tampered_and_wrong_weights_refused(weights, tmp_path):
    data = bytearray(weights.read_bytes())
    data[-100] ^= 0xFF
    (tmp_path / "tampered.safetensors").write_bytes(bytes(data))
    with pytest.raises(WeightsError, match="tampered"):
        Segmenter(tmp_path / "tampered.safetensors", backend="torch-fp32")
    from safetensors.torch import save_file

    save_file({"model/conv.weight": torch.zeros(3, 3)}, str(tmp_path / "other.safetensors"), metadata={"format": "x"})
    with pytest.raises(WeightsError, match="not a VeniBot weights file"):
        Segmenter(tmp_path / "other.safetensors", backend="torch-fp32")
    torch.save(_model(0).state_dict(), tmp_path / "pickle.pt")
    with pytest.raises(WeightsError, match="safetensors"):
        Segmenter(tmp_path / "pickle.pt", backend="torch-fp32")


def test_missing_default_weights_error_is_clear(monkeypatch, tmp_path):
    from app.segmentation import weights as w

    monkeypatch.setattr(w, "DEFAULT_WEIGHTS", tmp_path / "none.safetensors")
    with pytest.raises(WeightsError, match="not found"):
        Segmenter(backend="torch-fp32")


def test_unknown_backend_refused(weights):
    with pytest.raises(SegmentationError, match="unknown segmentation back-end"):
        Segmenter(weights, backend="tpu")


@pytest.mark.parametrize("transposed_deconv", [False, True])
def test_folded_graph_is_exact(transposed_deconv):
    m = _model(7)
    x = torch.rand(1, 1, 64, 64)
    with torch.inference_mode():
        ref = torch.softmax(m(x), 1)[:, 1:2]
        got = runtime.inference_graph(m, transposed_deconv)(x)
    diff = float((got - ref).abs().max())
    assert diff < 1e-5, f"folded graph max |Δp| {diff:.3g}"


@pytest.mark.slow
@pytest.mark.parametrize(
    ("backend", "mean_tol", "max_tol", "cached"),
    [
        ("onnx-fp32", 1e-5, 1e-3, "onnx-fp32"),
        ("onnx-int8", 0.02, 0.5, "onnx-int8"),
        ("openvino-int8", 0.02, 0.5, "onnx-int8-tdeconv"),
    ],
)
def test_fast_backend_agrees_with_eager_fp32(weights, frames, tmp_path, backend, mean_tol, max_tol, cached):
    fast = Segmenter(weights, backend=backend, calibration_frames=frames, cache_dir=tmp_path)
    ref = Segmenter(weights, backend="torch-fp32")
    assert fast.backend.value == backend
    test = simulated_calibration_frames(3, seed=12)
    ra, rb = [fast.segment(f) for f in test], [ref.segment(f) for f in test]
    diff = np.abs(np.stack([r.probability for r in ra]) - np.stack([r.probability for r in rb]))
    assert diff.mean() < mean_tol and diff.max() < max_tol, (
        f"{backend}: mean |Δp| {diff.mean():.4g}, max {diff.max():.4g}"
    )
    dconf = max(abs(x.confidence - y.confidence) for x, y in zip(ra, rb, strict=True))
    assert dconf < 0.05, f"{backend}: confidence differs from eager fp32 by up to {dconf:.4f}"
    # The quantised model went to the on-disk cache.
    assert any(tmp_path.glob(f"segmentation-{cached}-*.onnx"))


def test_a_cache_miss_is_built_in_a_child_process(tmp_path, monkeypatch):
    # The export's memory belongs to a child: the parent's own builder must not run, and
    # the child's file is byte for byte what this process would have built.
    m = _model(6)
    expected = runtime._build_onnx_bytes(m, False, None, False)
    calls = []
    monkeypatch.setattr(runtime, "_build_onnx_bytes", lambda *a: calls.append(a) or b"")
    data = runtime.build_onnx_model(m, quantize=False, cache_dir=tmp_path)
    assert calls == [] and data == expected
    assert [p.read_bytes() for p in tmp_path.glob("segmentation-onnx-fp32-*.onnx")] == [expected]


def test_a_child_build_that_cannot_start_falls_back_to_this_process(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(runtime.sys, "executable", str(tmp_path / "no-such-python"))
    with caplog.at_level(logging.WARNING, logger="app.segmentation.runtime"):
        data = runtime.build_onnx_model(_model(6), quantize=False, cache_dir=tmp_path)
    assert data == runtime._build_onnx_bytes(_model(6), False, None, False)
    assert "child process failed" in caplog.text


def test_teacher_student_uncertainty(pair_weights, fp32_segmenter, frames):
    seg = Segmenter(pair_weights, backend="torch-fp32", uncertainty=True)
    assert seg.role == "teacher" and seg.partner_role == "student"
    res = seg.segment(frames[0])
    assert res.uncertainty is not None and res.uncertainty.shape == (70, 70)
    assert float(res.uncertainty.max()) > 0.0  # two different random models disagree
    assert fp32_segmenter.segment(frames[0]).uncertainty is None  # single-model file


_TORCH_FALLBACK = "torch-bf16" if native_bf16() else "torch-fp32"


@pytest.mark.parametrize(
    ("missing", "broken", "expected"),
    [
        ("openvino", ("openvino_runner",), "onnx-int8"),
        # The OpenVINO path quantises with ONNX Runtime's tools: it goes too.
        ("onnxruntime", ("openvino_runner", "onnx_runner"), _TORCH_FALLBACK),
    ],
)
def test_auto_falls_back_when_a_runtime_is_missing(monkeypatch, missing, broken, expected):
    m = _model(8)
    probe = np.random.default_rng(0).random((2, 1, 64, 64), dtype=np.float32)

    def unavailable(*args, **kwargs):
        raise ImportError(f"No module named {missing!r}")

    for name in broken:
        monkeypatch.setattr(runtime, name, unavailable)
    runner, used = runtime.make_runner(m, "auto", calibration=probe)
    assert used.value == expected
    assert runner(probe).shape == (2, 64, 64)
    named = "openvino-int8" if missing == "openvino" else "onnx-int8"
    with pytest.raises(SegmentationError, match=f"{named} cannot run here"):
        runtime.make_runner(m, named, calibration=probe)


@pytest.mark.parametrize("native", [True, False])
def test_auto_takes_torch_bf16_only_where_bf16_is_native(monkeypatch, native):
    m = _model(8)
    probe = np.random.default_rng(0).random((2, 1, 64, 64), dtype=np.float32)

    def unavailable(*args, **kwargs):
        raise ImportError("No module named 'onnxruntime'")

    for name in ("openvino_runner", "onnx_runner"):
        monkeypatch.setattr(runtime, name, unavailable)
    monkeypatch.setattr(runtime, "native_bf16", lambda: native)
    _, used = runtime.make_runner(m, "auto", calibration=probe)
    assert used.value == ("torch-bf16" if native else "torch-fp32")
    _, named = runtime.make_runner(m, "torch-bf16", probe=probe)  # asked for by name: it runs, emulated or not
    assert named.value == "torch-bf16"


def test_probe_rejects_a_backend_that_disagrees(monkeypatch):
    m = _model(9)
    probe = np.random.default_rng(1).random((2, 1, 64, 64), dtype=np.float32)
    monkeypatch.setattr(
        runtime,
        "bf16_runner",
        lambda model: lambda batch: np.zeros(batch.shape[:1] + batch.shape[2:], np.float32) + 0.5,
    )
    with pytest.raises(SegmentationError, match="disagrees with eager fp32"):
        runtime.make_runner(m, "torch-bf16", probe=probe)


class _FakeRunner:
    """A one-frame runner that takes ``delay_s`` and returns a constant map."""

    def __init__(self, delay_s, value):
        self.delay_s, self.value, self.calls = delay_s, value, 0

    def __call__(self, frame):
        import time

        self.calls += 1
        time.sleep(self.delay_s)
        return np.full(frame.shape[2:], self.value, np.float32)


def test_adaptive_threads_moves_to_the_faster_session():
    slow, fast = _FakeRunner(0.004, 0.25), _FakeRunner(0.0005, 0.75)
    runner = runtime.AdaptiveThreads({2: slow, 1: fast}, explore_every=6, window=4)
    assert runner.threads == 2
    out = runner(np.zeros((24, 1, 8, 8), np.float32))
    assert out.shape == (24, 8, 8)
    assert runner.threads == 1  # explored the one-thread session and kept it
    assert fast.calls > slow.calls
    assert set(np.unique(out)) <= {0.25, 0.75}


class _ColdStartRunners:
    """Runners sharing a clock: a call slower by ``cold_s`` whenever the previous call went elsewhere.

    ``busy_calls`` first calls of runner 2 are slowed by ``busy_s`` (a burst of load from
    another process), which drives the choice to one thread.
    """

    def __init__(self, warm_s, cold_s, busy_calls=0, busy_s=0.0):
        self.warm_s, self.cold_s, self.busy_calls, self.busy_s = warm_s, cold_s, busy_calls, busy_s
        self.last, self.calls = None, {1: 0, 2: 0}

    def runner(self, key):
        import time

        def run(frame):
            self.calls[key] += 1
            delay = self.warm_s[key] + (self.cold_s if self.last not in (None, key) else 0.0)
            if key == 2 and self.calls[2] <= self.busy_calls:
                delay += self.busy_s
            self.last = key
            time.sleep(delay)
            return np.full(frame.shape[2:], float(key), np.float32)

        return run


def test_adaptive_threads_times_a_probe_warm_and_wins_back_the_faster_session():
    # Two threads 2 ms warm, one thread 6 ms; the first call after a switch costs 8 ms more.
    # A burst of load makes two threads slow at first, so the runner moves to one thread;
    # timed cold, two threads would look slower (10 ms) for ever after.
    clock = _ColdStartRunners({2: 0.002, 1: 0.006}, cold_s=0.008, busy_calls=6, busy_s=0.03)
    runner = runtime.AdaptiveThreads({2: clock.runner(2), 1: clock.runner(1)}, explore_every=5, window=3)
    seen = []
    for _ in range(60):
        runner(np.zeros((1, 1, 4, 4), np.float32))
        seen.append(runner.threads)
    assert 1 in seen[:20]  # the burst moved it to one thread
    assert seen[-1] == 2  # warm probes of two threads won it back
    assert clock.calls[2] > clock.calls[1]


def test_adaptive_threads_refuses_a_probe_interval_too_short_for_a_warm_up():
    with pytest.raises(SegmentationError, match="explore_every"):
        runtime.AdaptiveThreads({1: _FakeRunner(0, 0.0), 2: _FakeRunner(0, 0.0)}, explore_every=2)


def test_int8_throughput_probe_measures_a_quantised_conv(monkeypatch):
    pytest.importorskip("openvino")
    compiled = []
    real = runtime.quantize_qdq

    def spy(fp32, out, calibration, input_name, exclude=None):
        real(fp32, out, calibration, input_name, exclude)
        import onnx

        compiled.append(sorted({n.op_type for n in onnx.load(str(out)).graph.node}))

    monkeypatch.setattr(runtime, "quantize_qdq", spy)
    rate = runtime.int8_conv_throughput_gmac_s(channels=16, side_px=8, threads=1, repeats=3)
    assert np.isfinite(rate) and rate > 0
    assert compiled and {"QuantizeLinear", "DequantizeLinear", "Conv"} <= set(compiled[0])


def test_air_under_part_of_the_probe_is_not_accepted(oracle_segmenter):
    from app.segmentation.postprocess import contact_fraction

    img = dark_disk_frame((70, 70), (25, 30), 7)
    assert contact_fraction(img) == 1.0
    img[:, 49:] = 3  # the right 30 % images air
    assert contact_fraction(img) == pytest.approx(49 / 70)
    res = oracle_segmenter.segment(img)
    assert res.verdict is Verdict.POOR_CONTACT and not res.accepted
    assert res.centroid_px is not None  # the mask is still shown, the robot just may not act on it


@pytest.mark.slow
def test_shipped_weights_load_by_default_and_fast_path_matches_eager(tmp_path):
    from app.segmentation.weights import DEFAULT_WEIGHTS

    if not DEFAULT_WEIGHTS.is_file():
        pytest.skip(f"no shipped weights at {DEFAULT_WEIGHTS}")
    calib = simulated_calibration_frames(24, seed=30)  # fewer than the default 96, to keep the test short
    fast = Segmenter(cache_dir=tmp_path, calibration_frames=calib)  # shipped weights, backend auto
    threads = torch.get_num_threads()
    ref = Segmenter(backend="torch-fp32", threads=1)  # eager with 2 threads stalls on a loaded machine
    assert fast.weights_path == str(DEFAULT_WEIGHTS) and fast.backend is not runtime.Backend.TORCH_FP32
    frames = simulated_calibration_frames(6, seed=31)
    try:
        ra, rb = [fast.segment(f) for f in frames], [ref.segment(f) for f in frames]
    finally:
        torch.set_num_threads(threads)
    diff = np.abs(np.stack([r.probability for r in ra]) - np.stack([r.probability for r in rb]))
    assert diff.mean() < 0.01, (
        f"mean |Δp| {diff.mean():.4g} (max {diff.max():.4g}) between {fast.backend.value} and eager fp32"
    )
    assert any(x.accepted for x in ra), "no accepted frame: the comparison below would be empty"
    for x, y in zip(ra, rb, strict=True):
        # What the robot may act on must agree; a rejected speck of a few pixels may differ.
        assert x.accepted == y.accepted, f"{fast.backend.value} {x.verdict} vs eager {y.verdict}"
        if x.accepted:
            # One boundary pixel flipping on a small vein moves the centroid ~0.5 px.
            shift = float(np.hypot(x.centroid_px[0] - y.centroid_px[0], x.centroid_px[1] - y.centroid_px[1]))
            assert shift < 1.0, f"centroid {x.centroid_px} vs eager {y.centroid_px}: {shift:.3f} px"


@pytest.mark.parametrize(
    ("encode", "note"),
    [
        (lambda g: g.astype(np.float32) / 255.0, "float pixels mapped from [0, 1]"),
        (lambda g: np.rint(g.astype(np.float64) * 4095 / 255).astype(np.uint16), "full scale 4095"),
        (lambda g: np.rint(g.astype(np.float64) * 257).astype(np.uint16), "full scale 65535"),
        (lambda g: (g.astype(np.float64) - 255.0) * (60.0 / 255.0), "float pixels mapped from [-60, 0]"),
    ],
    ids=["float-0-1", "uint16-12-bit", "uint16-16-bit", "decibels"],
)
def test_frames_on_other_intensity_scales_are_mapped_to_0_255(weights, encode, note):
    # A user's own simulator may hand the Python API an envelope in [0, 1], 12-bit or dB
    # frames: they must segment as the same frame in uint8 does, not as a black frame.
    seg = Segmenter(weights, backend="torch-fp32")
    seg._runner = oracle
    grey = dark_disk_frame((70, 70), (30, 40), 8)
    grey[0, 0], grey[0, 1] = 0, 255  # span the full scale, so the dB range is [-60, 0]
    ref = seg.segment(grey)
    res = seg.segment(encode(grey))
    assert any(note in n for n in res.notes)
    assert res.centroid_px == pytest.approx(ref.centroid_px, abs=0.05)
    assert (res.mask != ref.mask).sum() <= 2
