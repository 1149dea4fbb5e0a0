"""Apply the round-14 choice rule (shipped_train_v14.sh) to the evaluation JSONs.

    .venv/bin/python docs/results/logs/round14_choice.py OUT.json

Round 12 is the incumbent; everything is scored under the 0.8 mm label rule. Round 14
replaces it only when (1) on the multi-grid validation population its mean DSC is at least
round 12's - 0.005 and its mean failure + false-positive rate at most round 12's + 0.005,
(2) on val2_l08 its frame DSC is at least round 12's - 0.003 and its failure +
false-positive rate at most round 12's + 0.005, (3) it is better somewhere by 0.005
(multi-grid DSC, val2_l08 frame DSC, or val2_l08 failure + false-positive rate), (4) it
passes the pymust regression test (>= 4 of 5 veins, no mask on the vein-free frame), (5) its
mean DSC over the three external phantom families is at least round 12's - 0.02 and (6) on
the pymust validation frames (seed 13) it finds at least round 12's veins - 1 and masks no
more vein-free frames. Round 12's figures on the label-free sets (external phantoms, pymust)
are session 13's.
"""

import json
import sys
from pathlib import Path

from choice_checks import errors, external_mean, figures, masked_vein_free, write_choice

OLD, NEW = "round12", "round14"
LOGS = Path(__file__).parent


def load(name: str) -> dict:
    return json.loads((LOGS / name).read_text())


def main(out: str) -> None:
    g = {n: load(f"l08_multigrid_val_s41_{n}.json")["results"][n]["mean"] for n in (OLD, NEW)}
    v = {n: load(f"l08_val2_choice_{n}.json")[n] for n in (OLD, NEW)}
    e = external_mean(
        {OLD: load("external_phantom_round12.json")[OLD], NEW: load("external_phantom_round14.json")[NEW]}
    )
    p = {OLD: load("pymust_round12.json")[OLD], NEW: load("pymust_round14.json")[NEW]}
    q = {OLD: load("pymust_s13_val_round13.json")[OLD], NEW: load("pymust_s13_val_round14.json")[NEW]}
    conditions = {
        "1_multigrid": g[NEW]["dice"] >= g[OLD]["dice"] - 0.005 and errors(g[NEW]) <= errors(g[OLD]) + 0.005,
        "2_val2": v[NEW]["frame_dice"] >= v[OLD]["frame_dice"] - 0.003 and errors(v[NEW]) <= errors(v[OLD]) + 0.005,
        "3_better_somewhere": g[NEW]["dice"] >= g[OLD]["dice"] + 0.005 or v[NEW]["frame_dice"] >= v[OLD]["frame_dice"] + 0.005
        or errors(v[NEW]) <= errors(v[OLD]) - 0.005,
        "4_pymust": p[NEW]["veins_found"] >= 4 and masked_vein_free(p[NEW]) == 0,
        "5_external": e[NEW] >= e[OLD] - 0.02,
        "6_pymust_val": q[NEW]["veins_found"] >= q[OLD]["veins_found"] - 1 and masked_vein_free(q[NEW]) <= masked_vein_free(q[OLD]),
    }  # fmt: skip
    report = figures(g, v, p, q, e, (OLD, NEW), val2="val2_l08")
    write_choice(report, conditions, OLD, NEW, out)


if __name__ == "__main__":
    main(*sys.argv[1:])
