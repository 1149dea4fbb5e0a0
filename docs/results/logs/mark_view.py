"""A weights file with its field of view and post-processing values recorded (session 24).

    .venv/bin/python docs/results/logs/mark_view.py IN.safetensors OUT.safetensors VIEW [PRESENCE]

OUT holds IN's models unchanged (primary role kept, float16 like the shipped files) and
``info["field_of_view"] = VIEW``; with PRESENCE, ``info["postprocess"]["presence_threshold"]``.
The engine reads both (``Segmenter``), so the file is segmented the way it was validated.
"""

import json
import sys

from app.segmentation.weights import read_weights, save_weights


def main(src: str, out: str, view: str, presence: str | None = None) -> None:
    sd, info = read_weights(src)
    meta = {**info.info, "field_of_view": view, "marked_from": src}
    if presence is not None and float(presence) > 0.0:
        meta["postprocess"] = {**meta.get("postprocess", {}), "presence_threshold": float(presence)}
    save_weights(out, sd, primary=info.primary, fp16=True, info=meta)
    print(json.dumps({"out": out, "from": src, "field_of_view": view, "postprocess": meta.get("postprocess", {})}))


if __name__ == "__main__":
    main(*sys.argv[1:])
