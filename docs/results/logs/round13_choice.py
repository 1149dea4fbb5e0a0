"""Apply the round-13 choice rule (shipped_train_v13.sh) to the evaluation JSONs.

    .venv/bin/python docs/results/logs/round13_choice.py MULTIGRID.json VAL2.json EXTERNAL.json PYMUST.json PYMUST_VAL.json OUT.json

Round 12 is the incumbent; round 13 replaces it only when (1) on the multi-grid validation
population its mean DSC is at least round 12's - 0.005 and its mean failure + false-positive
rate at most round 12's + 0.005, (2) on val2 its frame DSC is at least round 12's - 0.003 and
its failure + false-positive rate at most round 12's + 0.005, (3) on the pymust validation
frames (seed 13, 3 angles) it finds more veins and masks no more vein-free frames, (4) it
passes the pymust regression test (>= 4 of 5 veins, no mask on the vein-free frame) and (5)
its mean DSC over the three external phantom families is at least round 12's - 0.02.
"""

import json
import sys
from pathlib import Path

FAMILIES = ("fine 70x70", "coarse 70x70", "coarse 128x128")
OLD, NEW = "round12", "round13"


def _errors(r: dict) -> float:
    return r["failure_rate"] + r["false_positive_rate"]


def _masked_free(r: dict) -> int:
    return sum(x for x in r["per_frame"] if isinstance(x, bool))


def main(multigrid: str, val2: str, external: str, pymust: str, pymust_val: str, out: str) -> None:
    g, v, e, p, q = (json.loads(Path(f).read_text()) for f in (multigrid, val2, external, pymust, pymust_val))
    g = {n: r["mean"] for n, r in g["results"].items()}
    ext = {n: sum(e[n][f]["dice"] for f in FAMILIES) / len(FAMILIES) for n in e}
    conditions = {
        "1_multigrid": g[NEW]["dice"] >= g[OLD]["dice"] - 0.005 and _errors(g[NEW]) <= _errors(g[OLD]) + 0.005,
        "2_val2": v[NEW]["frame_dice"] >= v[OLD]["frame_dice"] - 0.003 and _errors(v[NEW]) <= _errors(v[OLD]) + 0.005,
        "3_pymust_val": q[NEW]["veins_found"] > q[OLD]["veins_found"] and _masked_free(q[NEW]) <= _masked_free(q[OLD]),
        "4_pymust": p[NEW]["veins_found"] >= 4 and _masked_free(p[NEW]) == 0,
        "5_external": ext[NEW] >= ext[OLD] - 0.02,
    }  # fmt: skip
    report = {
        name: {"multigrid_dice": g[name]["dice"], "multigrid_fail_plus_fp": _errors(g[name]),
               "val2_frame_dice": v[name]["frame_dice"], "val2_fail_plus_fp": _errors(v[name]),
               "pymust_found": p[name]["veins_found"], "pymust_val_found": q[name]["veins_found"],
               "pymust_val_masked_free": _masked_free(q[name]), "external_mean_dice": ext[name]}
        for name in (OLD, NEW)
    }  # fmt: skip
    report["conditions"] = conditions
    report["choice"] = NEW if all(conditions.values()) else OLD
    print(json.dumps(report, indent=1))
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])
