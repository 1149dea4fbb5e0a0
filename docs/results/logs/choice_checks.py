"""What the pre-registered choice rules of rounds 11-13 share (``roundNN_choice.py``).

Each rule stays in its own script; this module holds the measures they read from the
evaluation JSONs and the writing of the verdict.
"""

import json

#: The three external phantom families of ``external_phantom_probe.py``.
FAMILIES = ("fine 70x70", "coarse 70x70", "coarse 128x128")


def errors(r: dict) -> float:
    """Failure rate + false-positive rate."""
    return r["failure_rate"] + r["false_positive_rate"]


def external_mean(e: dict) -> dict:
    """Mean DSC over the three phantom families, per file."""
    return {n: sum(e[n][f]["dice"] for f in FAMILIES) / len(FAMILIES) for n in e}


def masked_vein_free(r: dict) -> int:
    """Vein-free frames given a mask in an ``eval_frames_npz.py`` row."""
    return sum(x for x in r["per_frame"] if isinstance(x, bool))


def figures(g: dict, v: dict, p: dict, q: dict, ext: dict, names: tuple[str, ...], val2: str = "val2") -> dict:
    """The figures a rule with a pymust validation set reads, per file (rounds 13-15)."""
    return {
        n: {"multigrid_dice": g[n]["dice"], "multigrid_fail_plus_fp": errors(g[n]),
            f"{val2}_frame_dice": v[n]["frame_dice"], f"{val2}_fail_plus_fp": errors(v[n]),
            "pymust_found": p[n]["veins_found"], "pymust_val_found": q[n]["veins_found"],
            "pymust_val_masked_free": masked_vein_free(q[n]), "external_mean_dice": ext[n]}
        for n in names
    }  # fmt: skip


def write_choice(report: dict, conditions: dict, old: str, new: str, out: str) -> None:
    """Add the conditions and the choice (``new`` only when all hold), print and write."""
    report["conditions"] = conditions
    report["choice"] = new if all(conditions.values()) else old
    print(json.dumps(report, indent=1))
    with open(out, "w") as f:
        json.dump(report, f, indent=1)


def choose_best(report: dict, conditions: dict, old: str, key, out: str) -> None:
    """Add the conditions, the candidates meeting all of them and the best of those by ``key``
    (``old`` when none), print and write (the rules of rounds 16-20)."""
    report["conditions"] = conditions
    passed = [c for c in conditions if all(conditions[c].values())]
    report["passed"] = passed
    report["choice"] = max(passed, key=key) if passed else old
    print(json.dumps(report, indent=1))
    with open(out, "w") as f:
        json.dump(report, f, indent=1)
