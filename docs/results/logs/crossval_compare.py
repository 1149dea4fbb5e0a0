"""Cross-validation runs against each other, row by row, on the folds all of them completed.

    .venv/bin/python docs/results/logs/crossval_compare.py OUT.json NAME=RUN_DIR NAME=RUN_DIR [...]

Pooled over the test frames of the shared complete folds: DSC (mean over vein frames),
failure rate, centroid error over detected frames; plus each row's DSC per fold in the last
run. (``crossval_v4/run3_vs_run4.json`` was written by this script's two-run first version,
``crossval_v3_v4_compare.py``, with the same figures.)
"""

import json
import sys

from app.segmentation.crossval import ROWS, _pooled, load_results


def main(out: str, *named_runs: str) -> None:
    runs = dict(arg.split("=", 1) for arg in named_runs)
    results = {name: load_results(path) for name, path in runs.items()}
    names = list(results)
    last = results[names[-1]]
    folds = sorted(k for k in last if all(k in r and all(row in r[k] for row, *_ in ROWS) for r in results.values()))
    report = {"folds": folds, "runs": runs, "rows": {}}
    head = " | ".join(f"{n} DSC" for n in names) + " | " + " | ".join(f"{n} failures" for n in names)
    print(f"folds {folds}\n\n| row | {head} | {names[-1]} centroid (detected) |")
    print("|---|" + "---|" * (2 * len(names) + 1))
    for row, label, *_ in ROWS:
        pooled = {n: _pooled({k: r[k] for k in folds}, row) for n, r in results.items()}
        report["rows"][row] = {**pooled, f"{names[-1]}_dice_per_fold": {k: last[k][row]["dice_mean"] for k in folds}}
        dsc = " | ".join(f"{p['dice_mean']:.3f}" for p in pooled.values())
        fail = " | ".join(f"{100 * p['failure_rate']:.1f} %" for p in pooled.values())
        print(f"| {label} | {dsc} | {fail} | {pooled[names[-1]]['centroid_error_detected_px_mean']:.2f} px |")
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])
