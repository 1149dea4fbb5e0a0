"""Open a segmenter's engines: warm from the cache, else built in a child, else built here.

:class:`EngineStart` is the start-up sequence of :class:`~app.segmentation.inference.Segmenter`:

1. :meth:`~EngineStart.warm` - the file's bytes hash to a verified record and the engine
   record opens and passes its probe (:mod:`app.segmentation.engines`): no torch;
2. :meth:`~EngineStart.build_in_child` - the first start: :mod:`app.segmentation.prepare`
   builds and records in a fresh process, then step 1;
3. :meth:`~EngineStart.build` - in this process (torch already loaded, no child possible,
   a cache that cannot be written, a torch back-end, or a file or back-end the child refused:
   its errors are raised here).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.errors import SegmentationError, WeightsError
from app.paths import ROOT
from app.segmentation import engines

log = logging.getLogger(__name__)


#: Exit status of :mod:`app.segmentation.prepare` when the engine built is not recordable
#: (a torch back-end: the ONNX runtimes are missing or failed their probe).
NOTHING_RECORDED = 3


#: The steps of a start-up, in order: ``open`` (the cache is tried), then on a first start
#: ``build_child`` and/or ``build``, then ``ready``.
START_STAGES = ("open", "build_child", "build", "ready")


@dataclass(frozen=True, slots=True)
class StartProgress:
    """One step of a :class:`~app.segmentation.inference.Segmenter`'s start-up.

    A first start with a weights file builds, quantises and validates its engine (tens of
    seconds on two cores); a view shows these steps rather than a frozen window.
    """

    stage: str  # one of START_STAGES
    message: str
    elapsed_s: float  # since the start-up began


def _no_report(stage: str, message: str) -> None:
    return None


@dataclass(frozen=True)
class OpenedEngines:
    """The engines a :class:`Segmenter` runs, and what they were opened for."""

    info: object  # WeightsInfo
    role: str
    field_of_view: str
    runner: engines.Runner
    backend: engines.Backend
    partner_role: str | None
    partner: engines.Runner | None
    warm: bool


@dataclass
class EngineStart:
    """Open a segmenter's engines: from the warm-start records if they hold, else by building.

    :meth:`warm` needs no torch (:mod:`app.segmentation.engines`); :meth:`build` verifies
    the weights file tensor by tensor, builds and validates the engines against eager fp32
    (:mod:`app.segmentation.runtime`) and records both for the next start.
    """

    path: Path
    backend: object  # "auto", a Backend or its value
    role: str | None
    uncertainty: bool
    field_of_view: str | None
    calibration: np.ndarray | None  # raw frames (N, H, W) float32, for int8 back-ends
    threads: int | None
    cache: Path
    #: Set by :meth:`build`: whether the engines it built went to the cache.
    recorded: bool = dataclasses.field(default=False, init=False)
    #: ``report(stage, message)`` as a build begins (``build_child``, ``build``).
    report: Callable[[str, str], None] = _no_report

    def __post_init__(self) -> None:
        b = self.backend
        self._requested = b.value if isinstance(b, engines.Backend) else str(b)
        self._sha256 = engines.file_sha256(self.path) if self.path.is_file() else None
        self._calibration_sha256 = "none" if self.calibration is None else engines.array_sha256(self.calibration)

    def _key(self, role: str, backend: str, view: str) -> str:
        threads = engines.thread_setting(self.threads)
        return engines.engine_key(self._sha256, role, backend, view, self._calibration_sha256, threads)

    def _view(self, info) -> str:
        from app.segmentation.view import FIELDS_OF_VIEW

        view = self.field_of_view if self.field_of_view is not None else info.info.get("field_of_view", "full")
        if view not in FIELDS_OF_VIEW:
            source = "field_of_view" if self.field_of_view is not None else f"{self.path}: info field_of_view"
            raise SegmentationError(f"{source} must be one of {FIELDS_OF_VIEW}, got {view!r}")
        return view

    def _role(self, info) -> str:
        role = self.role or info.primary
        if role not in info.roles:
            raise WeightsError(f"{self.path}: no role {role!r}; the file holds {list(info.roles)}")
        return role

    def _partner_role(self, info, role: str) -> str | None:
        if not self.uncertainty:
            return None
        others = [r for r in ("teacher", "student") if r in info.roles and r != role]
        if not others:
            log.info("weights %s hold only %s: no teacher/student uncertainty", self.path, list(info.roles))
            return None
        return others[0]

    def _warm_capable(self) -> bool:
        # An engine is recorded only once validated on a probe, and the probe is the
        # calibration frames: without them (onnx-fp32 named) there is nothing to record, and
        # a child would build only for this process to build again.
        return (
            self._sha256 is not None
            and self.calibration is not None
            and self._requested in ("auto", *(b.value for b in engines.ONNX_BACKENDS))
        )

    def warm(self) -> OpenedEngines | None:
        """The recorded engines, checked on their probes; None where any is missing or fails."""
        if not self._warm_capable():
            return None
        info = engines.load_weights_info(self.cache, self._sha256, self.path)
        if info is None:
            return None
        role, view = self._role(info), self._view(info)
        partner_role = self._partner_role(info, role)
        opened: dict[str, tuple[engines.Runner, engines.Backend]] = {}
        requested = self._requested
        for r in (role, partner_role):
            if r is None:
                continue
            record = engines.load_engine(self.cache, self._key(r, requested, view))
            if record is None:
                return None
            try:
                runner = engines.open_engine(record.backend, record.onnx, record.thread_counts)
                diff = engines.probe_difference(runner, record.probe, record.reference)
            except (ImportError, OSError, RuntimeError, ValueError, SegmentationError) as exc:
                log.warning("recorded %s engine does not open (%s); building it again", record.backend.value, exc)
                return None
            if not diff <= engines.MAX_PROBE_DIFF[record.backend]:
                log.warning(
                    "recorded %s engine disagrees with its reference by mean |Δp| %.4f; building it again",
                    record.backend.value,
                    diff,
                )
                return None
            opened[r] = (runner, record.backend)
            requested = record.backend.value  # the partner runs on the primary's back-end
        runner, backend = opened[role]
        partner = opened[partner_role][0] if partner_role is not None else None
        return OpenedEngines(info, role, view, runner, backend, partner_role, partner, warm=True)

    def build_in_child(self) -> OpenedEngines | None:
        """:meth:`build` in a fresh process (:mod:`app.segmentation.prepare`), then :meth:`warm`.

        The first start with a file then never imports torch here either: verification,
        export, quantisation and the eager reference all run in the child, whose memory is
        returned when it exits. None (logged) where this process has torch already (it would
        save nothing), the back-end cannot be recorded, the cache is not writable, or the
        child fails: the caller then builds in this process, which also raises the clear
        error of a bad file or back-end.
        """
        if not self._warm_capable() or getattr(sys, "frozen", False) or not sys.executable:
            return None
        if "torch" in sys.modules:  # a training or test process: nothing to keep out, build here
            return None
        try:
            self.cache.mkdir(parents=True, exist_ok=True)
            writable = os.access(self.cache, os.W_OK)
        except OSError:
            writable = False
        if not writable:
            return None
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="venibot-prepare-") as tmp:
            cmd = [sys.executable, "-m", "app.segmentation.prepare", str(self.path), "--cache", str(self.cache)]
            cmd += ["--backend", self._requested]
            cmd += ["--role", self.role] if self.role else []
            cmd += ["--field-of-view", self.field_of_view] if self.field_of_view else []
            cmd += ["--threads", str(self.threads)] if self.threads is not None else []
            cmd += ["--uncertainty"] if self.uncertainty else []
            if self.calibration is not None:
                np.save(Path(tmp) / "calibration.npy", self.calibration, allow_pickle=False)
                cmd += ["--calibration", str(Path(tmp) / "calibration.npy")]
            env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
            log.info("segmentation: first start with %s: building its engine in a child process", self.path.name)
            self.report(
                "build_child",
                f"first start with {self.path.name}: building and validating its engine in a child process "
                "(cached for the next start)",
            )
            try:
                proc = subprocess.run(
                    cmd, capture_output=True, text=True, timeout=engines.BUILD_TIMEOUT_S, env=env, cwd=str(ROOT)
                )
            except (OSError, subprocess.SubprocessError) as exc:
                log.info("segmentation: the child build did not run (%s); building here", exc)
                return None
        if proc.returncode == NOTHING_RECORDED:
            log.info("segmentation: the back-end chosen has no engine to record; building it here")
            return None
        if proc.returncode != 0:
            log.info("segmentation: the child build exited %d; building here: %s", proc.returncode, proc.stderr[-300:])
            return None
        opened = self.warm()
        if opened is None:
            log.warning("segmentation: the engine the child built does not open; building it here")
            return None
        log.info("segmentation: engine built in a child process in %.1f s", time.perf_counter() - t0)
        return dataclasses.replace(opened, warm=False)

    def build(self) -> OpenedEngines:
        """Verify the file, build and validate the engines, and record them."""
        import torch

        from app.segmentation import runtime
        from app.segmentation.augment import resize_frames
        from app.segmentation.model import SemiResNeXtUnet
        from app.segmentation.weights import read_weights

        self.report("build", f"verifying {self.path.name}, building and validating its engine")
        if self.threads is not None:
            torch.set_num_threads(int(self.threads))
        state_dicts, info = read_weights(self.path)  # verifies hashes and architecture; raises WeightsError
        role, view = self._role(info), self._view(info)
        partner_role = self._partner_role(info, role)
        models = {}
        for name in filter(None, (role, partner_role)):
            model = SemiResNeXtUnet()
            model.load_state_dict(state_dicts[name], strict=True)
            models[name] = model.eval()
        del state_dicts
        calib = None
        if self.calibration is not None:
            calib = resize_frames(self.calibration, view=view).numpy()
        runner, backend, record = runtime.build_engine(
            models[role], self.backend, calibration=calib, cache_dir=self.cache
        )
        partner = partner_record = None
        if partner_role is not None:
            partner, _, partner_record = runtime.build_engine(
                models[partner_role], backend, calibration=calib, cache_dir=self.cache
            )
        self.recorded = (
            self._warm_capable() and record is not None and (partner_role is None or partner_record is not None)
        )
        if self.recorded:
            engines.save_weights_info(self.cache, self._sha256, info)
            engines.save_engine(self.cache, self._key(role, self._requested, view), record)
            if partner_record is not None:
                engines.save_engine(self.cache, self._key(partner_role, backend.value, view), partner_record)
        return OpenedEngines(info, role, view, runner, backend, partner_role, partner, warm=False)
