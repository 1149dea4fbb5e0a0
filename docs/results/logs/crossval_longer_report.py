"""A fold trained longer (crossval_longer_fold<N>.sh): every row against the longer supervised row.

Usage: crossval_longer_report.py [FOLD [SEED]] (default fold 2, seed 0). Reads
runs/crossval_longer/fold<N>/ (seed 0) or runs/crossval_longer_seed<S>/fold<N>/
(crossval_longer_seed.sh) {results.json, */eval_log.csv, mean_teacher/summary.json} and writes
docs/results/crossval_longer/fold<N>.json (fold<N>_seed<S>.json); prints a Markdown table, the paired bootstrap of
each mean-teacher row minus the supervised row (per vein frame, misses scored 0, as the tables
do) and the validation curves. The script's reading uses the kept role (the better of teacher and
student on validation, as the method keeps it); both roles are reported.

For context only, the same fold at run 5's budget on the same data file (md5 7907f6a8…, sessions
17-20: supervised 1200 iterations, recorded in docs/results/crossval_v7/ablation.json) is printed
beside it.
"""

import csv
import json
import sys
from pathlib import Path

import numpy as np
from crossval_v7_ablation_report import dice_by_volunteer, frame_dice, paired_gain  # misses scored 0

FOLD = sys.argv[1] if len(sys.argv) > 1 else "2"
SEED = int(sys.argv[2]) if len(sys.argv) > 2 else 0
RUN = Path(f"runs/crossval_longer{f'_seed{SEED}' if SEED else ''}/fold{FOLD}")
OUT = Path(f"docs/results/crossval_longer/fold{FOLD}{f'_seed{SEED}' if SEED else ''}.json")
SEED0 = Path(f"docs/results/crossval_longer/fold{FOLD}.json")
ROWS = ("supervised", "mt_student", "mt_teacher")
KEYS = ("dice_mean", "failure_rate", "centroid_error_detected_px_mean", "false_positive_rate", "iterations",
        "train_wall_s")  # fmt: skip


def curve(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open() as f:
        return [{k: (float(v) if v not in ("", None) and k != "role" else v) for k, v in row.items()}
                for row in csv.DictReader(f)]  # fmt: skip


def main() -> None:
    res = json.loads((RUN / "results.json").read_text())
    rng = np.random.default_rng(0)
    out: dict = {"rows": {r: {k: res[r][k] for k in KEYS if k in res[r]} for r in ROWS if r in res}}
    n_free = {r: int((~np.array(res[r]["_has_vein"], bool)).sum()) for r in ROWS if r in res}
    print("| row | iterations | DSC | failures | centroid (detected) | FP on vein-free |")
    print("|---|---|---|---|---|---|")
    for r in ROWS:
        if r in res:
            m = res[r]
            print(f"| {r} | {m['iterations']} | {m['dice_mean']:.3f} | {100 * m['failure_rate']:.1f} % | "
                  f"{m['centroid_error_detected_px_mean']:.2f} px | {100 * m['false_positive_rate']:.1f} % "
                  f"of {n_free[r]} |")  # fmt: skip
    # Per test volunteer (the frames of results.json are the fold's test frames in file order).
    with np.load("data/sim_cv_s0.npz") as d:
        volunteer, labeled = d["volunteer"], d["labeled"]
    tv = res["supervised"]["test_volunteers"]
    g = volunteer[labeled & np.isin(volunteer, tv)]
    for r in ROWS:
        if r in res:
            out["rows"][r]["dice_by_volunteer"] = dice_by_volunteer(res[r], g, tv)
            hv, found = np.array(res[r]["_has_vein"], bool), np.array(res[r]["_detected"], bool)
            missed = {int(v): int(((g == v) & hv & ~found).sum()) for v in tv}
            out["rows"][r]["misses_by_volunteer"] = missed
            print(f"{r}: DSC by test volunteer "
                  + ", ".join(f"{v}: {out['rows'][r]['dice_by_volunteer'][int(v)]:.3f} ({missed[int(v)]} missed)"
                              for v in tv))  # fmt: skip
    summary = RUN / "mean_teacher" / "summary.json"
    kept = "mt_" + json.loads(summary.read_text())["primary"] if summary.is_file() else None
    out["kept"] = kept
    for r in ROWS[1:]:
        if r in res:
            d = frame_dice(res[r]) - frame_dice(res["supervised"])
            out[f"paired_{r}"] = paired_gain(d, rng)
            lo, hi = out[f"paired_{r}"]["ci95"]
            print(f"\n{r}{' (kept)' if r == kept else ''} minus supervised: {d.mean():+.3f} per vein frame "
                  f"(bootstrap 95 % {lo:+.3f} … {hi:+.3f}; {d.size} frames, better on {(d > 0.01).sum()}, "
                  f"worse on {(d < -0.01).sum()})")  # fmt: skip
    if kept:
        ci = out[f"paired_{kept}"]["ci95"]
        out["lead_survives"] = bool(ci[0] > 0)
        print(f"\nreading (kept role {kept}): lead {'survives' if ci[0] > 0 else 'does not survive'} "
              f"(95 % lower bound {ci[0]:+.3f})")
    out["curves"] = {name: curve(RUN / name / "eval_log.csv") for name in ("supervised", "mean_teacher")}
    for name, rows in out["curves"].items():
        print(f"\nvalidation, {name}:")
        for row in rows:
            print(f"  it {int(row['iteration'])} {row['role']}: DSC {row['dice']:.3f}, failures "
                  f"{100 * row['failure_rate']:.1f} %, FP {100 * row['false_positive_rate']:.1f} %")
    if SEED and SEED0.is_file():  # the seed spread: this seed's rows against seed 0's
        base = json.loads(SEED0.read_text())
        out["seed0"] = {r: base["rows"][r]["dice_mean"] for r in ROWS if r in base["rows"]}
        print(f"\nseed {SEED} minus seed 0 (test DSC), kept role seed 0: {base.get('kept')}, seed {SEED}: {kept}")
        for r in ROWS:
            if r in res and r in out["seed0"]:
                print(f"  {r}: {res[r]['dice_mean']:.3f} - {out['seed0'][r]:.3f} = "
                      f"{res[r]['dice_mean'] - out['seed0'][r]:+.3f}")
        if kept and base.get("kept"):
            k0 = base["rows"][base["kept"]]["dice_mean"] - base["rows"]["supervised"]["dice_mean"]
            k1 = res[kept]["dice_mean"] - res["supervised"]["dice_mean"]
            same = bool(base.get("lead_survives")) == out["lead_survives"]
            out["verdict_same_as_seed0"] = same
            print(f"  kept minus supervised: seed 0 {k0:+.3f} ({'survives' if base.get('lead_survives') else 'not'}), "
                  f"seed {SEED} {k1:+.3f} ({'survives' if out['lead_survives'] else 'not'}): verdict "
                  f"{'replicated' if same else 'seed-dependent'}")
    ref = json.loads(Path("docs/results/crossval_v7/ablation.json").read_text())[FOLD]["mt"]["supervised"]
    out["context_supervised_1200"] = ref
    print(f"\ncontext, sessions 17-20 (same data file): supervised at {ref['iterations']} iterations, DSC "
          f"{ref['dice_mean']:.3f}, failures {100 * ref['failure_rate']:.1f} %")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
