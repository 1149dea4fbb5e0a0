"""Session recorder: round trip, one timeline, torn tails, kill -9, damaged files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.errors import RecordingError, SourceError
from app.imaging.recording import (
    FRAMES_NAME,
    MANIFEST_NAME,
    RECORD_SIZE,
    RecordingReader,
    RecordingSource,
    SessionRecorder,
    list_recordings,
)
from app.imaging.source import FRAME_SHAPE, Frame, GroundTruth, SourceState
from app.imaging.sources import open_source

ROOT = Path(__file__).resolve().parents[2]


def make_frames(n: int, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n):
        mask = np.zeros(FRAME_SHAPE, np.uint8)
        mask[20 + i % 5 : 30 + i % 5, 30:40] = 1
        truth = GroundTruth(mask=mask, centroid_px=(34.5, 24.5 + i % 5), centroid_base_m=(0.1, 0.02 * i, 0.3))
        frames.append(
            Frame(
                image=rng.integers(0, 256, FRAME_SHAPE, dtype=np.uint8),
                timestamp_s=100.0 + i / 30,
                index=i + 7,
                truth=truth if i % 3 else None,
            )
        )
    return frames


def record(path: Path, frames: list[Frame]) -> None:
    with SessionRecorder(path, source_uri="sim:test", notes="unit test") as rec:
        for i, f in enumerate(frames):
            t = i * 0.1
            rec.record_axes({"axes": {"5": {"position": float(i)}}}, t_s=t + 0.04)
            if i % 4 == 0:
                rec.record_command("follow", {"targets_mm": {"5": float(i + 1)}}, t_s=t)
            pred = (f.image > 200).astype(np.uint8)
            rec.record_frame(f, mask=pred, centroid_px=(10.0 + i, 20.0), t_s=t)
        rec.record_event("estop", "operator pressed E-stop", {"axis": None}, t_s=len(frames) * 0.1)


def assert_same_frame(a: Frame, b: Frame) -> None:
    np.testing.assert_array_equal(a.image, b.image)
    assert a.timestamp_s == b.timestamp_s and a.index == b.index
    if b.truth is None:
        assert a.truth is None
    else:
        np.testing.assert_array_equal(a.truth.mask, b.truth.mask)
        assert a.truth.centroid_px == pytest.approx(b.truth.centroid_px)
        assert a.truth.centroid_base_m == pytest.approx(b.truth.centroid_base_m)


def test_replay_returns_exactly_the_recorded_frames(tmp_path):
    frames = make_frames(25)
    path = tmp_path / "session"
    record(path, frames)
    with open_source(path, fps=0) as src:
        assert isinstance(src, RecordingSource)
        replayed = list(src)
    assert len(replayed) == len(frames)
    for a, b in zip(replayed, frames, strict=True):
        assert_same_frame(a, b)
    manifest = json.loads((path / MANIFEST_NAME).read_text())
    assert manifest["complete"] is True and manifest["frames"] == 25 and manifest["source_uri"] == "sim:test"


def test_replay_puts_axes_commands_and_events_on_one_timeline(tmp_path):
    frames = make_frames(10)
    path = tmp_path / "session"
    record(path, frames)
    reader = RecordingReader(path)
    try:
        timeline = list(reader.timeline())
        assert not reader.problems
    finally:
        reader.close()
    for i, f in enumerate(timeline):
        assert f.meta["t_s"] == pytest.approx(i * 0.1)
        assert f.meta["axes"] == {"axes": {"5": {"position": float(i)}}}  # nearest: 0.04 s after the frame
        assert f.meta["command"]["payload"]["targets_mm"]["5"] == float(i - i % 4 + 1)  # latest before
        np.testing.assert_array_equal(f.meta["mask"], (frames[i].image > 200).astype(np.uint8))
        assert f.meta["centroid_px"] == (10.0 + i, 20.0)
    reader = RecordingReader(path)
    assert [e.data["kind"] for e in reader.events_between(None, 10.0)] == ["estop"]
    reader.close()


def test_replay_at_the_recorded_pace(tmp_path):
    path = tmp_path / "paced"
    frames = make_frames(6)
    with SessionRecorder(path) as rec:
        for i, f in enumerate(frames):
            rec.record_frame(f, t_s=i * 0.04)
    with open_source(path) as src:
        t0 = time.monotonic()
        got = list(src)
        elapsed = time.monotonic() - t0
    assert len(got) == 6 and elapsed >= 5 * 0.04 * 0.9


def test_torn_tail_is_ignored_and_everything_before_kept(tmp_path):
    frames = make_frames(8)
    path = tmp_path / "torn"
    record(path, frames)
    with (path / FRAMES_NAME).open("ab") as f:
        f.write(b"\x56\x42" * 1000)  # a record cut short
    with (path / "axes.jsonl").open("a") as f:
        f.write('{"t_s": 9.0, "status": {"ax')  # a line cut short
    reader = RecordingReader(path)
    try:
        assert len(reader) == 8
        assert any("torn last frame record" in p for p in reader.problems)
        assert any("torn last line of axes.jsonl" in p for p in reader.problems)
        assert len(reader.streams["axes"]) == 8
    finally:
        reader.close()


def test_zero_filled_tail_and_damaged_middle_record(tmp_path):
    frames = make_frames(8)
    path = tmp_path / "damaged"
    record(path, frames)
    with (path / FRAMES_NAME).open("ab") as f:
        f.write(b"\0" * RECORD_SIZE * 2)  # a crash that extended the file with zeros
    with (path / FRAMES_NAME).open("r+b") as f:
        f.seek(3 * RECORD_SIZE + 500)
        f.write(b"\xff\xff\xff")  # bit rot in record 3
    with open_source(path, fps=0) as src:
        got = list(src)
        assert "damaged" in src.status().message
    assert [f.index for f in got] == [frames[i].index for i in (0, 1, 2, 4, 5, 6, 7)]
    reader = RecordingReader(path)
    assert len(reader) == 8 and reader.verify() == 1
    reader.close()
    # Asked to keep one frame per record (venibot segment), the damaged one comes flagged.
    with open_source(path, fps=0, keep_doubtful=True) as src:
        got = list(src)
        assert "flagged 1 damaged frame" in src.status().message
    assert len(got) == 8 and "damaged" in got[3].meta["doubtful"] and not got[3].image.any()


@pytest.mark.parametrize(
    ("damage", "match"),
    [
        ("no_manifest", "not a recording"),
        ("bad_json", "unreadable manifest"),
        ("other_version", "version"),
        ("no_frames", "missing"),
        ("garbage_frames", "checksum"),
    ],
)
def test_damaged_recordings_raise_recording_error(tmp_path, damage, match):
    path = tmp_path / "rec"
    record(path, make_frames(3))
    manifest = path / MANIFEST_NAME
    if damage == "no_manifest":
        manifest.unlink()
    elif damage == "bad_json":
        manifest.write_text("{ not json")
    elif damage == "other_version":
        data = json.loads(manifest.read_text())
        data["version"] = 99
        manifest.write_text(json.dumps(data))
    elif damage == "no_frames":
        (path / FRAMES_NAME).unlink()
    elif damage == "garbage_frames":
        (path / FRAMES_NAME).write_bytes(os.urandom(RECORD_SIZE * 3))
    with pytest.raises(RecordingError, match=match):
        RecordingReader(path)
    if damage != "no_manifest":  # without a manifest the folder is not a recording at all
        with pytest.raises(SourceError):
            open_source(path)


def test_recorder_refuses_bad_input_and_existing_folder(tmp_path):
    path = tmp_path / "rec"
    with SessionRecorder(path) as rec:
        with pytest.raises(RecordingError, match="uint8"):
            rec.record_frame(Frame(image=np.zeros((10, 10), np.uint8), timestamp_s=0.0, index=0))
        good = make_frames(1)[0]
        with pytest.raises(RecordingError, match="mask"):
            rec.record_frame(good, mask=np.zeros((5, 5)))
        with pytest.raises(RecordingError, match="centroid"):
            rec.record_frame(good, centroid_px=(np.nan, 1.0))
        with pytest.raises(RecordingError, match="t_s"):
            rec.record_event("x", t_s=float("inf"))
        rec.record_axes({"position": np.float32(np.nan)})  # NaN becomes null, not invalid JSON
        assert rec.status().frames == 0 and rec.status().axes_samples == 1
    with pytest.raises(RecordingError, match="closed"):
        rec.record_event("late")
    with pytest.raises(RecordingError, match="already exists"):
        SessionRecorder(path)
    line = (path / "axes.jsonl").read_text().strip()
    assert json.loads(line)["status"] == {"position": None}


def test_live_recording_is_readable_while_written(tmp_path):
    path = tmp_path / "live"
    rec = SessionRecorder(path, flush_interval_s=0.05)
    try:
        for f in make_frames(5):
            rec.record_frame(f)
        # the flusher pushes the data out without any call from us
        deadline = time.monotonic() + 5.0
        while True:
            reader = RecordingReader(path)
            n, complete = len(reader), reader.complete
            reader.close()
            if n == 5 or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert n == 5 and not complete
    finally:
        rec.close()
    assert RecordingReader(path).complete


def test_list_recordings(tmp_path):
    record(tmp_path / "a", make_frames(3))
    record(tmp_path / "b", make_frames(4))
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / MANIFEST_NAME).write_text("{}")
    infos = list_recordings(tmp_path)
    by_name = {Path(i.path).name: i for i in infos}
    assert by_name["a"].frames == 3 and by_name["b"].frames == 4 and by_name["a"].complete
    assert by_name["c"].problems and "not a venibot-recording" in by_name["c"].problems[0]
    with pytest.raises(RecordingError):
        list_recordings(tmp_path / "nope")


def test_replay_controls_on_a_recording(tmp_path):
    frames = make_frames(10)
    path = tmp_path / "rec"
    record(path, frames)
    with RecordingSource(path, fps=0, paused=True) as src:
        assert src.status().state is SourceState.PAUSED
        src.seek(6)
        src.step()
        f = src.read(0.5)
        assert_same_frame(f, frames[6])
        assert f.meta["position"] == 6
        assert src.reader is not None and len(src.reader) == 10


_WRITER = textwrap.dedent(
    """
    import sys, time
    import numpy as np
    sys.path.insert(0, {root!r})
    from app.imaging.recording import SessionRecorder
    from app.imaging.source import Frame
    rec = SessionRecorder({path!r}, flush_interval_s=0.5)
    rng = np.random.default_rng(0)
    i = 0
    while True:
        image = np.full((70, 70), i % 256, np.uint8)
        rec.record_frame(Frame(image=image, timestamp_s=time.time(), index=i))
        rec.record_axes({{"i": i}})
        if i == 0:
            print("ready", flush=True)
        i += 1
        time.sleep(0.01)
    """
)


@pytest.mark.slow
def test_recording_survives_kill_9(tmp_path):
    path = tmp_path / "killed"
    script = tmp_path / "writer.py"
    script.write_text(_WRITER.format(root=str(ROOT), path=str(path)))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        time.sleep(2.5)
        killed_at = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()
        proc.stderr.close()
    reader = RecordingReader(path)
    try:
        n = len(reader)
        assert n > 50, f"only {n} frames survived"
        assert not reader.complete
        frames = [reader.frame(i) for i in range(n)]
        assert [f.index for f in frames] == list(range(n))  # nothing missing before the tail
        for f in frames:
            assert int(f.image[0, 0]) == f.index % 256
        # at most the last second is lost
        assert frames[-1].timestamp_s >= killed_at - 1.0, (killed_at - frames[-1].timestamp_s, reader.problems)
        # the JSON-lines streams are buffered too, and flushed on the same schedule
        assert reader.streams["axes"][-1].t_s >= frames[-1].meta["t_s"] - 1.0
    finally:
        reader.close()


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 12), seed=st.integers(0, 2**16), truth_every=st.integers(1, 4))
def test_any_recorded_sequence_replays_identically(tmp_path_factory, n, seed, truth_every):
    frames = [
        Frame(image=f.image, timestamp_s=f.timestamp_s, index=f.index, truth=f.truth if i % truth_every == 0 else None)
        for i, f in enumerate(make_frames(n, seed))
    ]
    path = tmp_path_factory.mktemp("prop") / "rec"
    with SessionRecorder(path) as rec:
        for f in frames:
            rec.record_frame(f)
    with RecordingSource(path, fps=0) as src:
        replayed = list(src)
    assert len(replayed) == n
    for a, b in zip(replayed, frames, strict=True):
        assert_same_frame(a, b)


def test_axes_backend_states_land_on_the_frame_timeline(tmp_path):
    from app.axes.sim import SimulatedAxes

    sim = SimulatedAxes()
    path = tmp_path / "axes"
    frames = make_frames(6)
    with SessionRecorder(path) as rec:
        unsubscribe = rec.follow_axes(sim)
        sim.connect()
        sim.enable()
        rec.record_command("move_to", {"targets_mm": {5: 3.0}})
        sim.move_to({5: 3.0})
        for f in frames:
            for _ in range(20):
                sim.step(sim.servo.step_s)
            rec.record_frame(f, axes=sim.status())
        unsubscribe()
        sim.close()
    with RecordingSource(path, fps=0) as src:
        replayed = list(src)
    positions = [r.meta["axes"]["axes"]["5"]["position"] for r in replayed]
    assert positions == sorted(positions) and positions[-1] > positions[0]
    assert all(r.meta["command"]["kind"] == "move_to" for r in replayed)
    reader = RecordingReader(path)
    states = [e.data["status"]["state"] for e in reader.streams["axes"]]
    reader.close()
    assert "disabled" in states and "idle" in states  # state changes recorded through subscribe
