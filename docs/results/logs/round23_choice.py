"""Apply the round-23 choice rule (round23_eval.sh) to the evaluation JSONs.

    .venv/bin/python docs/results/logs/round23_choice.py MULTIGRID.json VAL2.json EXTERNAL.json PYMUST.json PYMUST_VAL.json CI.json OUT.json CANDIDATE...

Round 22's five conditions against round 18 (round 19's robustness conditions, and on val2 more
of the four targets met than round 18), plus (6) the CI's tests of the default file pass with
the candidate in its place (``ci_tests_as_default.sh``: the filled-lumen phantoms, pymust with
and without grain matching, the fast path against eager, the end-to-end centroid, the CLI).
Of those passing, most val2 targets met wins, ties to the higher val2 frame DSC; none: round
18 stays.
"""

import json
import sys

import round13_choice
import round22_choice
from choice_checks import choose_best, figures

OLD = round22_choice.OLD


def main(
    multigrid: str, val2: str, external: str, pymust: str, pymust_val: str, ci: str, out: str, *candidates: str
) -> None:
    g, v, ext, p, q = round13_choice.read(multigrid, val2, external, pymust, pymust_val)
    with open(ci) as f:
        tests = json.load(f)
    report = figures(g, v, p, q, ext, (OLD, *candidates))
    for n in (OLD, *candidates):
        report[n]["val2_targets_met"] = v[n]["targets_met"]
        report[n]["ci_tests"] = tests[n]["summary"]
    rule = {c: {**round22_choice.conditions(g, v, ext, p, q, c), "6_ci_tests": tests[c]["passed"]} for c in candidates}
    choose_best(report, rule, OLD, lambda c: (v[c]["targets_met"], v[c]["frame_dice"]), out)


if __name__ == "__main__":
    main(*sys.argv[1:8], *sys.argv[8:])
