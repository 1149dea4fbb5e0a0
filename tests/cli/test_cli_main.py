"""The `venibot` entry point: exit codes and a reader that goes away."""

import os
import subprocess
import sys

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
