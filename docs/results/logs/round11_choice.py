"""Apply the round-11 choice rule (shipped_train_v11.sh) to the evaluation JSONs.

    .venv/bin/python docs/results/logs/round11_choice.py MULTIGRID.json VAL2.json EXTERNAL.json PYMUST.json OUT.json

Round 9 is the incumbent; round 11 replaces it only when (1) on the multi-grid validation
population its DSC averaged over the five grids is at least round 9's + 0.01 and its
averaged failure + false-positive rate not higher, (2) on val2 its frame DSC is at least
round 9's - 0.005 and its failure + false-positive rate at most round 9's + 0.005, (3) it
passes the pymust regression test (>= 4 of 5 veins, no mask on the vein-free frame) and
(4) its mean DSC over the three external phantom families is at least round 9's - 0.02.
"""

import json
import sys
from pathlib import Path

from choice_checks import errors, external_mean, write_choice


def main(multigrid: str, val2: str, external: str, pymust: str, out: str) -> None:
    g, v, e, p = (json.loads(Path(f).read_text()) for f in (multigrid, val2, external, pymust))
    g = {n: r["mean"] for n, r in g["results"].items()}
    free = [i for i, x in enumerate(p["round9"]["per_frame"]) if isinstance(x, bool)]
    ext = external_mean(e)
    conditions = {
        "1_multigrid": g["round11"]["dice"] >= g["round9"]["dice"] + 0.01 and errors(g["round11"]) <= errors(g["round9"]),
        "2_val2": v["round11"]["frame_dice"] >= v["round9"]["frame_dice"] - 0.005
        and errors(v["round11"]) <= errors(v["round9"]) + 0.005,
        "3_pymust": p["round11"]["veins_found"] >= 4 and not any(p["round11"]["per_frame"][i] for i in free),
        "4_external": ext["round11"] >= ext["round9"] - 0.02,
    }  # fmt: skip
    report = {
        name: {"multigrid_dice": g[name]["dice"], "multigrid_fail_plus_fp": errors(g[name]),
               "val2_frame_dice": v[name]["frame_dice"], "val2_fail_plus_fp": errors(v[name]),
               "pymust_found": p[name]["veins_found"], "external_mean_dice": ext[name]}
        for name in ("round9", "round11")
    }  # fmt: skip
    write_choice(report, conditions, "round9", "round11", out)


if __name__ == "__main__":
    main(*sys.argv[1:])
