"""DDP: two CPU processes (gloo) through torchrun train a few iterations and end with identical weights."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.segmentation.weights import read_weights

ROOT = Path(__file__).resolve().parents[2]


def _tiny_dataset(path: Path) -> None:
    rng = np.random.default_rng(0)
    n = 16
    yy, xx = np.mgrid[:70, :70]
    frames = rng.integers(60, 200, (n, 70, 70)).astype(np.uint8)
    masks = np.zeros((n, 70, 70), np.uint8)
    for i in range(n):
        inside = (xx - rng.uniform(25, 45)) ** 2 + (yy - rng.uniform(25, 45)) ** 2 < 36
        frames[i][inside] = 15
        masks[i][inside] = 1
    volunteer = np.repeat(np.arange(4, dtype=np.int32), 4)
    labeled = volunteer < 2
    np.savez(path, frames=frames, masks=masks, volunteer=volunteer, labeled=labeled)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_two_gloo_ranks_end_with_identical_weights(tmp_path):
    data = tmp_path / "tiny.npz"
    _tiny_dataset(data)
    out = tmp_path / "run"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "app", "train",
        "--data", str(data), "--method", "mean_teacher", "--sup-budget", "2", "--budget", "2", "--out", str(out),
        "--batch-size", "2", "--unlabeled-batch-size", "2", "--eval-every", "0", "--threads", "1", "--no-progress",
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=280)
    assert proc.returncode == 0, proc.stderr[-3000:]
    start = proc.stdout.index("{")
    report = json.loads(proc.stdout[start:])
    assert report["world_size"] == 2
    checksums = report["param_checksums"]
    assert len(checksums) == 2 and checksums[0] == checksums[1]
    assert report["supervised"]["weights"]
    _, info = read_weights(report["weights"])
    assert info.info["world_size"] == 2 and set(info.roles) == {"teacher", "student"}
