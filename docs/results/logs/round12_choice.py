"""Apply the round-12 choice rule (shipped_train_v12.sh) to the evaluation JSONs.

    .venv/bin/python docs/results/logs/round12_choice.py MULTIGRID.json VAL2.json EXTERNAL.json PYMUST.json OUT.json

Round 11 is the incumbent; round 12 replaces it only when (1) on the multi-grid validation
population its DSC averaged over the five grids is at least round 11's - 0.005 and its
averaged failure + false-positive rate at most round 11's + 0.005, (2) on val2 its frame DSC
is at least round 11's - 0.003 and its failure + false-positive rate at most round 11's +
0.005, (3) it is better somewhere by 0.005 (multi-grid DSC, val2 frame DSC, or val2 failure
+ false-positive rate), (4) it passes the pymust regression test (>= 4 of 5 veins, no mask on
the vein-free frame) and (5) its mean DSC over the three external phantom families is at
least round 11's - 0.02.
"""

import json
import sys
from pathlib import Path

from choice_checks import errors, external_mean, write_choice

OLD, NEW = "round11", "round12"


def main(multigrid: str, val2: str, external: str, pymust: str, out: str) -> None:
    g, v, e, p = (json.loads(Path(f).read_text()) for f in (multigrid, val2, external, pymust))
    g = {n: r["mean"] for n, r in g["results"].items()}
    free = [i for i, x in enumerate(p[OLD]["per_frame"]) if isinstance(x, bool)]
    ext = external_mean(e)
    conditions = {
        "1_multigrid": g[NEW]["dice"] >= g[OLD]["dice"] - 0.005 and errors(g[NEW]) <= errors(g[OLD]) + 0.005,
        "2_val2": v[NEW]["frame_dice"] >= v[OLD]["frame_dice"] - 0.003 and errors(v[NEW]) <= errors(v[OLD]) + 0.005,
        "3_better_somewhere": g[NEW]["dice"] >= g[OLD]["dice"] + 0.005 or v[NEW]["frame_dice"] >= v[OLD]["frame_dice"] + 0.005
        or errors(v[NEW]) <= errors(v[OLD]) - 0.005,
        "4_pymust": p[NEW]["veins_found"] >= 4 and not any(p[NEW]["per_frame"][i] for i in free),
        "5_external": ext[NEW] >= ext[OLD] - 0.02,
    }  # fmt: skip
    report = {
        name: {"multigrid_dice": g[name]["dice"], "multigrid_fail_plus_fp": errors(g[name]),
               "val2_frame_dice": v[name]["frame_dice"], "val2_fail_plus_fp": errors(v[name]),
               "pymust_found": p[name]["veins_found"], "external_mean_dice": ext[name]}
        for name in (OLD, NEW)
    }  # fmt: skip
    write_choice(report, conditions, OLD, NEW, out)


if __name__ == "__main__":
    main(*sys.argv[1:])
