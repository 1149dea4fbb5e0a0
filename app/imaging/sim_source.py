"""The ``sim:`` frame source: simulated B-mode frames that follow the (simulated) robot.

URI: ``sim:[?seed=S&volunteer=V&fps=F&artery=0|1&realtime=0|1&frames=N&vein_mm=D&depth_mm=Z&gel_mm=G]``

* ``seed`` / ``volunteer`` pick the simulated forearm (default 0 / 0);
* ``fps`` the frame rate (default 30); with ``realtime=1`` (default) :meth:`SimSource.read`
  paces frames at that rate, with ``realtime=0`` it returns them as fast as asked;
* ``artery`` forces the distractor artery on or off (default: the volunteer's own);
* ``frames`` ends the source after N frames (default: endless);
* ``vein_mm`` / ``depth_mm`` override the vein's diameter (1-4 mm) and depth (3-12 mm),
  ``gel_mm`` the coupling gel (default 0.6 mm; 0 = dry probe, contact only when pressing).

Coupling: give the source ``positions`` — a callable returning the current axis
positions ``{axis: mm or deg}`` or an axes backend (anything with ``status().positions()``,
e.g. :class:`app.axes.sim.SimulatedAxes`). The probe pose then comes from the robot's
forward kinematics (``base_T_probe_face``) against an :class:`ArmPlacement` in the base
frame: motor 2 sets contact and pressure (an air gap above the skin gives black frames;
deeper flattens, then collapses the vein), motors 1/3/4 move the cross-section over the
arm, and the needle (``base_T_needle_tip``, motor 6) shows where its shaft crosses the
image slice. Ground truth includes the vein centroid in the base frame. Without
``positions`` the source free-runs with the probe over the vein at a nominal pressure.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, replace
from urllib.parse import parse_qsl, urlsplit

import numpy as np

from app.errors import SourceError, VenibotError
from app.imaging.anatomy import Volunteer
from app.imaging.simulator import ForearmSimulator, Needle, ProbeGeometry, ProbePose, ScanState, SimFrame
from app.imaging.source import Frame, GroundTruth, SourceState, SourceStatus
from app.observe import Listeners

log = logging.getLogger(__name__)

#: Query keys a ``sim:`` URI accepts.
SIM_URI_KEYS = ("seed", "volunteer", "fps", "artery", "realtime", "frames", "vein_mm", "depth_mm", "gel_mm")
#: Nominal indentation of the free-running source, mm.
NOMINAL_INDENTATION_MM = 1.0


@dataclass(frozen=True, slots=True)
class SimUri:
    """A parsed ``sim:`` URI."""

    seed: int = 0
    volunteer: int = 0
    fps: float = 30.0
    artery: bool | None = None
    realtime: bool = True
    frames: int | None = None
    vein_mm: float | None = None  # vein diameter override, 1-4 mm
    depth_mm: float | None = None  # vein centre depth override, 3-12 mm
    gel_mm: float = 0.6  # largest gap the coupling gel bridges

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fps) and 0 < self.fps <= 1000):
            raise SourceError(f"sim: fps={self.fps} is outside (0, 1000]; use e.g. sim:?fps=30")
        if self.volunteer < 0 or self.seed < 0:
            raise SourceError(f"sim: seed={self.seed} and volunteer={self.volunteer} must be >= 0")
        if self.frames is not None and self.frames < 1:
            raise SourceError(f"sim: frames={self.frames} must be >= 1 (omit it for an endless source)")
        if self.vein_mm is not None and not (math.isfinite(self.vein_mm) and 1.0 <= self.vein_mm <= 4.0):
            raise SourceError(f"sim: vein_mm={self.vein_mm} is outside 1-4 mm")
        if self.depth_mm is not None and not (math.isfinite(self.depth_mm) and 3.0 <= self.depth_mm <= 12.0):
            raise SourceError(f"sim: depth_mm={self.depth_mm} is outside 3-12 mm")
        if not (math.isfinite(self.gel_mm) and 0.0 <= self.gel_mm <= 3.0):
            raise SourceError(f"sim: gel_mm={self.gel_mm} is outside 0-3 mm")


def parse_sim_uri(uri: str) -> SimUri:
    """Parse ``sim:?seed=3&volunteer=5&fps=30`` (all keys optional).

    Raises
    ------
    SourceError
        If the scheme is not ``sim``, a key is unknown or a value malformed.
    """
    parts = urlsplit(uri)
    if parts.scheme != "sim":
        raise SourceError(f"{uri!r} is not a sim: URI (expected sim:?seed=S&volunteer=V&fps=F)")
    if parts.path not in ("", "/") or parts.netloc:
        raise SourceError(f"{uri!r}: a sim: URI has no path; put options after '?', e.g. sim:?volunteer=2")
    values: dict = {}
    for key, raw in parse_qsl(parts.query, keep_blank_values=True, strict_parsing=False):
        if key not in SIM_URI_KEYS:
            raise SourceError(f"{uri!r}: unknown option {key!r}; known: {', '.join(SIM_URI_KEYS)}")
        try:
            if key in ("seed", "volunteer", "frames"):
                values[key] = int(raw)
            elif key in ("fps", "vein_mm", "depth_mm", "gel_mm"):
                values[key] = float(raw)
            else:
                if raw.lower() not in ("0", "1", "true", "false", "yes", "no"):
                    raise ValueError(raw)
                values[key] = raw.lower() in ("1", "true", "yes")
        except ValueError:
            raise SourceError(f"{uri!r}: option {key}={raw!r} is not a valid value") from None
    return SimUri(**values)


@dataclass(frozen=True, slots=True)
class ArmPlacement:
    """Where the simulated forearm lies in the robot base frame, mm / degrees.

    ``crest_*`` is a point on the arm's crest (the top line of the skin, where a flat
    probe first touches); ``axis_deg`` the direction of the arm (and vein) in the base
    xOy plane, measured from +y towards +x (0: along +y, the direction VeniBot's needle
    travels). The default puts the crest at motor 1 = 50 mm (mid-travel) and first skin
    contact at motor 2 = 40 mm for the shipped URDF (probe face at z = 125 mm at home).
    """

    crest_x_mm: float = 0.0
    crest_y_mm: float = 50.0
    crest_z_mm: float = 85.0
    axis_deg: float = 0.0

    def __post_init__(self) -> None:
        for name in ("crest_x_mm", "crest_y_mm", "crest_z_mm", "axis_deg"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"arm placement {name} must be finite, got {getattr(self, name)!r}")

    @property
    def along(self) -> np.ndarray:
        a = math.radians(self.axis_deg)
        return np.array([math.sin(a), math.cos(a), 0.0])

    @property
    def across(self) -> np.ndarray:
        a = math.radians(self.axis_deg)
        return np.array([math.cos(a), -math.sin(a), 0.0])

    @property
    def crest(self) -> np.ndarray:
        return np.array([self.crest_x_mm, self.crest_y_mm, self.crest_z_mm])


PositionsLike = Callable[[], Mapping[int, float]] | object


class SimSource:
    """Frame source for ``sim:`` URIs (see the module docstring).

    Parameters
    ----------
    uri : str
        ``sim:`` URI; its options are the defaults of the keyword arguments below.
    positions : callable or axes backend, optional
        Current axis positions; ``None`` free-runs at the nominal pose.
    arm : ArmPlacement, optional
        Where the arm lies in the base frame (default :class:`ArmPlacement`).
    kinematics : app.kinematics.puncture.Kinematics, optional
        Forward kinematics to use; by default loaded from the shipped URDF when
        ``positions`` is given.
    probe : ProbeGeometry, optional
    """

    def __init__(
        self,
        uri: str = "sim:",
        positions: PositionsLike | None = None,
        arm: ArmPlacement | None = None,
        kinematics=None,
        probe: ProbeGeometry | None = None,
    ):
        self.uri = uri
        self.options = parse_sim_uri(uri)
        self.arm = arm if arm is not None else ArmPlacement()
        self._positions_fn = self._positions_callable(positions)
        self._kin = kinematics
        self._probe = probe
        self._sim: ForearmSimulator | None = None
        self._state = SourceState.CLOSED
        self._message = ""
        self._index = 0
        self._t0 = 0.0
        self._last_read = 0.0
        self._fps_est = 0.0
        self._lock = threading.Lock()
        self._listeners: Listeners[Frame] = Listeners("sim: frame")
        self.last_frame: Frame | None = None

    @classmethod
    def from_uri(
        cls,
        uri: str,
        positions: PositionsLike | None = None,
        arm: ArmPlacement | None = None,
        kinematics=None,
        probe: ProbeGeometry | None = None,
        **overrides,
    ) -> SimSource:
        """Construct from a ``sim:`` URI (what an ``open_source`` factory calls).

        ``overrides`` (``seed``, ``volunteer``, ``fps``, ``artery``, ``realtime``,
        ``frames``) replace the URI's own options.

        Raises
        ------
        SourceError
            On a malformed URI or an unknown / invalid override.
        """
        src = cls(uri, positions=positions, arm=arm, kinematics=kinematics, probe=probe)
        if overrides:
            unknown = sorted(set(overrides) - set(SIM_URI_KEYS))
            if unknown:
                raise SourceError(f"{uri}: unknown sim option(s) {unknown}; known: {', '.join(SIM_URI_KEYS)}")
            try:
                src.options = replace(src.options, **overrides)
            except (TypeError, ValueError) as exc:
                raise SourceError(f"{uri}: invalid sim option: {exc}") from None
        return src

    @staticmethod
    def _positions_callable(positions: PositionsLike | None) -> Callable[[], Mapping[int, float]] | None:
        if positions is None:
            return None
        status = getattr(positions, "status", None)
        if callable(status):
            return lambda: status().positions()
        if callable(positions):
            return positions
        raise SourceError(f"sim: positions must be a callable or an axes backend, got {type(positions).__name__}")

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Build the volunteer's simulator (and load the kinematics when coupled)."""
        with self._lock:
            if self._state not in (SourceState.CLOSED, SourceState.ERROR, SourceState.ENDED):
                return
            self._state = SourceState.CONNECTING
            o = self.options
            volunteer = Volunteer.sample(o.seed, o.volunteer)
            if o.artery is not None and o.artery != volunteer.artery:
                volunteer = replace(volunteer, artery=o.artery)
            if o.vein_mm is not None or o.depth_mm is not None:
                volunteer = volunteer.with_vein(diameter_mm=o.vein_mm, depth_mm=o.depth_mm)
            try:
                self._sim = ForearmSimulator(volunteer, self._probe)
                if self._positions_fn is not None and self._kin is None:
                    from app.kinematics.puncture import Kinematics

                    self._kin = Kinematics.load()
            except VenibotError as exc:
                self._state = SourceState.ERROR
                self._message = str(exc)
                raise SourceError(f"{self.uri}: cannot open: {exc}") from exc
            self._index = 0
            self._t0 = time.monotonic()
            self._state = SourceState.STREAMING
            self._message = f"volunteer {o.volunteer} (seed {o.seed})" + (
                ", following the robot" if self._positions_fn else ", free-running"
            )

    def close(self) -> None:
        with self._lock:
            self._state = SourceState.CLOSED

    def __enter__(self) -> SimSource:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        while True:
            frame = self.read()
            if frame is None:
                return
            yield frame

    def status(self) -> SourceStatus:
        return SourceStatus(
            uri=self.uri, state=self._state, frames_read=self._index, fps=self._fps_est, message=self._message
        )

    def subscribe(self, listener: Callable[[Frame], None]) -> Callable[[], None]:
        """Call ``listener(frame)`` after every frame read; returns an unsubscribe function."""
        return self._listeners.add(listener)

    @property
    def simulator(self) -> ForearmSimulator:
        if self._sim is None:
            raise SourceError(f"{self.uri}: not open; call open() first")
        return self._sim

    # ------------------------------------------------------------------ frames
    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The next frame; ``None`` after ``frames`` frames. Never blocks beyond ``timeout_s``.

        Raises
        ------
        SourceError
            If the source is not open, or the axis positions cannot be read or are not
            finite (no frame is made from doubtful robot state).
        """
        if not (math.isfinite(timeout_s) and timeout_s >= 0):
            raise SourceError(f"read timeout {timeout_s!r} s must be a finite number >= 0")
        if self._state in (SourceState.CLOSED, SourceState.CONNECTING):
            raise SourceError(f"{self.uri}: not open; call open() first")
        if self._state == SourceState.ENDED:
            return None
        o = self.options
        if o.frames is not None and self._index >= o.frames:
            self._state = SourceState.ENDED
            return None
        timestamp = self._index / o.fps
        if o.realtime:
            wait = self._t0 + timestamp - time.monotonic()
            if wait > 0:
                time.sleep(min(wait, timeout_s))
        sim = self.simulator
        pose, needle, base_T_img = self._robot_pose(sim)
        state = ScanState(
            pose=pose, frame_index=self._index, time_s=timestamp, needle=needle, decorrelation=0.15, gel_mm=o.gel_mm
        )
        sf = sim.render(state)
        frame = self._to_frame(sf, timestamp, base_T_img, pose, needle)
        now = time.monotonic()
        if self._last_read:
            dt = now - self._last_read
            if dt > 0:
                self._fps_est = 0.9 * self._fps_est + 0.1 / dt if self._fps_est else 1.0 / dt
        self._last_read = now
        self._index += 1
        self.last_frame = frame
        self._listeners.notify(frame)
        return frame

    def _read_positions(self) -> dict[int, float]:
        try:
            raw = dict(self._positions_fn())
        except VenibotError as exc:
            self._state, self._message = SourceState.ERROR, f"axis positions unavailable: {exc}"
            raise SourceError(f"{self.uri}: cannot read the axis positions: {exc}") from exc
        bad = {a: v for a, v in raw.items() if not isinstance(v, int | float) or not math.isfinite(v)}
        if bad:
            self._state, self._message = SourceState.ERROR, f"non-finite axis positions {bad}"
            raise SourceError(f"{self.uri}: axis positions {bad} are not finite; no frame made from them")
        if self._state == SourceState.ERROR:
            self._state, self._message = SourceState.STREAMING, "axis positions back"
        return {int(a): float(v) for a, v in raw.items()}

    def probe_pose(self, positions: Mapping[int, float]) -> tuple[ProbePose, Needle | None, np.ndarray]:
        """Probe pose on the arm, needle in image coordinates, and ``base_T_us_image`` (mm).

        Raises
        ------
        SourceError
            If the kinematics cannot evaluate ``positions`` (e.g. outside the limits).
        """
        from app.errors import KinematicsError

        kin = self._kin
        missing = [a for a in range(1, 7) if a not in positions]
        if missing:
            raise SourceError(f"{self.uri}: axis positions lack axes {missing}; need all of 1-6 for the probe pose")
        try:
            full = {a: float(positions[a]) for a in range(1, 7)}
            fk = kin.fk(full)
        except (KinematicsError, VenibotError) as exc:
            raise SourceError(f"{self.uri}: forward kinematics failed for {positions}: {exc}") from exc
        face = fk["base_T_probe_face"]
        img = fk["base_T_us_image"].copy()
        img[:3, 3] *= 1e3
        p = face[:3, 3] * 1e3
        lateral_axis = face[:3, 0]
        arm = self.arm
        rel = p - arm.crest
        indentation = float(arm.crest_z_mm - p[2])
        lateral = float(rel @ arm.across)
        along = float(rel @ arm.along)
        yaw = math.degrees(math.atan2(float(lateral_axis @ arm.along), float(lateral_axis @ arm.across)))
        yaw = (yaw + 90.0) % 180.0 - 90.0  # the image is symmetric under a 180 deg turn for the arm
        yaw = float(np.clip(yaw, -75.0, 75.0))
        pose = ProbePose(indentation_mm=min(indentation, 15.0), lateral_mm=lateral, along_mm=along, yaw_deg=yaw)
        needle = self._needle_in_image(kin, full, fk, img)
        return pose, needle, img

    def _needle_in_image(self, kin, full, fk, base_T_img_mm: np.ndarray) -> Needle | None:
        """The needle shaft in image coordinates from FK at q6 and q6 +- 1 mm."""
        cfg = kin.robot.axes[6]
        q6 = full[6]
        step = 1.0 if q6 + 1.0 <= cfg.max_position else -1.0
        moved = dict(full)
        moved[6] = q6 + step
        tip = fk["base_T_needle_tip"][:3, 3] * 1e3
        tip2 = kin.fk(moved)["base_T_needle_tip"][:3, 3] * 1e3
        advance = (tip2 - tip) / step  # d tip / d q6: towards the target
        norm = float(np.linalg.norm(advance))
        if norm < 1e-9:
            return None
        r = base_T_img_mm[:3, :3]
        tip_img = r.T @ (tip - base_T_img_mm[:3, 3])
        back_img = r.T @ (-advance / norm)
        p = self.simulator.probe
        x = float(tip_img[0]) - p.width_mm / 2 + p.dx_mm / 2
        z = float(tip_img[1]) + p.dz_mm / 2
        if z < -5.0:  # still far above the skin: nothing to see
            return None
        return Needle(tip_mm=(x, z, float(tip_img[2])), direction=tuple(float(c) for c in back_img))

    def _robot_pose(self, sim: ForearmSimulator) -> tuple[ProbePose, Needle | None, np.ndarray | None]:
        if self._positions_fn is None:
            pose = ProbePose(
                indentation_mm=NOMINAL_INDENTATION_MM, lateral_mm=sim.vein_course(0.0)[0], along_mm=0.0, yaw_deg=0.0
            )
            return pose, None, None
        try:
            pose, needle, img = self.probe_pose(self._read_positions())
        except SourceError as exc:
            self._state, self._message = SourceState.ERROR, str(exc)
            raise
        return pose, needle, img

    def _to_frame(self, sf: SimFrame, timestamp: float, base_T_img, pose: ProbePose, needle) -> Frame:
        centroid_base = None
        if sf.centroid_px is not None and base_T_img is not None:
            p = self.simulator.probe
            col, row = sf.centroid_px
            local = np.array([col * p.dx_mm, row * p.dz_mm, 0.0])
            point = base_T_img[:3, :3] @ local + base_T_img[:3, 3]
            centroid_base = tuple(float(c) * 1e-3 for c in point)
        truth = GroundTruth(mask=sf.mask, centroid_px=sf.centroid_px, centroid_base_m=centroid_base)
        meta = {
            "source": "sim",
            "pixel_spacing_mm": (self.simulator.probe.dz_mm, self.simulator.probe.dx_mm),
            "seed": self.options.seed,
            "volunteer": self.options.volunteer,
            "indentation_mm": pose.indentation_mm,
            "lateral_mm": pose.lateral_mm,
            "along_mm": pose.along_mm,
            "yaw_deg": pose.yaw_deg,
            "vein_indentation_mm": sf.vein_indentation_mm,
            "contact_fraction": sf.contact_fraction,
            "collapsed": sf.collapsed,
            "artery_mask": sf.artery_mask,
            "needle": None if needle is None else {"tip_mm": needle.tip_mm, "direction": needle.direction},
        }
        return Frame(image=sf.image, timestamp_s=timestamp, index=self._index, truth=truth, meta=meta)
