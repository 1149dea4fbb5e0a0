"""Shared fixtures of the segmentation tests."""

import pytest


@pytest.fixture
def trainer_configs(monkeypatch) -> list:
    """Every :class:`TrainConfig` a ``Trainer`` is built with during the test, in order."""
    from app.segmentation import training

    seen = []
    real = training.Trainer.__init__

    def spy(self, config, *a, **kw):
        seen.append(config)
        real(self, config, *a, **kw)

    monkeypatch.setattr(training.Trainer, "__init__", spy)
    return seen
