"""Apply the round-13 choice rule (shipped_train_v13.sh) to the evaluation JSONs.

    .venv/bin/python docs/results/logs/round13_choice.py MULTIGRID.json VAL2.json EXTERNAL.json PYMUST.json PYMUST_VAL.json OUT.json

Round 12 is the incumbent; round 13 replaces it only when (1) on the multi-grid validation
population its mean DSC is at least round 12's - 0.005 and its mean failure + false-positive
rate at most round 12's + 0.005, (2) on val2 its frame DSC is at least round 12's - 0.003 and
its failure + false-positive rate at most round 12's + 0.005, (3) on the pymust validation
frames (seed 13, 3 angles) it finds more veins and masks no more vein-free frames, (4) it
passes the pymust regression test (>= 4 of 5 veins, no mask on the vein-free frame) and (5)
its mean DSC over the three external phantom families is at least round 12's - 0.02.
Round 15's rule is the same on a larger pymust validation set (``round15_choice.py``).
"""

import json
import sys
from pathlib import Path

from choice_checks import errors, external_mean, figures, masked_vein_free, write_choice

OLD, NEW = "round12", "round13"


def main(multigrid: str, val2: str, external: str, pymust: str, pymust_val: str, out: str, new: str = NEW) -> None:
    OLD, NEW = "round12", new  # noqa: N806 - the rule reads as in the other rounds' scripts
    g, v, e, p, q = (json.loads(Path(f).read_text()) for f in (multigrid, val2, external, pymust, pymust_val))
    g = {n: r["mean"] for n, r in g["results"].items()}
    ext = external_mean(e)
    conditions = {
        "1_multigrid": g[NEW]["dice"] >= g[OLD]["dice"] - 0.005 and errors(g[NEW]) <= errors(g[OLD]) + 0.005,
        "2_val2": v[NEW]["frame_dice"] >= v[OLD]["frame_dice"] - 0.003 and errors(v[NEW]) <= errors(v[OLD]) + 0.005,
        "3_pymust_val": q[NEW]["veins_found"] > q[OLD]["veins_found"] and masked_vein_free(q[NEW]) <= masked_vein_free(q[OLD]),
        "4_pymust": p[NEW]["veins_found"] >= 4 and masked_vein_free(p[NEW]) == 0,
        "5_external": ext[NEW] >= ext[OLD] - 0.02,
    }  # fmt: skip
    report = figures(g, v, p, q, ext, (OLD, NEW))
    write_choice(report, conditions, OLD, NEW, out)


if __name__ == "__main__":
    main(*sys.argv[1:])
