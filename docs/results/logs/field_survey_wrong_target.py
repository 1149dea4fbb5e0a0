"""Accepted masks off the vein under each assumed field, from the records of ``field_survey_probe.py``.

    PYTHONPATH=. .venv/bin/python docs/results/logs/field_survey_wrong_target.py RECORDS.json[.gz] ...

Per set and candidate field: the vein frames whose mask the reject rule accepted though it does
not touch the vein (DSC 0: another structure, an artery), of the accepted vein frames; and the
vein-free frames accepted. No network.
"""

import gzip
import json
import sys

import numpy as np


def main(*paths: str) -> None:
    for path in paths:
        with gzip.open(path, "rt") if path.endswith(".gz") else open(path) as fh:
            recs = json.load(fh)["records"]
        cells = []
        for key, rows in recs.items():
            t = np.array(rows, dtype=float)
            vein, acc = t[:, 4] == 1, t[:, 1] == 1
            wrong = int((acc & vein & (t[:, 3] == 0)).sum())
            cells.append(f"{key} {wrong}/{int((acc & vein).sum())}+{int((acc & ~vein).sum())}")
        print(f"{path}: field wrong/accepted vein frames + accepted vein-free\n    " + "\n    ".join(cells))


if __name__ == "__main__":
    main(*sys.argv[1:])
