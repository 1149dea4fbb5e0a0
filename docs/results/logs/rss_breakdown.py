"""Where the inference process's resident memory goes (session 25).

    .venv/bin/python docs/results/logs/rss_breakdown.py

Prints VmHWM / VmRSS and their anonymous and file-backed parts (``/proc/self/status``)
after ``import torch``, after rendering the bench's 50 simulated frames (the bench's RSS
child does the same), after building the default ``Segmenter`` (the fast back-end, its cache
as it is) and after segmenting the frames. File-backed pages are the shared libraries' code
mapped in; how many of them count depends on the kernel and the page cache, not on the app.
"""


def show(tag: str) -> None:
    keys = ("VmHWM", "VmRSS", "RssAnon", "RssFile")
    with open("/proc/self/status") as f:
        d = {k: v.strip() for k, v in (line.split(":", 1) for line in f) if k in keys}
    print(tag, " ".join(f"{k} {int(d[k].split()[0]) / 1024:.0f} MB" for k in keys), flush=True)


if __name__ == "__main__":
    show("start")
    import torch  # noqa: F401

    show("import torch")
    from app.segmentation.inference import Segmenter, simulated_calibration_frames

    frames = simulated_calibration_frames(50, seed=7)
    show("50 simulated frames")
    seg = Segmenter()
    show(f"Segmenter ({seg.backend.value})")
    for frame in frames:
        seg.segment(frame)
    show("50 frames segmented")
