"""Detection inside the predicted tape regions (docs/tracking.md#speed).

In temporal mode the tape of each camera lies near where it was: :class:`RegionPredictor` keeps
each camera's last tape box (the bounding box of its mask) and its last motion, and predicts the
next box — moved by that motion, grown by ``margin`` of its size and ``margin_px`` on each side.
:func:`detect_frame_in_regions` runs the tape detector inside the predicted box (its
``detect_region`` hook: the classical detector judges the crop as it would the whole image, its
noise included) and the dot detector inside the crop's mask (given the whole image, whose noise it
measures). A camera falls back to the whole image when:

* it has no prediction (the chunk's first frame, a failed frame, every ``refresh_frames``);
* the detector has no ``detect_region`` hook (or declines, e.g. without a colour model);
* the crop's mask comes within ``edge_px`` of a crop side that is not an image side (the tape may
  go on outside), or it has no holes, or fewer than ``min_dot_ratio`` of the previous frame's.

A camera that saw no tape in the previous frame searches its whole image only every
``absent_frames`` frames (and reports no tape in between): a tape enters a view gradually, so it
is found at most ``absent_frames − 1`` frames late; 1 searches every frame.

A mask well inside the crop, with the detector's margins inside it too, is the one the whole
image gives (the classical detector's components outside the box are other objects, not this
tape), so the dots are the same; only far-away false components are no longer seen.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.plugin.protocols import DotDetector, TapeDetector
from spinemocap.stages.detect import detect_image
from spinemocap.types import Dots2D, FrameDetections

Image = NDArray[np.uint8]
Box = tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive), pixels


@dataclass(frozen=True, slots=True)
class RegionParams:
    """How the tape region is predicted and when the whole image is searched instead."""

    margin: float = 0.35
    margin_px: int = 48
    refresh_frames: int = 25
    edge_px: int = 24
    min_dot_ratio: float = 0.75
    absent_frames: int = 5

    def __post_init__(self) -> None:
        if self.margin < 0 or self.margin_px < 0 or self.edge_px < 0:
            raise ValueError("RegionParams: margins must be ≥ 0")
        if self.refresh_frames < 1 or self.absent_frames < 1:
            raise ValueError("RegionParams: refresh_frames and absent_frames must be ≥ 1")


@dataclass(slots=True)
class _CameraState:
    box: Box | None = None
    motion: tuple[float, float] = (0.0, 0.0)
    n_dots: int = 0
    absent: int = -1  # frames since the camera's whole image found no tape; -1: not known to be absent


@dataclass(slots=True)
class RegionPredictor:
    """Per camera, the last tape box and its motion; :meth:`predict` gives the next search box."""

    n_cams: int
    params: RegionParams = field(default_factory=RegionParams)
    frames_since_full: int = 0
    _cams: list[_CameraState] = field(init=False)

    def __post_init__(self) -> None:
        self._cams = [_CameraState() for _ in range(self.n_cams)]

    def reset(self) -> None:
        """Forget everything (a failed frame): the next frame searches every whole image."""
        self._cams = [_CameraState() for _ in range(self.n_cams)]
        self.frames_since_full = 0

    def skip_absent(self, camera: int) -> bool:
        """Whether camera ``camera`` saw no tape lately and is not due for a whole-image search."""
        absent = self._cams[camera].absent
        return (absent >= 0 and (absent + 1) % self.params.absent_frames != 0
                and self.frames_since_full < self.params.refresh_frames)

    def predict(self, sizes_px: Sequence[tuple[int, int]]) -> list[Box | None]:
        """Search box of each camera for the next frame; None = the whole image."""
        if self.frames_since_full >= self.params.refresh_frames:
            return [None] * self.n_cams
        out: list[Box | None] = []
        p = self.params
        for state, (w, h) in zip(self._cams, sizes_px, strict=True):
            if state.box is None:
                out.append(None)
                continue
            x0, y0, x1, y1 = state.box
            dx, dy = state.motion
            gx = p.margin * (x1 - x0) + p.margin_px + abs(dx)
            gy = p.margin * (y1 - y0) + p.margin_px + abs(dy)
            box = (int(max(0, np.floor(x0 + dx - gx))), int(max(0, np.floor(y0 + dy - gy))),
                   int(min(w, np.ceil(x1 + dx + gx))), int(min(h, np.ceil(y1 + dy + gy))))
            out.append(box if box[2] > box[0] and box[3] > box[1] else None)
        return out

    def update(self, camera: int, box: Box | None, n_dots: int) -> None:
        """Record camera ``camera``'s tape box (None: not seen) and its number of holes."""
        state = self._cams[camera]
        if box is None:
            self._cams[camera] = _CameraState(absent=state.absent + 1)
            return
        if state.box is not None:
            state.motion = (0.5 * (box[0] + box[2] - state.box[0] - state.box[2]),
                            0.5 * (box[1] + box[3] - state.box[1] - state.box[3]))
        state.box = box
        state.n_dots = n_dots
        state.absent = -1

    def previous_dots(self, camera: int) -> int:
        return self._cams[camera].n_dots


def mask_box(mask: NDArray[np.bool_]) -> Box | None:
    """Bounding box ``(x0, y0, x1, y1)`` of a mask's pixels, None if it has none."""
    x, y, w, h = cv2.boundingRect(np.asarray(mask, dtype=bool).view(np.uint8))
    return None if w == 0 or h == 0 else (x, y, x + w, y + h)


def detect_frame_in_regions(images: Sequence[Image], tape_detector: TapeDetector, dot_detector: DotDetector,
                            predictor: RegionPredictor) -> tuple[FrameDetections, list[bool]]:
    """Detect every camera inside its predicted box, falling back to the whole image (module docstring).

    Returns the detections (full-size masks, full-image pixel coordinates) and, per camera,
    whether the region was used (False: the whole image was searched). Updates ``predictor``.
    """
    sizes = [(int(np.shape(im)[1]), int(np.shape(im)[0])) for im in images]
    boxes = predictor.predict(sizes)
    full_pass = all(b is None for b in boxes)
    region = getattr(tape_detector, "detect_region", None)
    dots: list[Dots2D] = []
    masks: list[NDArray[np.bool_]] = []
    used: list[bool] = []
    for c, (image, box) in enumerate(zip(images, boxes, strict=True)):
        if box is None and predictor.skip_absent(c):
            h, w = np.shape(image)[:2]
            predictor.update(c, None, 0)
            full_pass = False
            used.append(True)
            dots.append(Dots2D.empty())
            masks.append(np.zeros((h, w), dtype=bool))
            continue
        found = None
        if box is not None and region is not None:
            found = _detect_in_box(image, box, region, dot_detector, predictor.previous_dots(c), predictor.params)
        if found is None:
            mask, d = detect_image(image, tape_detector, dot_detector)
        else:
            mask, d = found
        used.append(found is not None)
        dots.append(d)
        masks.append(mask)
        predictor.update(c, mask_box(mask) if len(d) else None, len(d))
    predictor.frames_since_full = 0 if full_pass else predictor.frames_since_full + 1
    return FrameDetections(tuple(dots), tuple(masks)), used


def _detect_in_box(image: Image, box: Box, region: object, dot_detector: DotDetector, previous_dots: int,
                   p: RegionParams) -> tuple[NDArray[np.bool_], Dots2D] | None:
    array = np.asarray(image)
    h, w = array.shape[:2]
    answer = region(array, box)  # type: ignore[operator]
    if answer is None:
        return None
    crop_mask, (x0, y0, x1, y1) = answer
    crop_mask = np.asarray(crop_mask, dtype=bool)
    inner = mask_box(crop_mask)
    if inner is None:
        return None
    mx0, my0, mx1, my1 = inner
    e = p.edge_px
    if ((x0 > 0 and mx0 < e) or (y0 > 0 and my0 < e) or (x1 < w and mx1 > (x1 - x0) - e)
            or (y1 < h and my1 > (y1 - y0) - e)):
        return None  # the tape may go on outside the box
    mask = np.zeros((h, w), dtype=bool)
    mask[y0:y1, x0:x1] = crop_mask
    # the whole image with the full-size mask: the dot detector works in the mask's box anyway, and
    # measures what it needs of the whole image (its noise) as on the whole-image path
    found = dot_detector.detect(array, mask)
    if len(found) == 0 or len(found) < p.min_dot_ratio * previous_dots:
        return None
    return mask, found
