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

import pytest


def pytest_configure(config) -> None:
    candidate = os.environ.get("VENIBOT_DEFAULT_AS")
    if not candidate or not Path(candidate).is_file():
        raise pytest.UsageError(f"VENIBOT_DEFAULT_AS must name a weights file, got {candidate!r}")
    path = Path(candidate).resolve()
    from app.segmentation import weights

    weights.DEFAULT_WEIGHTS = path
    weights.SHIPPED_WEIGHTS["default"] = path
