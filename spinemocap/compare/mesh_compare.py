"""Tracked dots against the dots a mesh sequence implies (SMPL/MoSh fits, synthetic meshes).

The tape is registered on the mesh once (:mod:`spinemocap.compare.mesh_registration`) from
points of a reference frame — the tracked dots, ground-truth dots or annotated points — and
carried to every frame through the mesh's consistent vertex ids. A dot absent on the reference
frame is registered on the nearest frame (in time) where it is present. Per dot and frame the
comparison reports ``‖x_compared − x_mesh‖`` in mm, and the signed difference vector.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap._arrays import set_frozen
from spinemocap.compare.mesh_file import MeshSequence
from spinemocap.compare.mesh_registration import (
    SurfaceRegistration,
    concatenate_registrations,
    propagate,
    register_points,
)
from spinemocap.errors import InputError
from spinemocap.evaluation.tracks import ErrorStats

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, slots=True, eq=False)
class MeshComparison:
    """Per-dot, per-frame distances between compared dots and mesh-implied dots.

    Parameters
    ----------
    labels : tuple of str, (D,)
    frames : (T,) int64
        Session frames compared (those of the compared dots that have a mesh).
    mesh_dots_m : (T, D, 3)
        Dots implied by the mesh (NaN for dots that could not be registered).
    compared_m : (T, D, 3)
        The dots compared with them (NaN where missing).
    registration : SurfaceRegistration
        One entry per registered dot (``registered_dots`` gives their indices).
    registered_dots : (R,) int64
    reference_frames : (D,) int64
        Session frame each dot was registered on (−1: never present).
    registered_from : str
        ``track``, ``truth``, a points file, …
    """

    labels: tuple[str, ...]
    frames: IntArray
    mesh_dots_m: FloatArray
    compared_m: FloatArray
    registration: SurfaceRegistration
    registered_dots: IntArray
    reference_frames: IntArray
    registered_from: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "labels", tuple(self.labels))
        d = len(self.labels)
        set_frozen(self, "frames", self.frames, dtype=np.int64, shape=(None,))
        t = len(self.frames)
        set_frozen(self, "mesh_dots_m", self.mesh_dots_m, shape=(t, d, 3))
        set_frozen(self, "compared_m", self.compared_m, shape=(t, d, 3))
        set_frozen(self, "registered_dots", self.registered_dots, dtype=np.int64, shape=(len(self.registration),))
        set_frozen(self, "reference_frames", self.reference_frames, dtype=np.int64, shape=(d,))

    @property
    def difference_mm(self) -> FloatArray:
        """``compared − mesh`` per frame and dot, (T, D, 3) mm."""
        return np.asarray((self.compared_m - self.mesh_dots_m) * 1000.0)

    @property
    def distances_mm(self) -> FloatArray:
        """(T, D) mm, NaN where either side is missing."""
        return np.asarray(np.linalg.norm(self.difference_mm, axis=-1))

    @property
    def overall(self) -> ErrorStats:
        return ErrorStats.of(self.distances_mm)

    def excluding_reference(self) -> ErrorStats:
        """Statistics over dot-frames other than each dot's own reference frame."""
        keep = self.frames[:, None] != self.reference_frames[None, :]
        return ErrorStats.of(self.distances_mm[keep])

    def per_dot(self) -> dict[str, ErrorStats]:
        e = self.distances_mm
        return {label: ErrorStats.of(e[:, k]) for k, label in enumerate(self.labels)}

    def per_frame_mean_mm(self) -> FloatArray:
        e = self.distances_mm
        n = np.isfinite(e).sum(axis=1)
        return np.where(n > 0, np.nansum(np.nan_to_num(e, nan=0.0), axis=1) / np.maximum(n, 1), np.nan)

    def mean_difference_mm(self) -> FloatArray:
        """Mean signed difference vector over all compared dot-frames, (3,) mm."""
        diff = self.difference_mm.reshape(-1, 3)
        ok = np.all(np.isfinite(diff), axis=1)
        return np.asarray(diff[ok].mean(axis=0)) if ok.any() else np.full(3, np.nan)

    def to_dict(self) -> dict[str, Any]:
        def stats(s: ErrorStats) -> dict[str, Any]:
            return {"n": s.n, "mean_mm": s.mean_mm, "median_mm": s.median_mm, "p95_mm": s.p95_mm, "max_mm": s.max_mm}

        return {
            "registered_from": self.registered_from,
            "frames": len(self.frames),
            "reference_frames": {lab: int(f) for lab, f in zip(self.labels, self.reference_frames, strict=True)},
            "registration_offset_mm": {lab: float(np.linalg.norm(self.registration.offset_local_m[i]) * 1000.0)
                                       for i, lab in zip(range(len(self.registration)),
                                                         (self.labels[k] for k in self.registered_dots),
                                                         strict=True)},
            "overall": stats(self.overall),
            "excluding_reference_frames": stats(self.excluding_reference()),
            "mean_difference_mm": [float(v) for v in self.mean_difference_mm()],
            "per_dot": {k: stats(v) for k, v in self.per_dot().items()},
            "per_frame_mean_mm": [None if not np.isfinite(v) else float(v) for v in self.per_frame_mean_mm()],
        }


def _nearest_present(present: NDArray[np.bool_], preferred: int) -> IntArray:
    """For each dot (column), the row nearest ``preferred`` where it is present, −1 if never, (D,)."""
    t = present.shape[0]
    distance = np.abs(np.arange(t) - preferred)[:, None] + np.where(present, 0, 10 * t + 10)
    rows = np.argmin(distance, axis=0)
    return np.where(present.any(axis=0), rows, -1)


def register_dots(mesh: MeshSequence, frames: IntArray, points_m: FloatArray, *,
                  reference_frame: int | None = None) -> tuple[SurfaceRegistration, IntArray, IntArray]:
    """Register dots ``points_m (N, D, 3)`` of session ``frames (N,)`` on ``mesh``.

    Each dot is registered on ``reference_frame`` if present there, else on the nearest frame
    where it is. Default reference: the earliest frame with the most dots present.

    Returns
    -------
    registration, registered_dots (R,), reference_frames (D,) (−1 where never present)
    """
    frames = np.asarray(frames, dtype=np.int64)
    points = np.asarray(points_m, dtype=float)
    rows = mesh.rows_of(frames)
    usable = rows >= 0
    if not usable.any():
        raise InputError(f"no frame of the points ({int(frames.min())}..{int(frames.max())}) has a mesh "
                         f"(meshes cover {int(mesh.frames[0])}..{int(mesh.frames[-1])})", path=mesh.source or None)
    present = np.all(np.isfinite(points), axis=-1) & usable[:, None]  # (N, D)
    if not present.any():
        raise InputError("no point to register: every dot is missing on the frames that have a mesh")
    if reference_frame is None:
        preferred = int(np.argmax(present.sum(axis=1)))
    else:
        where = np.flatnonzero(frames == reference_frame)
        if len(where) == 0 or not usable[where[0]]:
            raise InputError(f"reference frame {reference_frame} is not among the frames that have both points "
                             "and a mesh")
        preferred = int(where[0])
    chosen = _nearest_present(present, preferred)  # (D,)
    parts, dots = [], []
    for row in np.unique(chosen[chosen >= 0]):  # one registration per distinct reference frame
        members = np.flatnonzero(chosen == row)
        mesh_row = int(rows[row])
        parts.append(register_points(points[row, members], mesh.vertices_m[mesh_row], mesh.faces,
                                     reference_row=mesh_row))
        dots.append(members)
    registered = np.concatenate(dots).astype(np.int64)
    reference_frames = np.where(chosen >= 0, frames[np.maximum(chosen, 0)], -1)
    return concatenate_registrations(parts), registered, reference_frames


def compare_with_mesh(mesh: MeshSequence, frames: IntArray, compared_m: FloatArray, labels: tuple[str, ...], *,
                      register_frames: IntArray | None = None, register_m: FloatArray | None = None,
                      reference_frame: int | None = None, registered_from: str = "compared dots"
                      ) -> MeshComparison:
    """Compare dots ``compared_m (T, D, 3)`` of session ``frames (T,)`` with the mesh-implied dots.

    The tape is registered from ``register_m (N, D, 3)`` at ``register_frames (N,)`` (default:
    the compared dots themselves; see :func:`register_dots`). Frames without a mesh are dropped.
    """
    frames = np.asarray(frames, dtype=np.int64)
    compared = np.asarray(compared_m, dtype=float)
    if compared.shape != (len(frames), len(labels), 3):
        raise ValueError(f"compared_m must be ({len(frames)}, {len(labels)}, 3), got {compared.shape}")
    if register_m is None:
        register_frames, register_m = frames, compared
    registration, registered, reference_frames = register_dots(
        mesh, np.asarray(register_frames, dtype=np.int64), np.asarray(register_m, dtype=float),
        reference_frame=reference_frame)
    rows = mesh.rows_of(frames)
    keep = rows >= 0
    if not keep.any():
        raise InputError("none of the compared frames has a mesh", path=mesh.source or None)
    mesh_dots = np.full((int(keep.sum()), len(labels), 3), np.nan)
    mesh_dots[:, registered] = propagate(registration, mesh.vertices_m[rows[keep]], mesh.faces)
    return MeshComparison(labels, frames[keep], mesh_dots, compared[keep], registration, registered,
                          reference_frames, registered_from)
