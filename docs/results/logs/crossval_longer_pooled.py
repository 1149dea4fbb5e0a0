"""The folds trained longer (crossval_longer_fold*.sh), pooled over their test frames.

Usage: crossval_longer_pooled.py FOLD [FOLD ...]. Reads runs/crossval_longer/fold<N>/results.json
and mean_teacher/summary.json (the role kept on validation); prints the pooled DSC, failures and
false positives per row and the paired bootstrap of each mean-teacher row minus the 2400-iteration
supervised row (per vein frame, misses scored 0, resampling the pooled frames); writes
docs/results/crossval_longer/pooled.json with the per-frame DSC it pooled, so the figures can be
recomputed from the repository alone (runs/ is not in git). First it prints one line per fold from
the fold reports (docs/results/crossval_longer/fold<N>.json, crossval_longer_report.py N).
"""

import json
import sys
from pathlib import Path

import numpy as np
from crossval_v7_ablation_report import frame_dice, paired_gain  # misses scored 0

ROWS = ("supervised", "mt_student", "mt_teacher", "mt_kept")
OUT = Path("docs/results/crossval_longer/pooled.json")


def load_fold(k: str) -> dict:
    run = Path(f"runs/crossval_longer/fold{k}")
    res = json.loads((run / "results.json").read_text())
    kept = "mt_" + json.loads((run / "mean_teacher" / "summary.json").read_text())["primary"]
    res["mt_kept"] = res[kept]
    res["_kept"] = kept
    return res


def pooled(folds: dict[str, dict], row: str) -> dict:
    rs = [f[row] for f in folds.values()]
    has = np.concatenate([np.array(r["_has_vein"], bool) for r in rs])
    found = np.concatenate([np.array(r["_detected"], bool) for r in rs])
    return dict(dice_mean=float(np.concatenate([frame_dice(r) for r in rs]).mean()),
                failure_rate=float((has & ~found).sum() / has.sum()), misses=int((has & ~found).sum()),
                false_positives=int((~has & found).sum()), n_vein_frames=int(has.sum()),
                n_vein_free_frames=int((~has).sum()))  # fmt: skip


def fold_table(fold_ids: list[str]) -> None:
    print("| fold | supervised 1200 | supervised 2400 | student | teacher | kept minus supervised 2400 (95 %) | "
          "lead survives |\n|---|---|---|---|---|---|---|")  # fmt: skip
    for k in fold_ids:
        r = json.loads(Path(f"docs/results/crossval_longer/fold{k}.json").read_text())
        p = r[f"paired_{r['kept']}"]
        dsc = {row: r["rows"][row]["dice_mean"] for row in ("supervised", "mt_student", "mt_teacher")}
        mark = {row: f"**{v:.3f}**" if row == r["kept"] else f"{v:.3f}" for row, v in dsc.items()}
        print(f"| {k} | {r['context_supervised_1200']['dice_mean']:.3f} | {dsc['supervised']:.3f} | "
              f"{mark['mt_student']} | {mark['mt_teacher']} | {p['mean_dsc_gain']:+.3f} ({p['ci95'][0]:+.3f} … "
              f"{p['ci95'][1]:+.3f}) | {'yes' if r['lead_survives'] else 'no'} |")  # fmt: skip
    print()


def main(fold_ids: list[str]) -> None:
    fold_table(fold_ids)
    folds = {k: load_fold(k) for k in fold_ids}
    rng = np.random.default_rng(0)
    out: dict = {"folds": fold_ids, "kept_by_fold": {k: f["_kept"] for k, f in folds.items()}, "rows": {}}
    print(f"folds {', '.join(fold_ids)}; kept role by fold: "
          + ", ".join(f"{k}: {f['_kept']}" for k, f in folds.items()))  # fmt: skip
    print("\n| row | DSC | failures | FP on vein-free |\n|---|---|---|---|")
    for row in ROWS:
        p = pooled(folds, row)
        out["rows"][row] = p
        print(f"| {row} | {p['dice_mean']:.3f} | {100 * p['failure_rate']:.1f} % ({p['misses']} of "
              f"{p['n_vein_frames']}) | {p['false_positives']} of {p['n_vein_free_frames']} |")  # fmt: skip
    sup = np.concatenate([frame_dice(f["supervised"]) for f in folds.values()])
    out["frame_dice"] = {"supervised": sup.tolist()}
    for row in ROWS[1:]:
        mt = np.concatenate([frame_dice(f[row]) for f in folds.values()])
        out["frame_dice"][row] = mt.tolist()
        d = mt - sup
        out[f"paired_{row}"] = paired_gain(d, rng)
        lo, hi = out[f"paired_{row}"]["ci95"]
        print(f"\n{row} minus supervised: {d.mean():+.3f} per vein frame (bootstrap 95 % {lo:+.3f} … "
              f"{hi:+.3f}; {d.size} frames, better on {(d > 0.01).sum()}, worse on {(d < -0.01).sum()})")  # fmt: skip
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: crossval_longer_pooled.py FOLD [FOLD ...]")
    main(sys.argv[1:])
