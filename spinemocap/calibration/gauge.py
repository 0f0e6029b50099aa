"""A rig's gauge: where its world frame puts the scene, apart from the cameras' consistency.

Any calibration of a rig can be moved by a similarity of the world (turn, shift, scale) without
changing a single reprojection: the images fix the cameras relative to one another, not where the
world is. A calibration's world frame comes from elsewhere — a board on the floor, a chosen camera.
Its error therefore splits into the **internal** error (what reprojections see, and what a
self-calibration from the tape can remove) and the **gauge** error: one similarity of the whole
world, which no self-calibration can see.

The gauge is measured **at the scene**, not at the cameras: the similarity that best maps the true
points onto where the calibration triangulates their true images (:func:`scene_gauge`). For narrow
lenses far from a small scene, a principal point off by a fraction of a pixel, or a focal length
traded against the camera's distance, moves the triangulated scene as a whole as much as the
cameras' poses do; a gauge over the camera poses alone misses that (measured on the test bed: a rig
with its cameras' mean pose and spread exact put the tape 0.5 mm off).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from spinemocap._arrays import set_frozen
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


def fit_similarity(points_m: ArrayLike, onto_m: ArrayLike) -> Similarity:
    """The similarity that best maps ``points_m (N, 3)`` onto ``onto_m (N, 3)`` (least squares, Umeyama);
    rows with a NaN are left out."""
    a, b = np.asarray(points_m, dtype=float).reshape(-1, 3), np.asarray(onto_m, dtype=float).reshape(-1, 3)
    ok = np.all(np.isfinite(a) & np.isfinite(b), axis=1)
    a, b = a[ok], b[ok]
    if len(a) < 3:
        raise ValueError("a similarity needs at least three points")
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    u, sv, vt = np.linalg.svd((b - mb).T @ (a - ma))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    scale = float(np.trace(np.diag(sv) @ d) / np.sum((a - ma) ** 2))
    return Similarity(scale, rot, mb - scale * rot @ ma)


def scene_gauge(rig: Rig, reference: Rig, points_m: ArrayLike, seen: NDArray[np.bool_] | None = None) -> Similarity:
    """``rig``'s gauge error at the scene: the similarity from the reference's world to ``rig``'s that best
    maps the points ``points_m (N, 3)`` onto their triangulation by ``rig`` from their images in
    ``reference`` (in the cameras ``seen (C, N)``, default all; points seen by fewer than two left out).

    The identity for a rig whose error is internal only; :func:`without_scene_gauge` removes it.
    """
    pts = np.asarray(points_m, dtype=float).reshape(-1, 3)
    pixels = reference.project(pts)  # (C, N, 2)
    if seen is not None:
        pixels = np.where(np.asarray(seen, dtype=bool)[..., None], pixels, np.nan)
    use = np.sum(np.all(np.isfinite(pixels), axis=-1), axis=0) >= 2
    return fit_similarity(pts[use], rig.triangulate(pixels[:, use]))


def without_scene_gauge(rig: Rig, reference: Rig, points_m: ArrayLike, seen: NDArray[np.bool_] | None = None) -> Rig:
    """``rig`` moved so that it triangulates the scene where the reference does, up to its internal error."""
    return transform_rig(rig, scene_gauge(rig, reference, points_m, seen).inverse())
