"""Apply the round-22 choice rule (round22_eval.sh) to the evaluation JSONs.

    .venv/bin/python docs/results/logs/round22_choice.py MULTIGRID.json VAL2.json EXTERNAL.json PYMUST.json PYMUST_VAL.json OUT.json CANDIDATE...

Aimed at the accuracy targets on validation: against round 18, a candidate passes when (1) its
multi-grid validation mean DSC is at least round 18's - 0.005 and its failure + false-positive
rate at most round 18's + 0.005, (2) it meets more of the four targets on val2 than round 18
(``val2_choice.targets_met``: DSC >= 0.90, failures <= 1 %, centroid <= 1.5 px, FP <= 2 %),
(3) it finds at least round 18's pymust validation veins - 1 and masks no more vein-free ones,
(4) it passes the pymust regression (>= 4 of 5 veins, no vein-free mask) and (5) its external
phantom mean DSC is at least round 18's - 0.02. Of those passing, most val2 targets met wins,
ties to the higher val2 frame DSC; none: round 18 stays.
"""

import sys

import round13_choice
import round19_choice
from choice_checks import choose_best, figures

OLD = round19_choice.OLD


def conditions(g: dict, v: dict, ext: dict, p: dict, q: dict, new: str) -> dict:
    """The five conditions for candidate ``new`` against round 18: round 19's, with (2) on val2 targets."""
    base = round19_choice.conditions(g, v, ext, p, q, new)
    targets = v[new]["targets_met"] > v[OLD]["targets_met"]
    return {("2_val2_targets" if k == "2_val2" else k): (targets if k == "2_val2" else x) for k, x in base.items()}


def main(multigrid: str, val2: str, external: str, pymust: str, pymust_val: str, out: str, *candidates: str) -> None:
    g, v, ext, p, q = round13_choice.read(multigrid, val2, external, pymust, pymust_val)
    report = figures(g, v, p, q, ext, (OLD, *candidates))
    for n in (OLD, *candidates):
        report[n]["val2_targets_met"] = v[n]["targets_met"]
    rule = {c: conditions(g, v, ext, p, q, c) for c in candidates}
    choose_best(report, rule, OLD, lambda c: (v[c]["targets_met"], v[c]["frame_dice"]), out)


if __name__ == "__main__":
    main(*sys.argv[1:7], *sys.argv[7:])
