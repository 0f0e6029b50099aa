"""Accuracy of tracked dots against ground truth (mm), as the paper reports it and more."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import TrackFileError
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.track import Track
from spinemocap.types import DotStatus

VIEW_BINS: tuple[str, ...] = ("0", "1", "2", "3", "4+")


@dataclass(frozen=True, slots=True)
class ErrorStats:
    n: int
    mean_mm: float
    median_mm: float
    p95_mm: float
    max_mm: float

    @classmethod
    def of(cls, errors_mm: NDArray[np.float64]) -> ErrorStats:
        e = np.asarray(errors_mm, dtype=float)
        e = e[np.isfinite(e)]
        if e.size == 0:
            return cls(0, float("nan"), float("nan"), float("nan"), float("nan"))
        return cls(int(e.size), float(e.mean()), float(np.median(e)), float(np.percentile(e, 95)), float(e.max()))


@dataclass(frozen=True, slots=True, eq=False)
class Evaluation:
    """Errors of every estimated dot-frame against ground truth.

    errors_mm : (T, D) NaN where not estimated
    label_correct : (T, D) the estimate is nearer its own GT dot than any other (False if missing)
    known : (T, D) the ground truth exists (all True for synthetic ground truth; annotations
        cover only the dots clicked in two or more cameras); completeness counts these only
    """

    frames: NDArray[np.int64]
    errors_mm: NDArray[np.float64]
    estimated: NDArray[np.bool_]
    label_correct: NDArray[np.bool_]
    views: NDArray[np.int64]
    status: NDArray[np.int8]
    known: NDArray[np.bool_] | None = None

    @property
    def overall(self) -> ErrorStats:
        return ErrorStats.of(self.errors_mm[self.estimated])

    @property
    def completeness(self) -> float:
        known = np.ones_like(self.estimated) if self.known is None else self.known
        return float(self.estimated[known].mean()) if known.any() else float("nan")

    @property
    def label_accuracy(self) -> float:
        est = self.estimated
        return float(self.label_correct[est].mean()) if est.any() else float("nan")

    @property
    def frames_with_label_errors(self) -> int:
        return int(np.sum(np.any(self.estimated & ~self.label_correct, axis=1)))

    def by_views(self) -> dict[str, ErrorStats]:
        bins = np.minimum(self.views, 4)
        return {name: ErrorStats.of(self.errors_mm[self.estimated & (bins == k)]) for k, name in enumerate(VIEW_BINS)}

    def by_status(self) -> dict[str, ErrorStats]:
        return {s.name.lower(): ErrorStats.of(self.errors_mm[self.estimated & (self.status == s)])
                for s in DotStatus if s != DotStatus.MISSING}

    def per_frame_mean_mm(self) -> NDArray[np.float64]:
        with np.errstate(invalid="ignore"):
            e = np.where(self.estimated, self.errors_mm, np.nan)
            counts = self.estimated.sum(axis=1)
            return np.where(counts > 0, np.nansum(np.nan_to_num(e), axis=1) / np.maximum(counts, 1), np.nan)

    def to_dict(self) -> dict[str, Any]:
        def stats(s: ErrorStats) -> dict[str, Any]:
            return {"n": s.n, "mean_mm": s.mean_mm, "median_mm": s.median_mm, "p95_mm": s.p95_mm, "max_mm": s.max_mm}

        return {
            "overall": stats(self.overall),
            "completeness": self.completeness,
            "label_accuracy": self.label_accuracy,
            "frames": len(self.frames),
            "frames_with_label_errors": self.frames_with_label_errors,
            "by_views": {k: stats(v) for k, v in self.by_views().items()},
            "by_status": {k: stats(v) for k, v in self.by_status().items()},
            "per_frame_mean_mm": [None if not np.isfinite(v) else float(v) for v in self.per_frame_mean_mm()],
        }


def evaluate_positions(frames: NDArray[np.int64], positions_m: NDArray[np.float64], status: NDArray[np.int8],
                       truth_m: NDArray[np.float64], views: NDArray[np.int64]) -> Evaluation:
    """Compare estimates ``(T, D, 3)`` with ground truth ``(T, D, 3)`` of the same frames and dots.

    ``views (T, D)``: how many cameras saw each true dot centre. Ground truth may be NaN where it
    is unknown (annotations): those dot-frames are neither errors nor missing.
    """
    positions_m = np.asarray(positions_m, dtype=float)
    truth_m = np.asarray(truth_m, dtype=float)
    known = np.all(np.isfinite(truth_m), axis=-1)
    estimated = (np.asarray(status) != DotStatus.MISSING) & np.all(np.isfinite(positions_m), axis=-1) & known
    errors = np.linalg.norm(positions_m - truth_m, axis=-1) * 1000.0
    errors = np.where(estimated, errors, np.nan)
    # Label check: nearest ground-truth dot of the same frame must be the dot itself.
    distances = np.linalg.norm(positions_m[:, :, None, :] - truth_m[:, None, :, :], axis=-1)  # (T, D, D)
    distances = np.where(np.isfinite(distances), distances, np.inf)
    nearest = np.argmin(distances, axis=-1)
    label_correct = estimated & (nearest == np.arange(positions_m.shape[1])[None, :])
    return Evaluation(np.asarray(frames, dtype=np.int64), errors, estimated, label_correct,
                      np.asarray(views, dtype=np.int64), np.asarray(status, dtype=np.int8),
                      None if known.all() else known)


def format_evaluation(ev: Evaluation) -> list[str]:
    o = ev.overall
    lines = [
        f"dot-frames estimated: {ev.estimated.sum()} of {ev.estimated.size} (completeness {ev.completeness:.4f})",
        f"3D error: mean {o.mean_mm:.3f} mm, median {o.median_mm:.3f} mm, p95 {o.p95_mm:.3f} mm, max {o.max_mm:.3f} mm",
        f"label accuracy: {ev.label_accuracy:.4f} ({ev.frames_with_label_errors} of {len(ev.frames)} frames with a wrong label)",
        "",
        f"{'seen by':<10} {'n':>7} {'mean mm':>9} {'median':>8} {'p95':>8}",
    ]
    for name, s in ev.by_views().items():
        lines.append(f"{name + ' cams':<10} {s.n:>7} {s.mean_mm:>9.3f} {s.median_mm:>8.3f} {s.p95_mm:>8.3f}")
    lines.append("")
    lines.append(f"{'status':<18} {'n':>7} {'mean mm':>9} {'median':>8} {'p95':>8}")
    for name, s in ev.by_status().items():
        if s.n:
            lines.append(f"{name:<18} {s.n:>7} {s.mean_mm:>9.3f} {s.median_mm:>8.3f} {s.p95_mm:>8.3f}")
    return lines


def evaluate_track(track: Track, ground_truth_path: str | Path) -> Evaluation:
    """Evaluate a track against the ground truth of a synthetic session (or its GT folder)."""
    gt = load_ground_truth(ground_truth_path)
    if tuple(gt.labels) != tuple(track.meta.labels):
        raise TrackFileError(f"ground truth has dots {len(gt.labels)} ({gt.labels[0]}…), the track "
                             f"{len(track.meta.labels)} ({track.meta.labels[0]}…): not the same layout",
                             path=ground_truth_path)
    frames = track.frames
    if len(frames) and frames.max() >= len(gt.dots_m):
        raise TrackFileError(f"track frame {int(frames.max())} is beyond the ground truth's {len(gt.dots_m)} frames",
                             path=ground_truth_path)
    cams = [list(gt.camera_names).index(n) for n in track.rig.names if n in gt.camera_names]
    views = gt.visible[frames][:, :, cams].sum(axis=-1)
    return evaluate_positions(frames, track.positions_m, track.status, gt.dots_m[frames], views)
