"""The `venibot` entry point: exit codes, a reader that goes away, SIGTERM."""

import json
import os
import signal
import subprocess
import sys
import time

from app.cli import EXIT_BROKEN_PIPE, EXIT_ERROR, main


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == EXIT_ERROR
    assert "usage: venibot" in capsys.readouterr().out


def test_closed_stdout_ends_quietly_with_the_sigpipe_code(tmp_path):
    env = {**os.environ, "VENIBOT_STATE_DIR": str(tmp_path)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "app", "axes", "status"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env
    )
    proc.stdout.close()  # the reader goes away before the JSON is written
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_BROKEN_PIPE
    assert b"Traceback" not in err


def test_main_restores_the_sigterm_handler_it_installs(capsys):
    before = signal.getsignal(signal.SIGTERM)
    assert main(["kinematics", "info"]) == 0
    assert signal.getsignal(signal.SIGTERM) is before


def _sigint_ignored() -> None:
    # As a shell starts a background job: SIGINT ignored, inherited by the child.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def test_sigterm_ends_a_long_command_cleanly_even_with_sigint_ignored(tmp_path):
    env = {**os.environ, "VENIBOT_STATE_DIR": str(tmp_path)}
    cmd = [sys.executable, "-m", "app", "axes", "emulate", "5", "--can-interface", "virtual",
           "--can-channel", f"sigterm-{os.getpid()}", "--seconds", "60"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=_sigint_ignored)  # fmt: skip
    try:
        while "emulating nodes" not in (line := proc.stderr.readline()):
            assert line, "the emulator ended before it was ready"
        proc.send_signal(signal.SIGINT)  # ignored, as the parent chose
        time.sleep(0.5)
        assert proc.poll() is None
        started = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0 and time.monotonic() - started < 15
    report = json.loads(out)
    assert report["interrupted"] is True and report["duration_s"] < 30  # stopped, not run to --seconds


def test_source_help_names_every_kind_of_source_the_factory_opens(capsys):
    from app.cli import SOURCE_HELP
    from app.imaging.dicom import DICOM_EXTENSIONS
    from app.imaging.sources import NIFTI_SUFFIXES, SEQUENCE_EXTENSIONS

    for kind in (".npz", ".npy", ".mat", ".h5", DICOM_EXTENSIONS[0], *SEQUENCE_EXTENSIONS, *NIFTI_SUFFIXES,
                 "sim:", "igtl://", "camera:", "?layout=", "?crop=", "?fps="):  # fmt: skip
        assert kind in SOURCE_HELP, kind
    for argv in (["segment", "--help"], ["record", "--help"], ["source", "probe", "--help"]):
        try:
            main(argv)
        except SystemExit as stop:
            assert stop.code == 0
        help_text = " ".join(capsys.readouterr().out.split())  # argparse wraps the lines
        assert "NIfTI (.nii, .nii.gz)" in help_text and "igtl://HOST[:PORT]" in help_text, argv
