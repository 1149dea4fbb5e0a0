"""Mean teacher with and without its unlabeled term (λ2 = 1 vs 0), fold by fold, paired.

Reads runs/crossval_v7_mt{,_l0}/foldK/results.json (same supervised model, same test frames)
and writes docs/results/crossval_v7/ablation.json; prints a Markdown table. With
``--prefix runs/crossval_v7_1200 --record docs/results/crossval_v7/ablation_1200.json`` (session
21) it reads and writes the full-budget runs instead. A fold whose run
folders are gone (runs/ is not in git; a new checkout starts without it) is taken as recorded
in the previous ablation.json, and pooled from its per-fold means weighted by vein frames.
"""

import json
import sys
from pathlib import Path

import numpy as np

ROWS = ("supervised", "mt_student", "mt_teacher")


def frame_dice(r: dict) -> np.ndarray:
    # Per vein frame DSC, a missed vein frame counting 0 (the tables' convention).
    d = np.array(r["_dice"], float)
    has = np.array(r["_has_vein"], bool)
    return np.nan_to_num(d[has], nan=0.0)


def paired_gain(d: np.ndarray, rng: np.random.Generator) -> dict:
    # Mean of per-frame differences ``d`` with its paired bootstrap 95 % range (2000 resamples).
    boot = [rng.choice(d, d.size).mean() for _ in range(2000)]
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return dict(mean_dsc_gain=float(d.mean()), ci95=[float(lo), float(hi)], n_frames=int(d.size),
                better=int((d > 0.01).sum()), worse=int((d < -0.01).sum()))  # fmt: skip


def dice_by_volunteer(r: dict, groups: np.ndarray, volunteers: list) -> dict[int, float]:
    # Mean DSC over each test volunteer's vein frames (NaN, a miss, counts 0); ``groups`` is the
    # volunteer of each of the fold's test frames, in results.json's order (file order).
    dd, hv = np.nan_to_num(np.array(r["_dice"], float)), np.array(r["_has_vein"], bool)
    return {int(v): float(dd[(groups == v) & hv].mean()) for v in volunteers}


def main(folds: list[int], prefix: str = "runs/crossval_v7", record: str = "docs/results/crossval_v7/ablation.json") -> None:
    out, rng = {}, np.random.default_rng(0)
    record = Path(record)
    recorded = json.loads(record.read_text()) if record.is_file() else {}
    with np.load("data/sim_cv_s0.npz") as d:
        volunteer, labeled = d["volunteer"], d["labeled"]
    print(
        "| fold | row | λ2 = 1: DSC / failures / centroid (detected) | λ2 = 0: DSC / failures / centroid (detected) |"
    )
    print("|---|---|---|---|")
    for k in folds:
        if not Path(f"{prefix}_mt/fold{k}/results.json").is_file() and str(k) in recorded:
            out[k] = dict(recorded[str(k)], source="recorded in an earlier ablation.json")
            print(f"| {k} | (as recorded earlier: run folders not in this checkout) | | |")
            continue
        arms = {a: json.loads(Path(f"{prefix}_{a}/fold{k}/results.json").read_text()) for a in ("mt", "mt_l0")}
        out[k] = {}
        for row in ROWS:
            cells = []
            for a in ("mt", "mt_l0"):
                r = arms[a].get(row)
                cells.append("—" if r is None else
                             f"{r['dice_mean']:.3f} / {100 * r['failure_rate']:.1f} % / {r['centroid_error_detected_px_mean']:.2f} px")  # fmt: skip
                if r is not None:
                    out[k].setdefault(a, {})[row] = {
                        key: r[key] for key in ("dice_mean", "failure_rate", "centroid_error_detected_px_mean",
                                                "false_positive_rate", "iterations", "train_wall_s") if key in r
                    }  # fmt: skip
            print(f"| {k} | {row} | {cells[0]} | {cells[1]} |")
        # Paired over the same vein frames: what the unlabeled term adds to each kept role.
        for row in ROWS[1:]:
            if row in arms["mt"] and row in arms["mt_l0"]:
                d = frame_dice(arms["mt"][row]) - frame_dice(arms["mt_l0"][row])
                p = out[k][f"paired_{row}"] = paired_gain(d, rng)
                print(f"\nfold {k}, {row}: λ2 = 1 minus λ2 = 0, mean per-frame DSC {d.mean():+.3f} "
                      f"(bootstrap 95 % {p['ci95'][0]:+.3f} … {p['ci95'][1]:+.3f}, "
                      f"{d.size} vein frames; better on {(d > 0.01).sum()}, worse on {(d < -0.01).sum()})")  # fmt: skip
        # Per test volunteer (the frames of results.json are the fold's test frames in file order).
        tv = arms["mt"]["supervised"]["test_volunteers"]
        g = volunteer[labeled & np.isin(volunteer, tv)]
        for a in ("mt", "mt_l0"):
            for row in ROWS:
                if row in arms[a]:
                    out[k][a][row]["dice_by_volunteer"] = dice_by_volunteer(arms[a][row], g, tv)
        # The role each arm keeps (the better of teacher and student on validation).
        kept = {}
        for a in ("mt", "mt_l0"):
            summary = Path(f"{prefix}_{a}/fold{k}/mean_teacher/summary.json")
            if summary.is_file() and ("mt_" + json.loads(summary.read_text())["primary"]) in arms[a]:
                kept[a] = "mt_" + json.loads(summary.read_text())["primary"]
        if len(kept) == 2:
            d = frame_dice(arms["mt"][kept["mt"]]) - frame_dice(arms["mt_l0"][kept["mt_l0"]])
            out[k]["kept"] = {a: kept[a] for a in kept}
            out[k]["paired_kept"] = dict(mean_dsc_gain=float(d.mean()), n_frames=int(d.size))
            print(f"fold {k}, kept roles ({kept['mt']} / {kept['mt_l0']}): {d.mean():+.3f}")
    # Pooled over the folds ablated: the kept role of each arm, and the supervised start.
    done = [k for k in folds if "kept" in out.get(k, {})]
    if done:
        pooled = {}
        # The per-fold mean over vein frames, weighted by their number, is the pooled frame mean.
        n = np.array([out[k]["paired_kept"]["n_frames"] for k in done], float)
        for label, pick in (("supervised", lambda a, k: "supervised"), ("kept", lambda a, k: out[k]["kept"][a])):
            for a in ("mt", "mt_l0"):
                m = np.array([out[k][a][pick(a, k)]["dice_mean"] for k in done])
                pooled[f"{label}_{a}"] = dict(dice_mean=float((m * n).sum() / n.sum()), n_frames=int(n.sum()))
        gains = [out[k]["paired_kept"]["mean_dsc_gain"] for k in done]
        out["pooled"] = dict(folds=done, **pooled, fold_gains_kept=gains)
        print(f"\npooled over folds {done}: supervised {pooled['supervised_mt']['dice_mean']:.3f}, kept role "
              f"λ2 = 1 {pooled['kept_mt']['dice_mean']:.3f}, λ2 = 0 {pooled['kept_mt_l0']['dice_mean']:.3f} "
              f"({pooled['kept_mt']['n_frames']} vein frames); per-fold kept-role gains "
              + ", ".join(f"{g:+.3f}" for g in gains))  # fmt: skip
    record.parent.mkdir(parents=True, exist_ok=True)
    record.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    args = sys.argv[1:]
    opts = {}
    for name in ("--prefix", "--record"):
        if name in args:
            i = args.index(name)
            opts[name[2:]] = args[i + 1]
            del args[i : i + 2]
    main([int(x) for x in (args or ["5"])], **opts)
