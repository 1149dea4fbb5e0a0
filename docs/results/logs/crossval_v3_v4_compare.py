"""Run 3 against run 4 of the cross-validation, row by row, on the folds both completed.

    .venv/bin/python docs/results/logs/crossval_v3_v4_compare.py RUN3_DIR RUN4_DIR OUT.json

Pooled over the test frames of the shared complete folds: DSC (mean over vein frames),
failure rate, centroid error over detected frames; plus each row's DSC per fold in run 4.
"""

import json
import sys

from app.segmentation.crossval import ROWS, _pooled, load_results


def main(run3: str, run4: str, out: str) -> None:
    r3, r4 = load_results(run3), load_results(run4)
    folds = sorted(k for k in r4 if k in r3 and all(row in r4[k] and row in r3[k] for row, *_ in ROWS))
    report = {"folds": folds, "rows": {}}
    print(f"folds {folds}\n\n| row | run 3 DSC | run 4 DSC | run 3 failures | run 4 failures | run 4 centroid (detected) |")
    print("|---|---|---|---|---|---|")
    for row, label, *_ in ROWS:
        p3 = _pooled({k: r3[k] for k in folds}, row)
        p4 = _pooled({k: r4[k] for k in folds}, row)
        report["rows"][row] = {"run3": p3, "run4": p4, "run4_dice_per_fold": {k: r4[k][row]["dice_mean"] for k in folds}}
        print(f"| {label} | {p3['dice_mean']:.3f} | {p4['dice_mean']:.3f} | {100 * p3['failure_rate']:.1f} % | "
              f"{100 * p4['failure_rate']:.1f} % | {p4['centroid_error_detected_px_mean']:.2f} px |")  # fmt: skip
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])
