"""Frozen cameras with OpenCV distortion (radial–tangential or fisheye), and rigs of synchronised cameras.

Conventions: ``rotation_rodrigues`` and ``translation_m`` map world to camera coordinates,
``X_cam = R @ X_world + t`` (OpenCV, Anipose, Pose2Sim); pixels are ``(u, v)`` with the origin
at the centre of the top-left pixel.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from spinemocap._arrays import set_frozen
from spinemocap.geometry.distortion import (
    distort_model,
    fisheye_undistort,
    undistort,
    undistort_model,
)

FloatArray = NDArray[np.float64]


def rodrigues_to_matrix(rvec: ArrayLike) -> FloatArray:
    matrix, _ = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3, 1))
    return np.asarray(matrix, dtype=float)


def matrix_to_rodrigues(matrix: ArrayLike) -> FloatArray:
    # Not cv2.Rodrigues: it returns a zero vector for rotations below 1e-5 rad.
    return np.asarray(Rotation.from_matrix(np.asarray(matrix, dtype=float)).as_rotvec(), dtype=float)


@dataclass(frozen=True, slots=True, eq=False)
class Camera:
    """One calibrated camera.

    Parameters
    ----------
    name : str
    size_px : (2,) ints, ``(width, height)``
    matrix : (3, 3) intrinsics ``K``
    distortion : (5,) ``(k1, k2, p1, p2, k3)``; for a fisheye camera ``(k1, k2, k3, k4, 0)``
    rotation_rodrigues : (3,) world→camera rotation
    translation_m : (3,) world→camera translation in metres
    fisheye : OpenCV's fisheye model (``cv2.fisheye``, aniposelib ``FisheyeCamera``) instead of
        the radial–tangential one
    """

    name: str
    size_px: tuple[int, int]
    matrix: FloatArray
    distortion: FloatArray
    rotation_rodrigues: FloatArray
    translation_m: FloatArray
    fisheye: bool = False
    rotation: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "size_px", (int(self.size_px[0]), int(self.size_px[1])))
        set_frozen(self, "matrix", self.matrix, shape=(3, 3))
        dist = np.zeros(5)
        given = np.asarray(self.distortion, dtype=float).reshape(-1)
        if given.size not in (0, 4, 5):
            raise ValueError(f"distortion must have 4 or 5 coefficients, got {given.size}")
        dist[: given.size] = given
        object.__setattr__(self, "fisheye", bool(self.fisheye))
        if self.fisheye and dist[4] != 0:
            raise ValueError("a fisheye camera has 4 distortion coefficients (k1, k2, k3, k4)")
        set_frozen(self, "distortion", dist, shape=(5,))
        set_frozen(self, "rotation_rodrigues", self.rotation_rodrigues, shape=(3,))
        set_frozen(self, "translation_m", self.translation_m, shape=(3,))
        set_frozen(self, "rotation", rodrigues_to_matrix(self.rotation_rodrigues), shape=(3, 3))

    # --- derived quantities -------------------------------------------------------------
    @property
    def centre_m(self) -> FloatArray:
        """Camera centre in world coordinates, (3,)."""
        return -self.rotation.T @ self.translation_m

    @property
    def optical_axis(self) -> FloatArray:
        """Unit viewing direction (camera +Z) in world coordinates, (3,)."""
        return self.rotation[2].copy()

    @property
    def projection_normalised(self) -> FloatArray:
        """``[R | t]``, (3, 4): projects world points to undistorted normalised coordinates."""
        return np.hstack([self.rotation, self.translation_m[:, None]])

    # --- mapping --------------------------------------------------------------------------
    def world_to_camera(self, points_m: ArrayLike) -> FloatArray:
        """World points ``(..., 3)`` → camera coordinates ``(..., 3)``."""
        points = np.asarray(points_m, dtype=float)
        return points @ self.rotation.T + self.translation_m

    def project(self, points_m: ArrayLike) -> FloatArray:
        """World points ``(..., 3)`` → distorted pixels ``(..., 2)``; NaN behind the camera."""
        cam = self.world_to_camera(points_m)
        depth = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = cam[..., :2] / depth[..., None]
        xy = np.where((depth > 1e-9)[..., None], xy, np.nan)
        return self.normalised_to_pixels(distort_model(xy, self.distortion, self.fisheye))

    def depth_m(self, points_m: ArrayLike) -> FloatArray:
        """Depth along the optical axis of world points ``(..., 3)`` → ``(...)``."""
        return self.world_to_camera(points_m)[..., 2]

    def normalised_to_pixels(self, xy: ArrayLike) -> FloatArray:
        xy = np.asarray(xy, dtype=float)
        k = self.matrix
        u = k[0, 0] * xy[..., 0] + k[0, 1] * xy[..., 1] + k[0, 2]
        v = k[1, 1] * xy[..., 1] + k[1, 2]
        return np.stack([u, v], axis=-1)

    def pixels_to_normalised(self, pixels: ArrayLike) -> FloatArray:
        """Distorted pixels ``(..., 2)`` → distorted normalised coordinates (no undistortion)."""
        px = np.asarray(pixels, dtype=float)
        k = self.matrix
        y = (px[..., 1] - k[1, 2]) / k[1, 1]
        x = (px[..., 0] - k[0, 2] - k[0, 1] * y) / k[0, 0]
        return np.stack([x, y], axis=-1)

    def undistort_points(self, pixels: ArrayLike) -> FloatArray:
        """Distorted pixels ``(..., 2)`` → undistorted normalised coordinates ``(..., 2)``."""
        return undistort_model(self.pixels_to_normalised(pixels), self.distortion, self.fisheye)

    def undistort_pixels(self, pixels: ArrayLike) -> FloatArray:
        """Distorted pixels → ideal (undistorted) pixels of the same intrinsics."""
        return self.normalised_to_pixels(self.undistort_points(pixels))

    def rays(self, pixels: ArrayLike) -> FloatArray:
        """Unit world-frame ray directions through distorted pixels ``(..., 2)`` → ``(..., 3)``."""
        xy = self.undistort_points(pixels)
        direction_cam = np.concatenate([xy, np.ones_like(xy[..., :1])], axis=-1)
        direction = direction_cam @ self.rotation  # R^T d for row vectors
        return direction / np.linalg.norm(direction, axis=-1, keepdims=True)

    def in_image(self, pixels: ArrayLike, *, margin_px: float = 0.0) -> NDArray[np.bool_]:
        px = np.asarray(pixels, dtype=float)
        w, h = self.size_px
        with np.errstate(invalid="ignore"):
            return (
                (px[..., 0] >= -0.5 + margin_px)
                & (px[..., 0] <= w - 0.5 - margin_px)
                & (px[..., 1] >= -0.5 + margin_px)
                & (px[..., 1] <= h - 0.5 - margin_px)
            )


@dataclass(frozen=True, slots=True, eq=False)
class Rig:
    """An ordered set of synchronised cameras with unique names."""

    cameras: tuple[Camera, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        names = [c.name for c in self.cameras]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"duplicate camera names: {', '.join(duplicates)}")

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __getitem__(self, index: int) -> Camera:
        return self.cameras[index]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    def camera(self, name: str) -> Camera:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"no camera named {name!r}; cameras: {', '.join(self.names)}")

    def subset(self, names: Sequence[str]) -> Rig:
        return Rig(tuple(self.camera(n) for n in names))

    def project(self, points_m: ArrayLike) -> FloatArray:
        """World points ``(N, 3)`` → pixels in every camera ``(C, N, 2)``."""
        return np.stack([cam.project(points_m) for cam in self.cameras])

    def undistort_points(self, pixels: ArrayLike) -> FloatArray:
        """Pixels ``(C, N, 2)`` (NaN allowed) → undistorted normalised ``(C, N, 2)``.

        Every camera at once: the intrinsics and distortion coefficients broadcast per camera (one
        Gauss–Newton inversion for the whole rig, not one per camera)."""
        px = np.asarray(pixels, dtype=float)
        if px.ndim != 3 or px.shape[0] != len(self.cameras) or px.shape[2] != 2:
            raise ValueError(f"pixels must be ({len(self.cameras)}, N, 2), got {px.shape}")
        k = np.stack([cam.matrix for cam in self.cameras])[:, None]  # (C, 1, 3, 3)
        y = (px[..., 1] - k[..., 1, 2]) / k[..., 1, 1]
        x = (px[..., 0] - k[..., 0, 2] - k[..., 0, 1] * y) / k[..., 0, 0]
        xy = np.stack([x, y], axis=-1)
        distortion = np.stack([cam.distortion for cam in self.cameras]).T[:, :, None]  # (5, C, 1)
        fisheye = np.array([cam.fisheye for cam in self.cameras], dtype=bool)
        with np.errstate(invalid="ignore"):
            if not fisheye.any():
                return undistort(xy, distortion)
            if fisheye.all():
                return fisheye_undistort(xy, distortion)
            pinhole = np.where(fisheye[None, :, None], 0.0, distortion)
            return np.where(fisheye[:, None, None], fisheye_undistort(xy, distortion), undistort(xy, pinhole))

    @property
    def projections_normalised(self) -> FloatArray:
        """``[R | t]`` of every camera, (C, 3, 4)."""
        return np.stack([cam.projection_normalised for cam in self.cameras])

    @property
    def centres_m(self) -> FloatArray:
        return np.stack([cam.centre_m for cam in self.cameras])

    def triangulate(self, pixels: ArrayLike) -> FloatArray:
        """Distorted pixels ``(C, N, 2)`` with NaN for unseen → world points ``(N, 3)`` (DLT).

        Points seen by fewer than two cameras are NaN.
        """
        from spinemocap.geometry.triangulate import triangulate_dlt

        return triangulate_dlt(self.projections_normalised, self.undistort_points(pixels))

    def reprojection_error_px(self, points_m: ArrayLike, pixels: ArrayLike) -> FloatArray:
        """Pixel distance ``(C, N)`` between projected ``points_m (N, 3)`` and ``pixels (C, N, 2)``."""
        from spinemocap.geometry.triangulate import reprojection_error_px

        return reprojection_error_px(self.project(points_m), np.asarray(pixels, dtype=float))
