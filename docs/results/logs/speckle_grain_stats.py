import numpy as np, cv2
from app.imaging.dataset import load_dataset
from app.segmentation.augment import resize_frame
def ac(f):
    g = resize_frame(f)[0, 0].astype(np.float64)
    g = g - cv2.GaussianBlur(g, (0, 0), 4)
    v = (g * g).mean()
    return (g[:, 1:] * g[:, :-1]).mean() / v, (g[1:] * g[:-1]).mean() / v
def show(name, frames):
    a = np.array([ac(f) for f in frames])
    q = np.percentile(a, [0, 1, 5, 50, 95], axis=0)
    print(f"{name:<26} n={len(a):5d} rho_x p0/1/5/50/95 {np.round(q[:,0],2)}  rho_y {np.round(q[:,1],2)}")
for p in ("sim_train_s20", "sim_val2_s23", "sim_test_s22", "sim_test_s27", "phantom_train_s30", "phantom_train_s32_fill", "multigrid_train_s40_v2"):
    ds = load_dataset(f"data/{p}.npz"); fr = ds.frames
    show(p, fr[:: max(1, len(fr) // 1500)])
e = np.load("docs/results/logs/external_phantom_frames.npz")
for k in e.files: show("ext " + k, e[k])
for k in ("pymust_frames_s12", "pymust_frames_val_s13_s14"): show(k, np.load(f"docs/results/logs/{k}.npz")["frames"])
