"""The models of a training checkpoint's last iteration as a weights file (session 15).

    .venv/bin/python docs/results/logs/checkpoint_weights.py RUN/checkpoint.pt OUT.safetensors

``venibot train`` exports the best validated models; this writes the ones it stopped with
(student primary, teacher beside it when the method has one), float16. The checkpoint is
read with ``torch.load(weights_only=True)``.
"""

import sys

import torch

from app.segmentation.weights import save_weights


def main(ckpt: str, out: str) -> None:
    s = torch.load(ckpt, map_location="cpu", weights_only=True)
    models = {"student": s["student"]}
    if "teacher" in s:
        models["teacher"] = s["teacher"]
    info = {"method": s["config"]["method"], "from_checkpoint": ckpt, "iteration": int(s["iteration"]),
            "config": s["config"]}  # fmt: skip
    save_weights(out, models, primary="student", fp16=True, info=info)
    print(f"{out}: iteration {info['iteration']}, roles {sorted(models)}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
