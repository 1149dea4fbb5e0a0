"""``venibot segment`` on a long video: wall time and the peak memory of the process.

    python benchmarks/segment_long_video.py [FRAMES] [WIDTH] [HEIGHT]

Writes a FRAMES-frame (default 3000) Motion-JPEG video of simulated frames upscaled to WIDTH x
HEIGHT (default 640 x 480, a grabber's size) in a temporary folder, runs ``venibot segment`` on
it in a child process and prints the child's wall time, frames per second and peak resident
memory (``ru_maxrss``). OUT.npz holds every mask at the video's size; the command keeps only the
box around each mask while it runs, so its memory should not grow with the video's length
(session 41: 3000 frames, 238 MB; before, 3.1 GB). No target in the issues: a diagnostic.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.segmentation.inference import simulated_calibration_frames  # noqa: E402


def main(frames: int = 3000, width: int = 640, height: int = 480) -> None:
    base = simulated_calibration_frames(64, seed=5)
    with tempfile.TemporaryDirectory() as tmp:
        video, out = Path(tmp) / "long.avi", Path(tmp) / "seg.npz"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (width, height), isColor=False)
        for i in range(frames):
            writer.write(cv2.resize(base[i % len(base)], (width, height), interpolation=cv2.INTER_LINEAR))
        writer.release()
        venibot = Path(sys.executable).with_name("venibot")
        t0 = time.perf_counter()
        subprocess.run([str(venibot), "segment", "--source", f"{video}?fps=0", "--output", str(out), "--no-progress"],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
        wall = time.perf_counter() - t0
        rss_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        print(f"{frames} frames of {width} x {height} px: {wall:.1f} s, {frames / wall:.0f} frames/s, "
              f"peak RSS {rss_mb:.0f} MB, OUT.npz {out.stat().st_size / 1e6:.1f} MB")  # fmt: skip


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
