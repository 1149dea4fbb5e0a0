"""All six rows at the longer budget, pooled over the five folds' test frames (session 37).

Usage: crossval_longer_six_rows_pooled.py FOLD:SEED [FOLD:SEED ...] [--out PATH], e.g. 2:1 5:1 1:2 3:2 4:2: the
one run per fold that has all six rows (crossval_longer_seed.sh + crossval_longer_baselines.sh).
Reads runs/crossval_longer_seed<S>/fold<N>/{results.json, mean_teacher/summary.json}; prints the
pooled DSC, failures and false positives per row and the paired bootstrap of the kept mean-teacher
role (each fold's own, chosen on validation) minus every other row; writes
docs/results/crossval_longer/six_rows_pooled.json (or --out PATH, session 38) with the per-frame DSC it pooled, so the figures
can be recomputed from the repository alone (runs/ is not in git).

Reading (d), fixed in session 37 before any figure of fold 4 at seed 2 or of the pool: pooled over
the five folds, the paper's ordering holds at this budget if the kept role's pooled DSC is above
every other row's; "clearly" if the paired bootstrap 95 % range of kept minus the best baseline
lies above zero. The pool mixes seeds (one run per fold), so its range resamples frames, not
training runs; the per-fold verdicts (reading (c)) stay the primary evidence.
"""

import json
import sys
from pathlib import Path

import numpy as np
from crossval_v7_ablation_report import frame_dice, paired_gain  # misses scored 0

ROWS = ("supervised", "pseudo_label", "pi_model", "temporal_ensemble", "mt_student", "mt_teacher", "mt_kept")
BASELINES = ("pseudo_label", "pi_model", "temporal_ensemble")
OUT = Path("docs/results/crossval_longer/six_rows_pooled.json")


def load(fold: str, seed: str) -> dict:
    run = Path(f"runs/crossval_longer_seed{seed}/fold{fold}")
    res = json.loads((run / "results.json").read_text())
    missing = [r for r in ROWS[:-1] if r not in res]
    if missing:
        sys.exit(f"{run}/results.json lacks rows {missing}")
    res["_kept"] = "mt_" + json.loads((run / "mean_teacher" / "summary.json").read_text())["primary"]
    res["mt_kept"] = res[res["_kept"]]
    return res


def pooled(runs: list[dict], row: str) -> dict:
    has = np.concatenate([np.array(r[row]["_has_vein"], bool) for r in runs])
    found = np.concatenate([np.array(r[row]["_detected"], bool) for r in runs])
    return dict(dice_mean=float(np.concatenate([frame_dice(r[row]) for r in runs]).mean()),
                misses=int((has & ~found).sum()), failure_rate=float((has & ~found).sum() / has.sum()),
                false_positives=int((~has & found).sum()), n_vein_frames=int(has.sum()),
                n_vein_free_frames=int((~has).sum()))  # fmt: skip


def main(pairs: list[str], out_path: Path = OUT) -> None:
    keys = [tuple(p.split(":")) for p in pairs]
    runs = [load(k, s) for k, s in keys]
    out: dict = {"runs": pairs, "kept_by_fold": {f"{k}:{s}": r["_kept"] for (k, s), r in zip(keys, runs, strict=True)},
                 "rows": {}, "frame_dice": {}}  # fmt: skip
    print("runs (fold:seed): " + ", ".join(f"{p} kept {r['_kept']}" for p, r in zip(pairs, runs, strict=True)))
    print("\n| row | DSC | failures | FP on vein-free |\n|---|---|---|---|")
    for row in ROWS:
        p = out["rows"][row] = pooled(runs, row)
        out["frame_dice"][row] = np.concatenate([frame_dice(r[row]) for r in runs]).tolist()
        print(f"| {row} | {p['dice_mean']:.3f} | {100 * p['failure_rate']:.1f} % ({p['misses']} of "
              f"{p['n_vein_frames']}) | {p['false_positives']} of {p['n_vein_free_frames']} |")  # fmt: skip
    rng = np.random.default_rng(0)
    kept = np.array(out["frame_dice"]["mt_kept"])
    for row in ROWS[:4]:
        d = kept - np.array(out["frame_dice"][row])
        g = out[f"kept_minus_{row}"] = paired_gain(d, rng)
        print(f"kept minus {row}: {g['mean_dsc_gain']:+.3f} (95 % {g['ci95'][0]:+.3f} … {g['ci95'][1]:+.3f}; "
              f"better on {g['better']}, worse on {g['worse']} of {g['n_frames']} vein frames)")  # fmt: skip
    best = max(BASELINES, key=lambda r: out["rows"][r]["dice_mean"])
    above = all(out["rows"]["mt_kept"]["dice_mean"] > out["rows"][r]["dice_mean"] for r in ROWS[:4])
    clearly = above and out[f"kept_minus_{best}"]["ci95"][0] > 0
    out["best_baseline"], out["ordering_holds"], out["ordering_clear"] = best, above, clearly
    print(
        f"\nreading (d): best baseline {best}; the kept role is "
        + (("above every other row, " + ("clearly" if clearly else "not clearly")) if above else "NOT above every row")
    )
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: crossval_longer_six_rows_pooled.py FOLD:SEED [FOLD:SEED ...]")
    args = sys.argv[1:]
    out_path = OUT
    if "--out" in args:
        i = args.index("--out")
        out_path, args = Path(args[i + 1]), args[:i] + args[i + 2 :]
    main(args, out_path)
