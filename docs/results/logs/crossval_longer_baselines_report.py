"""Six rows of a fold at the longer budget (crossval_longer_seed.sh + crossval_longer_baselines.sh).

Usage: crossval_longer_baselines_report.py FOLD SEED. Reads runs/crossval_longer_seed<S>/fold<N>/
{results.json, mean_teacher/summary.json} and writes
docs/results/crossval_longer/fold<N>_seed<S>_six_rows.json; prints the six-row table, the paired
bootstrap of the kept mean-teacher role minus every other row (per vein frame, misses scored 0,
as the tables do) and reading (c) of crossval_longer_baselines.sh.
"""

import json
import sys
from pathlib import Path

import numpy as np
from crossval_v7_ablation_report import frame_dice, paired_gain  # misses scored 0

FOLD, SEED = sys.argv[1], int(sys.argv[2])
RUN = Path(f"runs/crossval_longer_seed{SEED}/fold{FOLD}")
OUT = Path(f"docs/results/crossval_longer/fold{FOLD}_seed{SEED}_six_rows.json")
ROWS = ("supervised", "pseudo_label", "pi_model", "temporal_ensemble", "mt_student", "mt_teacher")
BASELINES = ("pseudo_label", "pi_model", "temporal_ensemble")
KEYS = ("dice_mean", "failure_rate", "centroid_error_px_mean", "centroid_error_detected_px_mean",
        "false_positive_rate", "iterations", "train_wall_s")  # fmt: skip


def main() -> None:
    res = json.loads((RUN / "results.json").read_text())
    missing = [r for r in ROWS if r not in res]
    if missing:
        sys.exit(f"{RUN}/results.json lacks rows {missing}")
    kept = "mt_" + json.loads((RUN / "mean_teacher" / "summary.json").read_text())["primary"]
    rng = np.random.default_rng(0)
    out: dict = {"rows": {r: {k: res[r][k] for k in KEYS if k in res[r]} for r in ROWS}, "kept": kept}
    n_free = int((~np.array(res["supervised"]["_has_vein"], bool)).sum())
    print("| row | iterations | DSC | failures | centroid, failures at top-left | centroid (detected) | FP |")
    print("|---|---|---|---|---|---|---|")
    for r in ROWS:
        m = res[r]
        name = f"**{r}** (kept)" if r == kept else r
        print(f"| {name} | {m['iterations']} | {m['dice_mean']:.3f} | {100 * m['failure_rate']:.1f} % | "
              f"{m['centroid_error_px_mean']:.2f} px | {m['centroid_error_detected_px_mean']:.2f} px | "
              f"{100 * m['false_positive_rate']:.1f} % of {n_free} |")  # fmt: skip
    for r in ROWS:
        if r == kept:
            continue
        d = frame_dice(res[kept]) - frame_dice(res[r])
        out[f"kept_minus_{r}"] = g = paired_gain(d, rng)
        print(f"{kept} minus {r}: {g['mean_dsc_gain']:+.3f} (95 % {g['ci95'][0]:+.3f} … {g['ci95'][1]:+.3f}; "
              f"better on {g['better']}, worse on {g['worse']} of {g['n_frames']} vein frames)")  # fmt: skip
    best = max(BASELINES, key=lambda r: res[r]["dice_mean"])
    above_all = all(res[kept]["dice_mean"] > res[r]["dice_mean"] for r in (*BASELINES, "supervised"))
    clearly = above_all and out[f"kept_minus_{best}"]["ci95"][0] > 0
    out["best_baseline"], out["ordering_holds"], out["ordering_clear"] = best, above_all, clearly
    print(f"\nreading (c), fold {FOLD} seed {SEED}: best baseline {best} ({res[best]['dice_mean']:.3f}); "
          f"kept {kept} ({res[kept]['dice_mean']:.3f}) "
          + ("above every baseline and supervised, " + ("clearly" if clearly else "not clearly (95 % range reaches 0)")
             if above_all else "NOT above every other row"))  # fmt: skip
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
