"""A uniform weight average ("model soup") of weights files of one lineage (session 24, round 21).

    .venv/bin/python docs/results/logs/soup.py OUT.safetensors FILE[:ROLE] FILE[:ROLE] ...

The student role of OUT is the tensor-by-tensor mean of each FILE's primary model (or of
ROLE where given); its teacher role is the mean of the FILEs' teachers when every FILE has one.
BatchNorm running statistics are averaged like the weights; integer counters are the first
file's. Meaningful only for files fine-tuned from one starting point with a small learning
rate (one basin; Wortsman et al. 2022, "Model soups"): an average of runs that differ only
in their draw of frames keeps what they share and damps what each one's draw added. Student
primary, float16 storage like the shipped files.
"""

import json
import sys

import torch

from app.segmentation.weights import read_weights, save_weights


def mean_state(states: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """The mean of state dicts with equal keys; integer tensors are the first one's."""
    keys = states[0].keys()
    if any(s.keys() != keys for s in states[1:]):
        raise SystemExit("the files hold models with different tensors")
    return {
        k: torch.stack([s[k] for s in states]).mean(0) if states[0][k].is_floating_point() else states[0][k].clone()
        for k in keys
    }


def main(out: str, *sources: str) -> None:
    if len(sources) < 2:
        raise SystemExit("a soup needs at least two files")
    picked, teachers, listed = [], [], []
    for src in sources:
        path, _, role = src.partition(":")
        sd, info = read_weights(path)
        role = role or info.primary
        if role not in sd:
            raise SystemExit(f"{path} has no role {role!r} (roles {sorted(sd)})")
        picked.append(sd[role])
        teachers.append(sd.get("teacher"))
        listed.append({"file": path, "role": role, "method": info.info.get("method")})
    models = {"student": mean_state(picked)}
    if all(t is not None for t in teachers):
        models["teacher"] = mean_state(teachers)
    info = {"soup": listed}
    methods = {s["method"] for s in listed}
    if len(methods) == 1 and None not in methods:
        info["method"] = methods.pop()
    save_weights(out, models, primary="student", fp16=True, info=info)
    print(json.dumps({"out": out, "roles": sorted(models), "soup": listed}))


if __name__ == "__main__":
    main(*sys.argv[1:])
