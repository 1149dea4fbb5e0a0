import sys, time
import numpy as np
from app.imaging.dataset import session_states
from app.imaging.simulator import ForearmSimulator, ProbeGeometry, Volunteer
out = sys.argv[1]; w, d, r, c = map(float, sys.argv[2:6]); seed = int(sys.argv[6]) if len(sys.argv) > 6 else 61
t = time.time(); frames, masks = [], []
for vi in range(10):
    vol = Volunteer.sample(seed, vi)
    ref = ForearmSimulator(vol, ProbeGeometry())
    sim = ForearmSimulator(vol, ProbeGeometry(rows=int(r), cols=int(c), width_mm=w, depth_mm=d, elements=int(round(w / 0.3))))
    for state, cond in session_states(ref, 30, seed):
        f = sim.render(state); frames.append(f.image); masks.append(f.mask)
np.savez(out, frames=np.stack(frames), masks=np.stack(masks).astype(np.uint8))
print(out, np.stack(frames).shape, round(time.time() - t, 1), "s; vein frames", int((np.stack(masks).reshape(len(masks), -1).max(1) > 0).sum()))
