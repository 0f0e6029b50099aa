"""``spinemocap compare``'s work: a track against a mesh sequence and against plane baselines.

Which dots play which role:

* mesh comparison — the *compared* dots are the track's; the tape is registered on the mesh from
  the track (``register_from="track"``), the ground truth (``"truth"``) or annotated points;
* plane baselines — the *judged* dots are the true dots when a ground truth is given, else the
  track's; keypoints come from the mesh (``--mesh``, else the ground truth's mesh), the dots
  themselves, or a keypoint file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from spinemocap.compare.mesh_compare import MeshComparison, compare_with_mesh
from spinemocap.compare.mesh_file import MeshSequence, mesh_from_ground_truth
from spinemocap.compare.planes import (
    DEFAULT_LATERAL_MM,
    PlaneBaseline,
    keypoints_from_dots,
    keypoints_from_mesh,
    plane_baseline,
)
from spinemocap.errors import InputError, UsageError
from spinemocap.evaluation.tracks import ErrorStats, Evaluation
from spinemocap.io.track import Track
from spinemocap.types import DotStatus

FloatArray = NDArray[np.float64]
KeypointChoice = Literal["auto", "mesh", "dots"]


@dataclass(frozen=True, slots=True, eq=False)
class TrackComparison:
    """What ``compare`` found: the mesh comparison, plane baselines, and the track against truth."""

    mesh: MeshComparison | None
    planes: tuple[PlaneBaseline, ...]
    truth: Evaluation | None
    mesh_source: str = ""
    judged: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"mesh": None if self.mesh is None else {"source": self.mesh_source, **self.mesh.to_dict()},
                "planes": [p.to_dict() for p in self.planes], "judged_dots": self.judged,
                "track_vs_truth": None if self.truth is None else self.truth.to_dict()}


def track_positions(track: Track) -> FloatArray:
    """The track's positions with missing dots as NaN, (T, D, 3)."""
    present = (track.status != DotStatus.MISSING)[..., None]
    return np.asarray(np.where(present, track.positions_m, np.nan))


def compare_track(track: Track, *, mesh: MeshSequence | None = None, truth_session: str | Path | None = None,
                  register_from: str = "track", register_points_m: FloatArray | None = None,
                  reference_frame: int | None = None, planes: tuple[int, ...] = (),
                  keypoints: KeypointChoice | tuple[NDArray[np.int64] | None, FloatArray] = "auto",
                  lateral_mm: float = DEFAULT_LATERAL_MM, bounded: bool = True) -> TrackComparison:
    """Run the comparisons asked for (see the module docstring).

    ``register_points_m (D, 3)`` are annotated points of ``reference_frame`` (NaN: not given);
    ``keypoints`` may be ``(frames or None, keypoints (T, L, 2, 3))`` from a keypoint file.
    """
    labels = tuple(track.meta.labels)
    frames = track.frames
    positions = track_positions(track)
    gt = None
    truth_frames = truth_dots = None
    if truth_session is not None:
        from spinemocap.evaluation.tracks import evaluate_track
        from spinemocap.io.ground_truth import load_ground_truth

        gt = load_ground_truth(truth_session)
        truth_eval = evaluate_track(track, truth_session)  # checks labels and frame range
        truth_frames = frames
        truth_dots = np.asarray(gt.dots_m[frames], dtype=float)
    else:
        truth_eval = None

    comparison = None
    if mesh is not None:
        if register_points_m is not None:
            if reference_frame is None:
                raise UsageError("annotated points need --reference-frame (the frame they were taken on)")
            reg_frames, reg_points = np.array([reference_frame]), np.asarray(register_points_m, float)[None]
            source = f"annotated points, frame {reference_frame}"
        elif register_from == "truth":
            if gt is None:
                raise UsageError("--register-from truth needs --truth SESSION")
            reg_frames, reg_points = np.arange(gt.n_frames), np.asarray(gt.dots_m, dtype=float)
            source = "ground truth"
        elif register_from == "track":
            reg_frames, reg_points = frames, positions
            source = "track"
        else:
            raise UsageError(f"--register-from must be track, truth or a CSV file, got {register_from!r}")
        comparison = compare_with_mesh(mesh, frames, positions, labels, register_frames=reg_frames,
                                       register_m=reg_points, reference_frame=reference_frame,
                                       registered_from=source)

    baselines: list[PlaneBaseline] = []
    judged = ""
    if planes:
        if truth_dots is not None and truth_frames is not None:
            judged_frames, judged_dots, judged = truth_frames, truth_dots, "ground truth"
        else:
            judged_frames, judged_dots, judged = frames, positions, "track"
        layout = track.layout
        kp_mesh = mesh if mesh is not None else (mesh_from_ground_truth(truth_session)
                                                 if truth_session is not None else None)
        for n in planes:
            kp, kp_source = _keypoints(keypoints, n, layout, kp_mesh, judged_frames, judged_dots, lateral_mm)
            baselines.append(plane_baseline(judged_frames, judged_dots, kp, keypoint_source=kp_source,
                                            bounded=bounded))
    return TrackComparison(comparison, tuple(baselines), truth_eval, "" if mesh is None else mesh.source, judged)


def _keypoints(choice: KeypointChoice | tuple[NDArray[np.int64] | None, FloatArray], n: int, layout: Any,
               mesh: MeshSequence | None, frames: NDArray[np.int64], dots: FloatArray,
               lateral_mm: float) -> tuple[FloatArray, str]:
    if isinstance(choice, tuple):
        kp_frames, kp = choice
        if kp.shape[1] != n + 1:
            raise UsageError(f"the keypoint file has {kp.shape[1]} levels ({2 * kp.shape[1]} keypoints): that is "
                             f"{kp.shape[1] - 1} planes, not {n}")
        if kp_frames is None:
            if len(kp) < int(frames.max()) + 1:
                raise InputError(f"the keypoint file has {len(kp)} frames; the dots reach frame {int(frames.max())}")
            return kp[frames], "keypoint file"
        pos = np.searchsorted(kp_frames, frames)
        ok = (pos < len(kp_frames)) & (kp_frames[np.minimum(pos, len(kp_frames) - 1)] == frames)
        out = np.full((len(frames), *kp.shape[1:]), np.nan)
        out[ok] = kp[pos[ok]]
        return out, "keypoint file"
    if choice == "dots" or (choice == "auto" and mesh is None):
        return keypoints_from_dots(dots, layout, n), "outermost dots of the keypoint rows"
    if mesh is None:
        raise UsageError("--keypoints mesh needs --mesh or --truth")
    rows = mesh.rows_of(frames)
    present = np.all(np.isfinite(dots), axis=(1, 2)) & (rows >= 0)
    if not present.any():
        raise InputError("no frame has every dot and a mesh, so keypoints cannot be placed beside the tape")
    ref = int(np.flatnonzero(present)[0])
    kp_all = keypoints_from_mesh(mesh, int(rows[ref]), dots[ref], layout, n, lateral_mm=lateral_mm)
    out = np.full((len(frames), n + 1, 2, 3), np.nan)
    out[rows >= 0] = kp_all[rows[rows >= 0]]
    return out, f"mesh, ±{lateral_mm:g} mm beside the tape"


def _stats_line(name: str, s: ErrorStats) -> str:
    return (f"{name:<34} n {s.n:>6}  mean {s.mean_mm:8.3f}  median {s.median_mm:8.3f}  p95 {s.p95_mm:8.3f}  "
            f"max {s.max_mm:8.3f} mm")


def format_comparison(result: TrackComparison, *, per_dot: bool = True) -> list[str]:
    """The report ``spinemocap compare`` prints."""
    lines: list[str] = []
    if result.mesh is not None:
        c = result.mesh
        refs = sorted({int(f) for f in c.reference_frames if f >= 0})
        offsets = c.registration.offset_norm_m * 1000.0
        lines += [f"mesh: {result.mesh_source} ({len(c.frames)} frames compared)",
                  f"tape registered from {c.registered_from} on frame(s) {', '.join(map(str, refs[:8]))}"
                  f"{' …' if len(refs) > 8 else ''}: {len(c.registration)} dots, distance to the surface "
                  f"median {np.median(offsets):.2f} mm, max {offsets.max():.2f} mm",
                  _stats_line("tracked ↔ mesh-implied dots", c.overall),
                  _stats_line("  excluding reference frames", c.excluding_reference()),
                  "mean difference tracked − mesh (x, y, z): "
                  + ", ".join(f"{v:+.3f}" for v in c.mean_difference_mm()) + " mm"]
        if per_dot:
            lines.append(f"{'dot':<8} {'n':>6} {'mean mm':>9} {'p95':>8} {'max':>8}")
            for label, s in c.per_dot().items():
                lines.append(f"{label:<8} {s.n:>6} {s.mean_mm:>9.3f} {s.p95_mm:>8.3f} {s.max_mm:>8.3f}")
        lines.append("")
    if result.planes:
        lines += [f"plane baselines (dots judged: {result.judged}; one-sided Hausdorff distance of the dots to the "
                  "planes, per frame)",
                  f"{'planes':>6} {'keypoints':>9} {'Hausdorff mean':>15} {'max':>8} {'mean dist':>10}  keypoints from"]
        for pb in result.planes:
            d = pb.to_dict()
            lines.append(f"{pb.n_planes:>6} {d['keypoints']:>9} {d['hausdorff_mean_mm']:>12.3f} mm "
                         f"{d['hausdorff_max_mm']:>8.3f} {d['mean_distance_mm']:>10.3f}  {pb.keypoint_source}")
        lines.append("")
    if result.truth is not None:
        ev = result.truth
        errors = np.where(ev.estimated, ev.errors_mm, -np.inf).max(axis=1)[ev.estimated.any(axis=1)]
        lines += [_stats_line("track vs ground truth", ev.overall),
                  f"per-frame max error (the Hausdorff analogue), mean over frames: "
                  f"{errors.mean() if errors.size else float('nan'):.3f} mm"]
    return lines
