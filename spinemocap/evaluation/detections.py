"""2D detection metrics against synthetic ground truth: mask IoU, dot precision/recall, centre error.

Matching (per camera image): detections and ground-truth holes are paired one-to-one by minimum
total distance (Hungarian assignment) among pairs closer than ``radius_px``.

* **true positive** — a detection paired with a *visible* hole (``visible[t, d, c]``: in the image,
  facing the camera, centre unoccluded);
* **false positive** — a detection paired with no visible hole. Fragments of holes whose centre
  is occluded count here: they are what a detector must reject;
* **ignored** — a detection unpaired with a visible hole but within ``radius_px`` of a hole whose
  centre is unoccluded and in the image but that faces the camera more obliquely than the ground
  truth's ``max_view_angle_deg`` (a correct detection the ground truth does not ask for);
* recall = TP / visible holes, precision = TP / (TP + FP); centre error = distance of each TP to
  the projected hole centre (``projected_px``, distorted pixels).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from spinemocap.types import FrameDetections

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def mask_iou(predicted: NDArray[np.bool_], truth: NDArray[np.bool_]) -> float:
    """Intersection over union of two ``(H, W)`` masks (1.0 when both are empty)."""
    predicted = np.asarray(predicted, dtype=bool)
    truth = np.asarray(truth, dtype=bool)
    if predicted.shape != truth.shape:
        raise ValueError(f"mask shapes differ: {predicted.shape} vs {truth.shape}")
    union = np.count_nonzero(predicted | truth)
    return 1.0 if union == 0 else np.count_nonzero(predicted & truth) / union


def match_dots(detected_px: FloatArray, truth_px: FloatArray, *,
               radius_px: float) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray]:
    """Pair detections ``(N, 2)`` with truth ``(M, 2)`` one-to-one within ``radius_px``.

    Rows of ``truth_px`` with NaN never match. Returns indices into both and the distances (K,).
    """
    detected = np.asarray(detected_px, dtype=float).reshape(-1, 2)
    truth = np.asarray(truth_px, dtype=float).reshape(-1, 2)
    empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if len(detected) == 0 or len(truth) == 0:
        return empty
    dist = np.linalg.norm(detected[:, None, :] - truth[None, :, :], axis=2)  # (N, M)
    dist = np.where(np.isfinite(dist), dist, np.inf)
    close = dist <= radius_px
    if not close.any():
        return empty
    cost = np.where(close, dist, 1e6)
    rows, cols = linear_sum_assignment(cost)
    good = close[rows, cols]
    return rows[good].astype(np.int64), cols[good].astype(np.int64), dist[rows[good], cols[good]]


@dataclass(frozen=True, slots=True, eq=False)
class Detection2DReport:
    """Detection quality over a set of camera images.

    counts : visible holes, detections, true/false positives, ignored detections
    errors_px : (TP,) centre error of every true positive
    offsets_px : (TP, 2) detection minus projected centre
    mask_iou : (images,) IoU per image with visible holes (empty when no masks were given)
    """

    n_images: int
    n_visible: int
    n_detected: int
    n_true_positive: int
    n_false_positive: int
    n_ignored: int
    errors_px: FloatArray
    offsets_px: FloatArray
    mask_iou: FloatArray

    @property
    def recall(self) -> float:
        return self.n_true_positive / self.n_visible if self.n_visible else float("nan")

    @property
    def precision(self) -> float:
        found = self.n_true_positive + self.n_false_positive
        return self.n_true_positive / found if found else float("nan")

    def error_quantile_px(self, q: float) -> float:
        return float(np.quantile(self.errors_px, q)) if len(self.errors_px) else float("nan")

    @property
    def median_error_px(self) -> float:
        return self.error_quantile_px(0.5)

    @property
    def p95_error_px(self) -> float:
        return self.error_quantile_px(0.95)

    @property
    def mean_iou(self) -> float:
        return float(np.mean(self.mask_iou)) if len(self.mask_iou) else float("nan")

    def summary(self) -> dict[str, float]:
        return {"images": self.n_images, "visible": self.n_visible, "detected": self.n_detected,
                "tp": self.n_true_positive, "fp": self.n_false_positive, "ignored": self.n_ignored,
                "recall": self.recall, "precision": self.precision, "median_px": self.median_error_px,
                "p95_px": self.p95_error_px, "mask_iou": self.mean_iou}


def evaluate_frames(detections: Sequence[FrameDetections], projected_px: FloatArray, visible: BoolArray, *,
                    candidates: BoolArray | None = None, truth_masks: Sequence[Sequence[BoolArray]] | None = None,
                    radius_px: float = 2.0) -> Detection2DReport:
    """Score detections of T frames against ground truth.

    Parameters
    ----------
    detections : T frame detections (C cameras each, ground-truth camera order)
    projected_px : (T, D, C, 2) projected hole centres
    visible : (T, D, C) holes a detector must find
    candidates : (T, D, C) holes a detection may also match without counting as a false positive
        (e.g. ``in_image & unoccluded & ~facing``); default none
    truth_masks : per frame, per camera ``(H, W)`` masks; IoU is computed for images with at least
        one visible hole whose frame kept its masks
    radius_px : matching radius
    """
    projected = np.asarray(projected_px, dtype=float)
    visible = np.asarray(visible, dtype=bool)
    t, d, c = visible.shape
    if projected.shape != (t, d, c, 2) or len(detections) != t:
        raise ValueError(f"need T={t} frames of detections and projected_px of shape {(t, d, c, 2)}")
    extra = np.zeros_like(visible) if candidates is None else np.asarray(candidates, dtype=bool) & ~visible
    n_det = tp = fp = ignored = 0
    errors: list[FloatArray] = []
    offsets: list[FloatArray] = []
    ious: list[float] = []
    for ti, frame in enumerate(detections):
        if len(frame.dots) != c:
            raise ValueError(f"frame {ti}: {len(frame.dots)} cameras of detections, ground truth has {c}")
        for ci, dots in enumerate(frame.dots):
            found = dots.centres_px
            n_det += len(found)
            vis = np.flatnonzero(visible[ti, :, ci])
            rows, cols, dist = match_dots(found, projected[ti, vis, ci], radius_px=radius_px)
            tp += len(rows)
            errors.append(dist)
            offsets.append(found[rows] - projected[ti, vis[cols], ci])
            rest = np.setdiff1d(np.arange(len(found)), rows)
            other = np.flatnonzero(extra[ti, :, ci])
            if len(rest) and len(other):
                r2, _, _ = match_dots(found[rest], projected[ti, other, ci], radius_px=radius_px)
                ignored += len(r2)
                fp += len(rest) - len(r2)
            else:
                fp += len(rest)
            if truth_masks is not None and frame.masks[ci] is not None and len(vis):
                ious.append(mask_iou(frame.masks[ci], truth_masks[ti][ci]))  # type: ignore[arg-type]
    return Detection2DReport(
        n_images=t * c, n_visible=int(visible.sum()), n_detected=n_det, n_true_positive=tp,
        n_false_positive=fp, n_ignored=ignored,
        errors_px=np.concatenate(errors) if errors else np.zeros(0),
        offsets_px=np.concatenate(offsets) if offsets else np.zeros((0, 2)),
        mask_iou=np.asarray(ious, dtype=float),
    )
