"""A track's summary as the report's first table shows it: frames, completeness, cameras, failures.

Everything comes from the track file alone (arrays and per-frame records); the per-camera numbers
come from the records' diagnostics (``blobs``, ``camera_dots``, ``camera_residual_px``), which
tracks made before they were recorded lack (then those columns are ``None``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from spinemocap.io.track import Track
from spinemocap.types import DotStatus


@dataclass(frozen=True, slots=True)
class CameraSummary:
    """One camera over the track (``None``: not recorded in this track, or no frame to say it)."""

    name: str
    holes_per_frame: float | None
    """Mean number of holes the dot detector found per frame that reached detection."""
    frames_supporting: int | None
    """Tracked frames in which the camera supports at least one dot."""
    dots_per_frame: float | None
    """Mean number of dots the camera supports per tracked frame."""
    median_residual_px: float | None
    """Median over tracked frames of the frame's median reprojection residual in this camera."""
    worst_residual_px: float | None
    """The largest of those per-frame medians."""


@dataclass(frozen=True, slots=True)
class FailureGroup:
    """Failed frames that share a reason."""

    reason: str
    frames: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class TrackSummary:
    n_frames: int
    first_frame: int | None
    last_frame: int | None
    rate_hz: float | None
    n_tracked: int
    n_failed: int
    n_dots: int
    completeness: float
    """Fraction of dot-frames with an estimate (any status but missing), over all frames."""
    status_fractions: dict[DotStatus, float]
    """Fraction of dot-frames per status (all frames); sums to 1 when there are frames."""
    median_residual_px: float | None
    median_residual_mm: float | None
    """Of measured dots, over all frames; ``None`` without measured dots."""
    cameras: tuple[CameraSummary, ...]
    failures: tuple[FailureGroup, ...]
    """Most frequent reason first."""


def _median(values: np.ndarray) -> float | None:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else None


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if len(values) else None


def _camera_summaries(track: Track) -> tuple[CameraSummary, ...]:
    names = track.rig.names
    n_cams = len(names)
    holes: list[list[int]] = [[] for _ in names]
    dots: list[list[int]] = [[] for _ in names]
    residuals: list[list[float]] = [[] for _ in names]
    recorded = False
    for record in track.meta.frames:
        blobs = record.diagnostics.get("blobs")
        if isinstance(blobs, list) and len(blobs) == n_cams:
            for c, n in enumerate(blobs):
                holes[c].append(int(n))
        if record.state != "ok":
            continue
        counts = record.diagnostics.get("camera_dots")
        medians = record.diagnostics.get("camera_residual_px")
        if isinstance(counts, list) and isinstance(medians, list) and len(counts) == len(medians) == n_cams:
            recorded = True
            for c in range(n_cams):
                dots[c].append(int(counts[c]))
                if medians[c] is not None:
                    residuals[c].append(float(medians[c]))
    out = []
    for c, name in enumerate(names):
        med = np.asarray(residuals[c], dtype=float)
        out.append(CameraSummary(
            name=name,
            holes_per_frame=_mean(holes[c]),
            frames_supporting=sum(1 for n in dots[c] if n > 0) if recorded else None,
            dots_per_frame=_mean(dots[c]) if recorded else None,
            median_residual_px=_median(med),
            worst_residual_px=float(med.max()) if med.size else None,
        ))
    return tuple(out)


def summarise_track(track: Track) -> TrackSummary:
    """The numbers of the report's summary table."""
    status = np.asarray(track.status)
    n_frames, n_dots = status.shape
    total = status.size
    fractions = {s: (float(np.sum(status == s)) / total if total else 0.0) for s in DotStatus}
    failed = track.failed_frames
    groups: dict[str, list[int]] = {}
    for record in failed:
        groups.setdefault(record.reason or "(no reason recorded)", []).append(record.frame)
    failures = tuple(FailureGroup(reason, tuple(frames))
                     for reason, frames in sorted(groups.items(), key=lambda item: (-len(item[1]), item[0])))
    measured = status == DotStatus.MEASURED
    return TrackSummary(
        n_frames=n_frames,
        first_frame=int(track.frames[0]) if n_frames else None,
        last_frame=int(track.frames[-1]) if n_frames else None,
        rate_hz=track.meta.rate_hz,
        n_tracked=n_frames - len(failed),
        n_failed=len(failed),
        n_dots=n_dots,
        completeness=1.0 - fractions[DotStatus.MISSING] if total else 0.0,
        status_fractions=fractions,
        median_residual_px=_median(np.asarray(track.residual_px)[measured]),
        median_residual_mm=_median(np.asarray(track.residual_mm)[measured]),
        cameras=_camera_summaries(track),
        failures=failures,
    )


def frame_ranges(frames: Sequence[int], *, limit: int = 12) -> str:
    """``0–5, 8, 10–12`` (runs of consecutive frames), cut after ``limit`` runs with ``… (N more)``."""
    runs: list[tuple[int, int]] = []
    for f in sorted(frames):
        if runs and f == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], f)
        else:
            runs.append((f, f))
    text = ", ".join(f"{a}" if a == b else f"{a}–{b}" for a, b in runs[:limit])
    if len(runs) > limit:
        rest = sum(b - a + 1 for a, b in runs[limit:])
        text += f", … ({rest} more)"
    return text
