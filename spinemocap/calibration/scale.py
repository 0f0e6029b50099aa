"""Is the calibration's unit right? The session's own tape, measured with it, against the layout.

A calibration whose translations are in the wrong unit (millimetres read as metres, a board
calibrated with the wrong square size) is a rig scaled as a whole: every reprojection is still
right, so nothing in the images shows it, but every 3D length is off by the same factor, and no
edge of the tape passes the layout's length bounds. Before tracking, a few frames give the answer:
in each camera, the holes' spacing in pixels (median distance from each blob to its nearest
neighbour) times the tape's depth from that camera (median depth of the frame's triangulated
candidates, in the calibration's unit) over the focal length is the holes' spacing on the tape
(shortened by the viewing angle, never lengthened). Its median over cameras and frames, against the
layout's own spacing, is the calibration's scale error; a factor outside
``[MIN_RATIO, MAX_RATIO]`` fails with the fix.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import CalibrationError
from spinemocap.geometry import Rig
from spinemocap.layout import TapeLayout
from spinemocap.types import CandidatePoints, FrameDetections

FloatArray = NDArray[np.float64]
MIN_RATIO = 0.25
"""Below: the tape measures under a quarter of its size (a hole spacing seen at 75° is half of it)."""
MAX_RATIO = 4.0
"""Above: the tape measures over four times its size (tape stretch and tilt never lengthen it that far)."""
MIN_BLOBS = 5
MIN_POINTS = 3


@dataclass(frozen=True, slots=True)
class TapeScale:
    """The hole spacing measured with the calibration (median over cameras and frames) and the layout's."""

    measured_mm: float
    layout_mm: float
    n_estimates: int

    @property
    def ratio(self) -> float:
        return self.measured_mm / self.layout_mm


def layout_spacing_mm(layout: TapeLayout) -> float:
    """Median distance (mm) from each of the layout's holes to its nearest neighbour."""
    xy = np.asarray(layout.xy_m, dtype=float) * 1000  # (D, 2)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float(np.median(d.min(axis=1)))


def spacing_estimates_mm(rig: Rig, detections: FrameDetections, points: CandidatePoints) -> FloatArray:
    """Per camera that found holes and supports triangulated candidates: the holes' spacing (mm) it implies."""
    out = []
    for c, (cam, found) in enumerate(zip(rig, detections.dots, strict=True)):
        blobs = np.asarray(found.centres_px, dtype=float).reshape(-1, 2)
        mine = points.blob_ids[:, c] >= 0
        if len(blobs) < MIN_BLOBS or mine.sum() < MIN_POINTS:
            continue
        d = np.linalg.norm(blobs[:, None] - blobs[None], axis=-1)  # (B, B)
        np.fill_diagonal(d, np.inf)
        spacing_px = float(np.median(d.min(axis=1)))
        depth = float(np.median(cam.depth_m(points.positions_m[mine])))
        if depth > 0:
            out.append(spacing_px * depth / float(cam.matrix[0, 0]) * 1000)
    return np.asarray(out, dtype=float)


def measure_tape_scale(rig: Rig, layout: TapeLayout, frames: Sequence[tuple[FrameDetections, CandidatePoints]]
                       ) -> TapeScale | None:
    """The tape's hole spacing measured in ``frames`` (detections and their candidates); None: too few holes."""
    estimates = np.concatenate([spacing_estimates_mm(rig, d, p) for d, p in frames]) if frames else np.zeros(0)
    if not len(estimates):
        return None
    return TapeScale(float(np.median(estimates)), layout_spacing_mm(layout), len(estimates))


def check_tape_scale(scale: TapeScale | None, *, translation_unit: str, calibration: str) -> None:
    """Fail with a one-line :class:`CalibrationError` naming the fix when the tape measures implausibly."""
    if scale is None or MIN_RATIO <= scale.ratio <= MAX_RATIO:
        return
    r = scale.ratio
    measured = (f"the tape's holes measure {scale.measured_mm:.3g} mm apart with this calibration, the layout's "
                f"{scale.layout_mm:.3g} mm")
    if translation_unit == "m" and 300 <= r <= 3000:
        fix = "its translations are probably in millimetres: pass --translation-unit mm"
    elif translation_unit == "mm" and 1 / 3000 <= r <= 1 / 300:
        fix = "its translations are probably in metres: pass --translation-unit m"
    else:
        fix = (f"its scale is off by about ×{r:.2g}; check the unit of its translations (--translation-unit, now "
               f"{translation_unit}), the board square size it was calibrated with, or the tape layout (--layout)")
    raise CalibrationError(f"{measured}: {fix}", path=calibration)
