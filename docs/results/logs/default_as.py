"""A pytest plugin that puts another weights file in the shipped default's place (session 25).

    VENIBOT_DEFAULT_AS=CANDIDATE.safetensors PYTHONPATH=docs/results/logs \
        .venv/bin/pytest -p default_as tests/... -k "not golden and not names_resolve"

Rebinds ``app.segmentation.weights.DEFAULT_WEIGHTS`` (read by ``resolve_weights(None)``, the
engine and the tests that name the default) before any test module is imported, so the
CI's tests of the default file judge the candidate without touching ``resources/``. The
golden-output test and the shipped-names test are about the file itself and are left out.
"""

import os
from pathlib import Path


def pytest_configure(config) -> None:
    path = Path(os.environ["VENIBOT_DEFAULT_AS"]).resolve(strict=True)
    from app.segmentation import weights

    weights.DEFAULT_WEIGHTS = path
    weights.SHIPPED_WEIGHTS["default"] = path
