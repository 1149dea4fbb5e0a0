"""Tables, figure and ordering verdict of the folds of a cross-validation run that are complete.

    .venv/bin/python docs/results/logs/crossval_report.py RUN_DIR DATA.npz REPORT_DIR

``venibot crossval --report`` writes these when every fold has finished; this writes them
from the folds whose six rows are all recorded (a run stopped before its last fold), and
says which folds those are. Rows of an unfinished fold are left out of every table.
"""

import sys
from pathlib import Path

from app.imaging.dataset import load_dataset
from app.segmentation.crossval import ROWS, load_results, ordering_verdict, write_figure, write_tables


def main(run_dir: str, data: str, report_dir: str) -> None:
    results = load_results(run_dir)
    complete = {k: v for k, v in results.items() if all(row in v for row, *_ in ROWS)}
    partial = sorted(set(results) - set(complete))
    out = Path(report_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = write_tables(complete, out / "crossval.csv")
    ds = load_dataset(data)
    write_figure(run_dir, ds.frames, ds.masks, ds.volunteer, ds.labeled, out / "crossval_examples.png")
    verdict = ordering_verdict(complete)
    note = f"Complete folds: {sorted(complete)}; left out (unfinished): {partial or 'none'}."
    (out / "crossval_tables.md").write_text(md + "\n\n" + note + "\n\nOrdering: " + verdict + "\n")
    print(md)
    print(note)
    print("ordering:", verdict)


if __name__ == "__main__":
    main(*sys.argv[1:])
