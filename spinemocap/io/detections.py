"""The detections file written by ``spinemocap detect``: 2D dots (and optionally masks) per frame and camera.

One NumPy ``.npz`` archive (written atomically, read without pickles):

==================  ============  ===============================================================
entry               shape/dtype   meaning
==================  ============  ===============================================================
``meta``            uint8 bytes   UTF-8 JSON (:class:`DetectionsMeta`)
``frames``          (T,) int64    session frame index of each row
``counts``          (T, C) int64  dots found per frame and camera (cameras in ``meta.camera_names``)
``centres_px``      (N, 2)        sub-pixel hole centres, distorted pixels ``(u, v)``, concatenated
                                  in (frame, camera) order: row t, camera c holds ``counts[t, c]``
``diameter_px``     (N,)          equivalent diameters
``score``           (N,)          quality in [0, 1]
``mask_png``        (M,) uint8    optional: PNG-encoded tape masks (0/255), concatenated
``mask_offsets``    (T·C+1,)      optional: byte offsets of each (frame, camera) mask in ``mask_png``
==================  ============  ===============================================================

Read it back with :func:`read_detections`; :meth:`Detections.frame` gives a
:class:`~spinemocap.types.FrameDetections` per row.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from spinemocap.errors import InputError
from spinemocap.io._files import (
    NpzReader,
    array_bytes_bound,
    float_array,
    integer_array,
    read_bytes_limited,
)
from spinemocap.io.atomic import atomic_path
from spinemocap.types import Dots2D, FrameDetections

FORMAT_NAME: Literal["spinemocap-detections"] = "spinemocap-detections"
FORMAT_VERSION = 1
MAX_DETECTIONS_BYTES = 20_000_000_000


class DetectionsMeta(BaseModel):
    """Metadata of a detections file (the ``meta`` entry of the archive)."""

    model_config = ConfigDict(extra="forbid", title="spinemocap detections metadata")
    format: Literal["spinemocap-detections"] = FORMAT_NAME
    version: int = Field(FORMAT_VERSION, ge=1, le=FORMAT_VERSION)
    spinemocap_version: str
    session: str = Field(description="the session folder")
    camera_names: list[str] = Field(min_length=1)
    image_sizes_px: list[tuple[int, int]] = Field(description="(width, height) per camera")
    tape_detector: str
    tape_detector_options: dict[str, Any] = Field(default_factory=dict)
    dot_detector: str
    dot_detector_options: dict[str, Any] = Field(default_factory=dict)
    has_masks: bool = False
    failed: dict[str, str] = Field(default_factory=dict, description="frame index → why it could not be read")
    notes: list[str] = Field(default_factory=list, description="e.g. how a colour model was learned")


@dataclass(frozen=True, slots=True, eq=False)
class Detections:
    """A detections file in memory."""

    meta: DetectionsMeta
    frames: NDArray[np.int64]
    counts: NDArray[np.int64]
    centres_px: NDArray[np.float64]
    diameter_px: NDArray[np.float64]
    score: NDArray[np.float64]
    mask_png: NDArray[np.uint8] | None = None
    mask_offsets: NDArray[np.int64] | None = None

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def row(self, frame: int) -> int:
        """The row of session frame ``frame``."""
        hits = np.flatnonzero(self.frames == frame)
        if not len(hits):
            raise InputError(f"frame {frame} is not in the detections file")
        return int(hits[0])

    def mask(self, row: int, camera: int) -> NDArray[np.bool_] | None:
        """The tape mask of one row and camera, or None if masks were not kept."""
        if self.mask_png is None or self.mask_offsets is None:
            return None
        k = row * len(self.meta.camera_names) + camera
        data = self.mask_png[self.mask_offsets[k]: self.mask_offsets[k + 1]]
        image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise InputError(f"mask of row {row}, camera {camera} cannot be decoded")
        return np.asarray(image > 127)

    def frame(self, row: int) -> FrameDetections:
        """The detections of one row (all cameras)."""
        n_cams = len(self.meta.camera_names)
        flat = self.counts.ravel()
        start = int(flat[: row * n_cams].sum())
        dots = []
        for count in self.counts[row]:
            stop = start + int(count)
            dots.append(Dots2D(self.centres_px[start:stop], self.diameter_px[start:stop], self.score[start:stop]))
            start = stop
        masks = tuple(self.mask(row, c) for c in range(n_cams))
        return FrameDetections(tuple(dots), masks)


def encode_mask(mask: NDArray[np.bool_]) -> NDArray[np.uint8]:
    """A mask as PNG bytes (0/255)."""
    ok, buf = cv2.imencode(".png", np.asarray(mask, dtype=np.uint8) * 255)
    if not ok:
        raise ValueError("cannot encode mask")
    return np.asarray(buf, dtype=np.uint8).ravel()


def build_detections(meta: DetectionsMeta, frames: Sequence[int], detections: Sequence[FrameDetections]) -> Detections:
    """Pack per-frame detections (masks kept where present) into a :class:`Detections`."""
    n_cams = len(meta.camera_names)
    counts = np.zeros((len(frames), n_cams), dtype=np.int64)
    centres, diameters, scores, pngs = [], [], [], []
    any_mask = any(m is not None for fd in detections for m in fd.masks)
    for t, fd in enumerate(detections):
        if len(fd.dots) != n_cams:
            raise ValueError(f"row {t}: {len(fd.dots)} cameras of detections, expected {n_cams}")
        for c, dots in enumerate(fd.dots):
            counts[t, c] = len(dots)
            centres.append(dots.centres_px)
            diameters.append(dots.diameter_px)
            scores.append(dots.score)
            if any_mask:
                mask = fd.masks[c]
                w, h = meta.image_sizes_px[c]
                pngs.append(encode_mask(mask if mask is not None else np.zeros((h, w), bool)))
    mask_png = mask_offsets = None
    if any_mask:
        sizes = np.array([len(p) for p in pngs], dtype=np.int64)
        mask_offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        mask_png = np.concatenate(pngs) if pngs else np.zeros(0, np.uint8)
    meta = meta.model_copy(update={"has_masks": any_mask})
    return Detections(
        meta=meta, frames=np.asarray(frames, dtype=np.int64), counts=counts,
        centres_px=np.concatenate(centres) if centres else np.zeros((0, 2)),
        diameter_px=np.concatenate(diameters) if diameters else np.zeros(0),
        score=np.concatenate(scores) if scores else np.zeros(0),
        mask_png=mask_png, mask_offsets=mask_offsets,
    )


def write_detections(path: str | Path, detections: Detections) -> Path:
    """Write ``detections`` atomically."""
    meta = np.frombuffer(detections.meta.model_dump_json().encode("utf-8"), dtype=np.uint8)
    arrays: dict[str, np.ndarray] = {
        "meta": meta, "frames": detections.frames, "counts": detections.counts,
        "centres_px": detections.centres_px, "diameter_px": detections.diameter_px, "score": detections.score,
    }
    if detections.mask_png is not None and detections.mask_offsets is not None:
        arrays["mask_png"] = detections.mask_png
        arrays["mask_offsets"] = detections.mask_offsets
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        np.savez_compressed(handle, **arrays)  # type: ignore[arg-type]
    return Path(path)


MAX_DETECTION_FRAMES = 10_000_000


def read_detections(path: str | Path) -> Detections:
    """Read and validate a detections file; problems raise :class:`InputError` naming the file.

    Only the known entries are decompressed, each bounded by the size its shape allows.
    """
    path = Path(path)
    raw = read_bytes_limited(path, max_bytes=MAX_DETECTIONS_BYTES, error=InputError, kind="detections file")
    archive = NpzReader(raw, path=path, error=InputError, kind="detections file")
    meta = archive.meta(DetectionsMeta, max_bytes=100_000_000)
    c = len(meta.camera_names)

    def load(name: str, ndim: int, max_bytes: int) -> np.ndarray:
        array = archive.array(name, max_bytes=max_bytes)
        if array.ndim != ndim:
            raise InputError(f"missing or malformed array {name!r}", path=path)
        return array

    frames = integer_array(load("frames", 1, array_bytes_bound((MAX_DETECTION_FRAMES,))), "frames", path=path,
                           error=InputError, dtype=np.int64, low=0)
    t = len(frames)
    counts = integer_array(load("counts", 2, array_bytes_bound((t, c))), "counts", path=path, error=InputError,
                           dtype=np.int64, low=0, high=2**31)
    if counts.shape != (t, c):
        raise InputError(f"array 'counts' must have shape ({t}, {c}) with non-negative entries", path=path)
    n = int(counts.sum()) if counts.size else 0
    arrays: dict[str, Any] = {"frames": frames, "counts": counts}
    for name, want in (("centres_px", (n, 2)), ("diameter_px", (n,)), ("score", (n,))):
        array = load(name, len(want), array_bytes_bound(want))
        if array.shape != want:
            raise InputError(f"array {name!r} has shape {array.shape}, expected {want}", path=path)
        arrays[name] = float_array(array, name, path=path, error=InputError)
    if meta.has_masks:
        if not (archive.has("mask_png") and archive.has("mask_offsets")):
            raise InputError("meta.has_masks is true but mask_png/mask_offsets are missing or malformed", path=path)
        png = archive.array("mask_png", max_bytes=4 * len(raw) + array_bytes_bound((0,)))
        offsets = archive.array("mask_offsets", max_bytes=array_bytes_bound((t * c + 1,)))
        if offsets.shape != (t * c + 1,) or png.ndim != 1:
            raise InputError("meta.has_masks is true but mask_png/mask_offsets are missing or malformed", path=path)
        offsets = integer_array(offsets, "mask_offsets", path=path, error=InputError, dtype=np.int64)
        if offsets[0] != 0 or offsets[-1] != len(png) or (np.diff(offsets) < 0).any():
            raise InputError("mask_offsets do not index mask_png", path=path)
        arrays["mask_png"] = integer_array(png, "mask_png", path=path, error=InputError, dtype=np.uint8)
        arrays["mask_offsets"] = offsets
    return Detections(meta=meta, **arrays)
