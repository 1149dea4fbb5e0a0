"""Weight-space interpolation of two weights files of one lineage (session 15, round 16).

    .venv/bin/python docs/results/logs/wiseft.py BASE.safetensors TUNED.safetensors ALPHA OUT.safetensors

Every role present in both files becomes ``(1 - ALPHA) * BASE + ALPHA * TUNED``, tensor by
tensor (BatchNorm running statistics included; integer counters are BASE's). Meaningful
only when TUNED was fine-tuned from BASE (one basin; "WiSE-FT", Wortsman et al. 2022): the
path between them trades what the fine-tuning added against what it cost. The primary role
is BASE's; float16 storage like the shipped files.
"""

import json
import sys

from app.segmentation.weights import read_weights, save_weights


def main(base: str, tuned: str, alpha: str, out: str) -> None:
    a = float(alpha)
    if not 0.0 <= a <= 1.0:
        raise SystemExit(f"ALPHA must lie in [0, 1], got {alpha}")
    sd0, info0 = read_weights(base)
    sd1, info1 = read_weights(tuned)
    roles = [r for r in sd0 if r in sd1]
    if not roles:
        raise SystemExit(f"{base} and {tuned} share no role")
    mixed = {}
    for role in roles:
        mixed[role] = {
            k: ((1.0 - a) * t0 + a * sd1[role][k]) if t0.is_floating_point() else t0.clone()
            for k, t0 in sd0[role].items()
        }
    primary = info0.primary if info0.primary in roles else roles[0]
    info = {"wiseft": {"base": base, "tuned": tuned, "alpha": a, "roles": roles},
            "base_info": info0.info, "tuned_info": info1.info}  # fmt: skip
    if info0.info.get("method") == info1.info.get("method") is not None:
        info["method"] = info0.info["method"]  # one training method on both ends
    save_weights(out, mixed, primary=primary, fp16=True, info=info)
    print(json.dumps({"out": out, **info["wiseft"], "primary": primary}))


if __name__ == "__main__":
    main(*sys.argv[1:5])
