"""One fp32 training step of the Table I network on this CPU, by memory format (and compile).

    PYTHONPATH=. .venv/bin/python docs/results/logs/train_step_formats_probe.py [compile]

Median of 8 timed steps (after 2 warm-up steps) of forward, focal loss, backward and Adam at
batch 16 on 2 threads. ``compile`` adds ``torch.compile`` on the contiguous format.
"""

import sys
import time

import torch

from app.segmentation.losses import focal_loss
from app.segmentation.model import build_model


def bench(fmt: torch.memory_format, compiled: bool = False, steps: int = 8, batch: int = 16) -> float:
    model = build_model().to(memory_format=fmt)
    model.train()
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    forward = torch.compile(model) if compiled else model
    x = torch.rand(batch, 1, 64, 64).to(memory_format=fmt)
    y = (torch.rand(batch, 1, 64, 64) > 0.9).float()
    times = []
    for _ in range(steps + 2):
        t = time.perf_counter()
        loss = focal_loss(forward(x).float(), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t)
    timed = sorted(times[2:])
    return timed[len(timed) // 2]


def main(*flags: str) -> None:
    torch.set_num_threads(2)
    torch.manual_seed(0)
    cases = [("contiguous", torch.contiguous_format, False), ("channels_last", torch.channels_last, False)]
    if "compile" in flags:
        cases.append(("contiguous+compile", torch.contiguous_format, True))
    for name, fmt, compiled in cases:
        print(name, f"{bench(fmt, compiled):.3f} s per step, batch 16", flush=True)


if __name__ == "__main__":
    main(*sys.argv[1:])
