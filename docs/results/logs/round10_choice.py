"""Apply the round-10 choice rule (shipped_train_v10.sh, v10b.sh) to the evaluation JSONs.

    .venv/bin/python docs/results/logs/round10_choice.py VAL2.json EXTERNAL.json PYMUST.json OUT.json

Round 9 is the incumbent; each of round10 / round10b passes when (1) its val2 frame DSC is
higher and its val2 failure + false-positive rate lower than round 9's, (2) it passes the
pymust regression test (>= 4 of 5 veins found, no mask on the vein-free frame) and (3) its
mean DSC over the three external phantom families is at least round 9's minus 0.02.
Among those that pass, the higher val2 frame DSC wins; if none passes, round 9 stays.
"""

import json
import sys
from pathlib import Path

FAMILIES = ("fine 70x70", "coarse 70x70", "coarse 128x128")


def main(val2: str, external: str, pymust: str, out: str) -> None:
    v, e, p = (json.loads(Path(f).read_text()) for f in (val2, external, pymust))
    free = [i for i, x in enumerate(p["round9"]["per_frame"]) if isinstance(x, bool)]
    ext = {n: sum(e[n][f]["dice"] for f in FAMILIES) / len(FAMILIES) for n in e}
    base = v["round9"]
    report = {"round9": {"frame_dice": base["frame_dice"], "fail_plus_fp": base["failure_rate"] + base["false_positive_rate"],
                         "external_mean_dice": ext["round9"]}, "candidates": {}}  # fmt: skip
    for name in ("round10", "round10b"):
        if name not in v:
            continue
        r = v[name]
        c1 = r["frame_dice"] > base["frame_dice"] and (
            r["failure_rate"] + r["false_positive_rate"] < base["failure_rate"] + base["false_positive_rate"]
        )
        c2 = p[name]["veins_found"] >= 4 and not any(p[name]["per_frame"][i] for i in free)
        c3 = ext[name] >= ext["round9"] - 0.02
        report["candidates"][name] = {
            "frame_dice": r["frame_dice"], "fail_plus_fp": r["failure_rate"] + r["false_positive_rate"],
            "pymust_found": p[name]["veins_found"], "external_mean_dice": ext[name],
            "condition_1": c1, "condition_2": c2, "condition_3": c3, "passes": c1 and c2 and c3,
        }  # fmt: skip
    passing = [n for n, c in report["candidates"].items() if c["passes"]]
    report["choice"] = max(passing, key=lambda n: v[n]["frame_dice"]) if passing else "round9"
    print(json.dumps(report, indent=1))
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main(*sys.argv[1:])
