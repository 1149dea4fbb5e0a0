"""Benchmarks behind ``venibot bench``.

Every module in this package that defines ``SUITE`` (its name) and
``run(quick: bool) -> list[Measurement]`` is a benchmark suite. Targets come from the
issues; ``passed`` compares the measured value against them, nothing is hard-coded.
"""

from __future__ import annotations

import importlib
import pkgutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from types import ModuleType

import numpy as np


@dataclass(frozen=True, slots=True)
class Measurement:
    """One measured figure.

    ``target`` is the bound the figure must meet (``<= target`` when ``lower_is_better``,
    else ``>= target``), or ``None`` when it is reported only.
    """

    suite: str
    name: str
    value: float
    unit: str
    target: float | None = None
    lower_is_better: bool = True
    note: str = ""

    @property
    def passed(self) -> bool | None:
        if self.target is None:
            return None
        return self.value <= self.target if self.lower_is_better else self.value >= self.target

    def to_dict(self) -> dict:
        return {**asdict(self), "passed": self.passed}


def suites() -> dict[str, ModuleType]:
    """All benchmark suites by name."""
    found: dict[str, ModuleType] = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        name = getattr(module, "SUITE", None)
        if name is not None and callable(getattr(module, "run", None)):
            found[name] = module
    return found


def time_call(fn: Callable[[], object], repeat: int, warmup: int = 3) -> np.ndarray:
    """Wall time of ``repeat`` calls of ``fn`` after ``warmup`` calls, in seconds (array)."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeat)
    clock = time.perf_counter
    for i in range(repeat):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out
