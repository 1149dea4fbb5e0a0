"""Apply the round-16 choice rule (shipped_train_v16.sh) to the evaluation JSONs.

    .venv/bin/python docs/results/logs/round16_choice.py MULTIGRID.json VAL2.json EXTERNAL.json PYMUST.json PYMUST_VAL.json OUT.json CANDIDATE...

Each candidate is held to round 15's five conditions against round 12 (``round13_choice.conditions``);
of those that meet all five, the one that finds the most pymust validation veins wins, ties
to the higher val2 frame DSC. None: round 12 stays. ``INCUMBENT=round16`` in the environment
applies the same rule against round 16 (round 17's, ``shipped_train_v17.sh``).
"""

import os
import sys

import round13_choice
from choice_checks import choose_best, figures

OLD = os.environ.get("INCUMBENT", "round12")


def main(multigrid: str, val2: str, external: str, pymust: str, pymust_val: str, out: str, *candidates: str) -> None:
    g, v, ext, p, q = round13_choice.read(multigrid, val2, external, pymust, pymust_val)
    report = figures(g, v, p, q, ext, (OLD, *candidates))
    conditions = {c: round13_choice.conditions(g, v, ext, p, q, OLD, c) for c in candidates}
    choose_best(report, conditions, OLD, lambda c: (q[c]["veins_found"], v[c]["frame_dice"]), out)


if __name__ == "__main__":
    main(*sys.argv[1:7], *sys.argv[7:])
