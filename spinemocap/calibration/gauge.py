"""A rig's gauge: where its world frame is (mean camera pose and scale), apart from the cameras' consistency.

Any calibration of a rig can be moved by a similarity of the world (turn, shift, scale) without
changing a single reprojection: the images fix the cameras' poses relative to one another, not
where the world is. A calibration's world frame comes from somewhere else — a board on the floor, a
chosen camera. Its error therefore splits into the **internal** error (the cameras' poses and
intrinsics relative to one another, what reprojection errors see and what a self-calibration from
the tape can remove) and the **gauge** error: one similarity of the whole world, which no
self-calibration can see.

The gauge is measured by the quantities :func:`spinemocap.calibration.bundle.adjust_points` holds
(so that a refinement and this module agree): over a set of cameras, their mean centre, their mean
rotation change (the mean rotation vector of ``R_refᵀ R``, the same for every camera when the whole
rig turns) and the RMS spread of their centres about the mean.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from spinemocap._arrays import set_frozen
from spinemocap.calibration.bundle import camera_rows, rig_gauge_rows
from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import matrix_to_rodrigues

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class Similarity:
    """The world map ``X ↦ scale · rotation @ X + translation_m``."""

    scale: float
    rotation: FloatArray  # (3, 3)
    translation_m: FloatArray  # (3,)

    def __post_init__(self) -> None:
        object.__setattr__(self, "scale", float(self.scale))
        set_frozen(self, "rotation", np.asarray(self.rotation, dtype=float).reshape(3, 3))
        set_frozen(self, "translation_m", np.asarray(self.translation_m, dtype=float).reshape(3))

    @classmethod
    def identity(cls) -> Similarity:
        return cls(1.0, np.eye(3), np.zeros(3))

    def apply(self, points_m: ArrayLike) -> FloatArray:
        """``points_m (..., 3)`` mapped (NaN stays NaN)."""
        p = np.asarray(points_m, dtype=float)
        return self.scale * p @ self.rotation.T + self.translation_m

    def inverse(self) -> Similarity:
        rot = self.rotation.T
        return Similarity(1.0 / self.scale, rot, -rot @ self.translation_m / self.scale)

    @property
    def turn_deg(self) -> float:
        return float(np.rad2deg(np.linalg.norm(Rotation.from_matrix(self.rotation).as_rotvec())))

    def moved_mm(self, points_m: ArrayLike) -> float:
        """Mean distance (mm) the map moves the finite points of ``points_m (..., 3)``."""
        p = np.asarray(points_m, dtype=float).reshape(-1, 3)
        p = p[np.all(np.isfinite(p), axis=1)]
        return float(np.linalg.norm(self.apply(p) - p, axis=1).mean() * 1000) if len(p) else float("nan")


def transform_rig(rig: Rig, similarity: Similarity) -> Rig:
    """The same cameras in the world moved by ``similarity``: each sees ``similarity(X)`` where ``rig`` saw ``X``.

    ``R' = R Sᵣᵀ``, ``t' = s t − R' t_S``, intrinsics unchanged; reprojections are unchanged.
    """
    s, rot, shift = similarity.scale, similarity.rotation, similarity.translation_m
    cams = []
    for cam in rig:
        rotation = cam.rotation @ rot.T
        cams.append(Camera(name=cam.name, size_px=cam.size_px, matrix=cam.matrix, distortion=cam.distortion,
                           rotation_rodrigues=matrix_to_rodrigues(rotation),
                           translation_m=s * cam.translation_m - rotation @ shift, fisheye=cam.fisheye))
    return Rig(tuple(cams))


def gauge_similarity(rig: Rig, reference: Rig, names: Sequence[str] | None = None) -> Similarity:
    """The world similarity that gives ``rig`` the gauge of ``reference`` over the cameras ``names`` (default all).

    ``transform_rig(rig, gauge_similarity(rig, reference))`` has the reference's mean camera centre,
    mean rotation (zero mean rotation change) and RMS centre spread over those cameras; the inverse
    is ``rig``'s gauge error: the map from the reference's world to ``rig``'s.
    """
    names = list(rig.names if names is None else names)
    own, ref = rig.subset(names), camera_rows(reference.subset(names))
    ref_mean, _, ref_spread = rig_gauge_rows(ref, ref)
    spread = rig_gauge_rows(camera_rows(own), ref)[2]
    if len(names) < 2 or spread <= 0 or ref_spread <= 0:
        raise ValueError("a gauge needs at least two cameras at distinct centres")
    rot = np.eye(3)
    for _ in range(8):  # the mean rotation change is nearly linear in the turn: 2–3 steps
        change = rig_gauge_rows(camera_rows(transform_rig(own, Similarity(1.0, rot, np.zeros(3)))), ref)[1]
        if np.linalg.norm(change) < 1e-14:
            break
        rot = Rotation.from_rotvec(change).as_matrix() @ rot
    scale = ref_spread / spread
    return Similarity(scale, rot, ref_mean - scale * rot @ own.centres_m.mean(axis=0))


def without_gauge_error(rig: Rig, reference: Rig, names: Sequence[str] | None = None) -> Rig:
    """``rig`` moved into the reference's gauge (over ``names``): only its internal error is left."""
    return transform_rig(rig, gauge_similarity(rig, reference, names))
