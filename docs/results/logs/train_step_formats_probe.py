"""fp32 training step of the Table I network on this CPU: memory formats (and compile)."""
import sys, time, torch
from app.segmentation.model import build_model
from app.segmentation.losses import focal_loss
torch.set_num_threads(2)
torch.manual_seed(0)
def bench(fmt, compiled=False, n=8, batch=16):
    m = build_model().to(memory_format=fmt); m.train()
    opt = torch.optim.Adam(m.parameters(), 1e-4)
    fwd = torch.compile(m) if compiled else m
    x = torch.rand(batch, 1, 64, 64).to(memory_format=fmt); y = (torch.rand(batch, 1, 64, 64) > 0.9).float()
    ts = []
    for i in range(n + 2):
        t = time.perf_counter()
        out = fwd(x); loss = focal_loss(out.float(), y); opt.zero_grad(); loss.backward(); opt.step()
        ts.append(time.perf_counter() - t)
    ts = sorted(ts[2:]); return ts[len(ts)//2]
for name, fmt, c in [("contiguous", torch.contiguous_format, False), ("channels_last", torch.channels_last, False)] + ([("contiguous+compile", torch.contiguous_format, True)] if "compile" in sys.argv else []):
    print(name, f"{bench(fmt, c):.3f} s per step, batch 16", flush=True)
