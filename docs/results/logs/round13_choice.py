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


def conditions(g: dict, v: dict, ext: dict, p: dict, q: dict, old: str, new: str) -> dict:
    """The five conditions of the rule for candidate ``new`` against ``old`` (also round 16's)."""
    return {
        "1_multigrid": g[new]["dice"] >= g[old]["dice"] - 0.005 and errors(g[new]) <= errors(g[old]) + 0.005,
        "2_val2": v[new]["frame_dice"] >= v[old]["frame_dice"] - 0.003 and errors(v[new]) <= errors(v[old]) + 0.005,
        "3_pymust_val": q[new]["veins_found"] > q[old]["veins_found"] and masked_vein_free(q[new]) <= masked_vein_free(q[old]),
        "4_pymust": p[new]["veins_found"] >= 4 and masked_vein_free(p[new]) == 0,
        "5_external": ext[new] >= ext[old] - 0.02,
    }  # fmt: skip


def read(multigrid: str, val2: str, external: str, pymust: str, pymust_val: str) -> tuple[dict, ...]:
    """The evaluation JSONs as (multi-grid means, val2, external means, pymust, pymust validation)."""
    g, v, e, p, q = (json.loads(Path(f).read_text()) for f in (multigrid, val2, external, pymust, pymust_val))
    return {n: r["mean"] for n, r in g["results"].items()}, v, external_mean(e), p, q


def main(multigrid: str, val2: str, external: str, pymust: str, pymust_val: str, out: str, new: str = NEW) -> None:
    g, v, ext, p, q = read(multigrid, val2, external, pymust, pymust_val)
    report = figures(g, v, p, q, ext, (OLD, new))
    write_choice(report, conditions(g, v, ext, p, q, OLD, new), OLD, new, out)

if __name__ == "__main__":
    main(*sys.argv[1:])
