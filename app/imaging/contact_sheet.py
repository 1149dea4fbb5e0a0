"""Contact sheet of simulated frames per condition (``venibot dataset contact-sheet``).

One row per condition (nominal, small vein, compressed, collapsed, artery, air gap,
partial contact, needle), one column pair per volunteer: the frame as the scanner shows
it, and a copy with the ground-truth vein contour (green) and the artery (red, never in
the mask). Written with OpenCV, no plotting library needed.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from app.errors import SourceError
from app.imaging.anatomy import Volunteer
from app.imaging.simulator import ForearmSimulator, Needle, ProbePose, ScanState, SimFrame

#: Row labels of the sheet, in order.
CONDITIONS = (
    "nominal",
    "small vein",
    "compressed",
    "collapsed",
    "artery",
    "air gap",
    "partial contact",
    "needle",
)


def condition_frame(condition: str, seed: int, index: int) -> SimFrame:
    """The frame of volunteer ``index`` (population ``seed``) under ``condition``.

    Raises
    ------
    ValueError
        If ``condition`` is not one of :data:`CONDITIONS`.
    """
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}; known: {CONDITIONS}")
    v = Volunteer.sample(seed, index)
    if condition == "small vein":
        v = v.with_vein(diameter_mm=1.2)
    # The artery appears only in its own row, so every other row shows one thing.
    v = replace(v, artery=condition == "artery")
    sim = ForearmSimulator(v)
    x_v = sim.vein_course(0.0)[0]
    sag_v = float(sim.skin_sag_mm(np.array([x_v]))[0])
    lateral = x_v if condition != "artery" else 0.5 * (x_v + v.artery_x_mm)
    press = {"compressed": 0.65, "collapsed": 1.25}.get(condition, 0.2) * v.vein_collapse_mm
    indentation = sag_v + press
    gel = 0.6
    needle = None
    if condition == "air gap":
        indentation, gel = -1.5, 0.3
    elif condition == "partial contact":
        lateral = x_v + 4.0
        edge = float(np.max(sim.skin_sag_mm(np.array([lateral - 7.2, lateral + 7.2]))))
        indentation, gel = 0.3 * edge, 0.0
    pose = ProbePose(indentation_mm=indentation, lateral_mm=lateral)
    if condition == "needle":
        vein, _ = sim.vein_geometry(pose)
        if vein is not None:
            needle = Needle.crossing(vein.center_mm[0], vein.center_mm[1], advance_mm=3.0)
    return sim.render(ScanState(pose=pose, gel_mm=gel, needle=needle, frame_index=index))


def _cell(frame: SimFrame, scale: int, contour: bool) -> np.ndarray:
    big = cv2.resize(frame.image, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
    big = cv2.cvtColor(big, cv2.COLOR_GRAY2BGR)
    if contour:
        for mask, colour in ((frame.mask, (60, 220, 60)), (frame.artery_mask, (60, 60, 230))):
            m = cv2.resize(mask, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
            cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            cv2.drawContours(big, cs, -1, colour, 1)
        if frame.centroid_px is not None:
            cx, cy = frame.centroid_px
            cv2.drawMarker(
                big,
                (int(round((cx + 0.5) * scale)), int(round((cy + 0.5) * scale))),
                (60, 220, 60),
                cv2.MARKER_CROSS,
                6,
                1,
            )
    return big


def contact_sheet(seed: int = 0, columns: int = 4, scale: int = 3) -> np.ndarray:
    """The sheet as a BGR uint8 image (rows = :data:`CONDITIONS`)."""
    if columns < 1 or scale < 1:
        raise ValueError(f"columns {columns} and scale {scale} must be >= 1")
    label_w, gap, head = 150, 4, 28
    cell = 70 * scale
    width = label_w + columns * (2 * cell + gap) + gap
    height = head + len(CONDITIONS) * (cell + gap) + 40
    sheet = np.full((height, width, 3), 32, np.uint8)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for c in range(columns):
        x0 = label_w + c * (2 * cell + gap)
        cv2.putText(sheet, f"volunteer {c}: frame | truth", (x0 + 6, 19), font, 0.5, (230, 230, 230), 1, cv2.LINE_AA)
    for r, cond in enumerate(CONDITIONS):
        y0 = head + r * (cell + gap)
        cv2.putText(sheet, cond, (8, y0 + cell // 2 + 5), font, 0.6, (235, 235, 235), 1, cv2.LINE_AA)
        for c in range(columns):
            frame = condition_frame(cond, seed, c)
            x0 = label_w + c * (2 * cell + gap)
            sheet[y0 : y0 + cell, x0 : x0 + cell] = _cell(frame, scale, contour=False)
            sheet[y0 : y0 + cell, x0 + cell : x0 + 2 * cell] = _cell(frame, scale, contour=True)
    note = (
        f"VeniBot Twin simulator, seed {seed}: 70x70 px = 14.4 mm x 24 mm, 7.5 MHz; green = vein mask + centroid, "
        "red = artery (not vein)"
    )
    cv2.putText(sheet, note, (8, height - 14), font, 0.45, (200, 200, 200), 1, cv2.LINE_AA)
    return sheet


def write_contact_sheet(out: str | os.PathLike, seed: int = 0, columns: int = 4) -> Path:
    """Render :func:`contact_sheet` to the PNG ``out``.

    Raises
    ------
    SourceError
        If the PNG cannot be written.
    """
    out = Path(out)
    sheet = contact_sheet(seed=seed, columns=columns)
    if not out.parent.is_dir():
        raise SourceError(f"cannot write {out}: folder {out.parent} does not exist")
    if not cv2.imwrite(str(out), sheet):
        raise SourceError(f"cannot write {out}: OpenCV refused the file (is it a .png path?)")
    return out
