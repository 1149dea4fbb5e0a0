"""``venibot record``, ``venibot recordings`` and ``venibot source`` end to end (in-process)."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
import pytest

from app.cli import EXIT_ERROR, main
from app.imaging.igtl import IgtlPublisher
from app.imaging.recording import RecordingReader


@pytest.fixture
def npz(tmp_path):
    rng = np.random.default_rng(3)
    frames = rng.integers(0, 256, (15, 70, 70), dtype=np.uint8)
    masks = np.zeros_like(frames)
    masks[:, 10:20, 10:20] = 1
    path = tmp_path / "in.npz"
    np.savez(path, frames=frames, masks=masks)
    return path, frames


def test_record_list_show_replay_export(tmp_path, npz, capsys):
    path, frames = npz
    out = tmp_path / "recs" / "one"
    assert main(["record", "--source", f"{path}?fps=0", "--out", str(out), "--frames", "10"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == 10
    reader = RecordingReader(out)
    assert len(reader) == 10
    np.testing.assert_array_equal(reader.frame(9).image, frames[9])
    kinds = [e.data["kind"] for e in reader.streams["events"]]
    reader.close()
    assert kinds[0] == "start" and kinds[-1] == "stop" and "source" in kinds

    assert main(["recordings", "list", str(tmp_path / "recs"), "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    assert listing[0]["frames"] == 10 and listing[0]["complete"] is True

    assert main(["recordings", "show", str(out), "--verify", "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["bad_records"] == 0 and shown["frames"] == 10

    assert main(["recordings", "replay", str(out), "--json", "--limit", "4"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["position"] for r in rows] == [0, 1, 2, 3]
    assert rows[0]["truth_centroid_px"] == [14.5, 14.5]

    export = tmp_path / "exp.npz"
    assert main(["recordings", "export", str(out), "--out", str(export)]) == 0
    with np.load(export) as data:
        np.testing.assert_array_equal(data["frames"], frames[:10])
        assert data["labeled"].all()


def test_record_refuses_existing_output_and_bad_source(tmp_path, npz, capsys):
    path, _ = npz
    out = tmp_path / "taken"
    out.mkdir()
    (out / "x").write_text("x")
    assert main(["record", "--source", str(path), "--out", str(out), "--frames", "1"]) == EXIT_ERROR
    assert "already exists" in capsys.readouterr().err
    assert main(["record", "--source", "nope:1", "--out", str(tmp_path / "n"), "--frames", "1"]) == EXIT_ERROR
    assert "unknown scheme" in capsys.readouterr().err


def test_source_probe_file_and_errors(npz, capsys):
    path, _ = npz
    assert main(["source", "probe", str(path), "--json", "--frames", "3"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["frames_read"] == 3 and report["shape"] == [70, 70] and report["has_truth"]
    assert main(["source", "probe", "camera:61", "--timeout", "2"]) == EXIT_ERROR
    assert "camera:61" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(60)
def test_source_probe_igtl_lists_devices(capsys):
    with IgtlPublisher(port=0) as pub:
        stop = threading.Event()

        def feed():
            while not stop.wait(0.02):
                pub.publish_image(np.full((70, 70), 7, np.uint8), device="Image_Probe")

        t = threading.Thread(target=feed, daemon=True)
        t.start()
        try:
            code = main(["source", "probe", f"igtl://127.0.0.1:{pub.port}?device=Image_Reference", "--timeout", "1.5"])
            err = capsys.readouterr().err
            assert code == EXIT_ERROR
            assert "Image_Probe" in err and "device=Image_Probe" in err
            code = main(["source", "probe", f"igtl://127.0.0.1:{pub.port}", "--json", "--frames", "3"])
            report = json.loads(capsys.readouterr().out)
        finally:
            stop.set()
            t.join(2)
    assert code == 0
    assert report["active_device"] == "Image_Probe" and "Image_Probe" in report["devices_seen"]


def test_source_publish_serves_a_file(npz, capsys):
    path, _ = npz
    port = _free_port()
    assert main(["source", "publish", f"{path}?fps=0", "--port", str(port), "--frames", "5"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["frames"] == 5
    assert summary["messages_dropped"] == 10  # no client connected: image + mask per frame, dropped
