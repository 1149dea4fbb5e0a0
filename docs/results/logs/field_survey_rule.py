"""The field survey's rule, replayed on the records of ``field_survey_probe.py`` (no network).

    PYTHONPATH=. .venv/bin/python docs/results/logs/field_survey_rule.py TRUE_SCALE=RECORDS.json ... [--frames K] [--margin M] [--ratio R]

Each set holds 10 volunteers x 30 frames, in order. A stream is one volunteer's frames; the
survey sees its first K and chooses a field by :func:`choose` with the --margin / --ratio
given; the volunteer's 30 frames are then scored under the chosen
field. TRUE_SCALE (depth,width multiples of the trained field, e.g. 1.67,2) is only used to
report how far the choice lies from the truth. Prints, per set: the choices, DSC over vein
frames (a miss scores 0), misses, vein-free frames masked and vein frames whose accepted mask
does not touch the vein, against seeing every frame whole and against the candidate nearest
the truth.
"""

import argparse
import gzip
import json
import math
from collections import Counter

import numpy as np

WHOLE = (1.0, 1.0)


def _distance(scale):
    return math.hypot(math.log(scale[0]), math.log(scale[1]))


def choose(accepted, confidence, min_gain_frames, min_gain_ratio):
    """The field whose surveyed frames the reject rule accepted most often (ties: the larger summed
    confidence, then the field nearest the trained one), if it beats the whole frame clearly:
    by at least ``min_gain_frames`` frames and ``min_gain_ratio`` times as many."""
    best = max(accepted, key=lambda c: (accepted[c], confidence.get(c, 0.0), -_distance(c)))
    base = accepted.get(WHOLE, 0)
    if best != WHOLE and accepted[best] >= base + min_gain_frames and accepted[best] >= min_gain_ratio * base:
        return best
    return WHOLE


def parse_scale(key: str) -> tuple[float, float]:
    d, w = key.split("x")
    return float(d), float(w)


def score(rows: np.ndarray) -> tuple[float, int, int, int, int]:
    vein = rows[:, 4] == 1
    dsc = float(rows[vein, 3].sum())
    wrong = int(((rows[:, 1] == 1) & vein & (rows[:, 3] == 0)).sum())  # accepted, off the vein
    n_vein, n_free = int(vein.sum()), int((~vein).sum())
    return dsc, n_vein, int((rows[vein, 0] == 0).sum()), int((rows[~vein, 0] == 1).sum()), n_free, wrong


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sets", nargs="+")
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--margin", type=int, default=3)
    ap.add_argument("--ratio", type=float, default=1.5)
    ap.add_argument("--stream", type=int, default=30)
    args = ap.parse_args()
    totals = Counter()
    for spec in args.sets:
        truth_s, path = spec.split("=", 1)
        truth = tuple(float(v) for v in truth_s.split(","))
        with gzip.open(path, "rt") if path.endswith(".gz") else open(path) as fh:
            recs = json.load(fh)["records"]
        table = {parse_scale(k): np.array(v, dtype=float) for k, v in recs.items()}
        n = len(next(iter(table.values())))
        nearest = min(table, key=lambda c: math.dist([math.log(c[0]), math.log(c[1])], [math.log(t) for t in truth]))
        chosen_rows, choices = [], Counter()
        for start in range(0, n, args.stream):
            sl = slice(start, start + args.stream)
            sample = slice(start, start + min(args.frames, args.stream))
            accepted = {c: int(t[sample, 1].sum()) for c, t in table.items()}
            conf = {c: float((t[sample, 1] * t[sample, 2]).sum()) for c, t in table.items()}
            pick = choose(accepted, conf, args.margin, args.ratio)
            choices[pick] += 1
            chosen_rows.append(table[pick][sl])
        chosen = np.concatenate(chosen_rows)
        line = []
        for name, rows in (("survey", chosen), ("whole", table[(1.0, 1.0)]), (f"nearest {nearest}", table[nearest])):
            dsc, nv, miss, fp, nf, wrong = score(rows)
            line.append(
                f"{name}: DSC {dsc / nv:.3f} missed {miss}/{nv} masked {fp}/{nf}, accepted off the vein {wrong}"
            )
            totals[(name.split()[0], "wrong")] += wrong
            totals[(name.split()[0], "dsc")] += dsc
            totals[(name.split()[0], "nv")] += nv
        picks = ", ".join(f"{c[0]:g}x{c[1]:g}:{k}" for c, k in choices.most_common())
        print(f"{path} (truth {truth}): choices {picks}\n    " + "\n    ".join(line))
    print(
        "accepted masks off the vein: "
        + ", ".join(f"{k} {totals[(k, 'wrong')]}" for k in ("survey", "whole", "nearest"))
    )
    print(
        "mean DSC over all vein frames: "
        + ", ".join(f"{k} {totals[(k, 'dsc')] / totals[(k, 'nv')]:.3f}" for k in ("survey", "whole", "nearest"))
    )


if __name__ == "__main__":
    main()
