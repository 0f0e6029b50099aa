"""All cameras at once: projection of millimetre points with OpenCV distortion, and its Jacobian.

The distortion polynomials are :mod:`spinemocap.geometry.distortion`'s, evaluated on stacked arrays:
radial–tangential for every camera, and the fisheye model only where a rig has fisheye cameras
(selected per camera), so an all-pinhole rig is computed exactly as before.

The fitting modules project the same few dozen points into every camera many times per frame;
this stacks the rig's parameters so one call covers all cameras (no loop over cameras).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.geometry.camera import Rig
from spinemocap.geometry.distortion import (
    distort_xy,
    distortion_jacobian,
    fisheye_distort_xy,
    fisheye_jacobian,
)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class Projector:
    """Stacked camera parameters, translations in millimetres.

    rotation : (C, 3, 3) world→camera; translation_mm : (C, 3); matrix : (C, 3, 3);
    distortion : (C, 5) ``(k1, k2, p1, p2, k3)`` (fisheye: ``(k1, k2, k3, k4, 0)``); centres_mm : (C, 3);
    size_px : (C, 2) ``(w, h)``; fisheye : (C,) bool, the camera uses the fisheye model
    """

    rotation: FloatArray
    translation_mm: FloatArray
    matrix: FloatArray
    distortion: FloatArray
    centres_mm: FloatArray
    size_px: FloatArray
    fisheye: NDArray[np.bool_]

    @classmethod
    def of(cls, rig: Rig) -> Projector:
        return cls(
            rotation=np.stack([c.rotation for c in rig]),
            translation_mm=np.stack([c.translation_m for c in rig]) * 1000.0,
            matrix=np.stack([c.matrix for c in rig]),
            distortion=np.stack([c.distortion for c in rig]),
            centres_mm=np.stack([c.centre_m for c in rig]) * 1000.0,
            size_px=np.array([c.size_px for c in rig], dtype=float),
            fisheye=np.array([c.fisheye for c in rig], dtype=bool),
        )

    @property
    def n_cams(self) -> int:
        return len(self.rotation)

    def _camera(self, points_mm: FloatArray) -> FloatArray:
        """``(..., 3)`` world → ``(C, ..., 3)`` camera coordinates."""
        pts = np.asarray(points_mm, dtype=float)
        flat = pts.reshape(-1, 3)
        cam = flat[None] @ np.swapaxes(self.rotation, 1, 2) + self.translation_mm[:, None, :]
        return cam.reshape((self.n_cams, *pts.shape))

    def _expand(self, a: FloatArray, ndim: int) -> FloatArray:
        return a.reshape(a.shape + (1,) * ndim)

    def project(self, points_mm: FloatArray) -> FloatArray:
        """World points ``(..., 3)`` mm → distorted pixels ``(C, ..., 2)``; NaN behind a camera."""
        cam = self._camera(points_mm)
        extra = cam.ndim - 2
        z = cam[..., 2]
        ok = z > 1e-6
        zs = np.where(ok, z, 1.0)
        x, y = cam[..., 0] / zs, cam[..., 1] / zs
        k = self.distortion
        k1, k2, p1, p2, k3 = (self._expand(k[:, i], extra) for i in range(5))
        xd, yd, _, _ = distort_xy(x, y, k1, k2, p1, p2, k3)
        if self.fisheye.any():
            fish = self._expand(self.fisheye, extra)
            fxd, fyd, _, _ = fisheye_distort_xy(x, y, k1, k2, p1, p2)  # (k1, k2, k3, k4) in the first four
            xd, yd = np.where(fish, fxd, xd), np.where(fish, fyd, yd)
        m = self.matrix
        u = self._expand(m[:, 0, 0], extra) * xd + self._expand(m[:, 0, 1], extra) * yd + self._expand(m[:, 0, 2], extra)
        v = self._expand(m[:, 1, 1], extra) * yd + self._expand(m[:, 1, 2], extra)
        px = np.stack([u, v], axis=-1)
        return np.where(ok[..., None], px, np.nan)

    def project_jacobian(self, points_mm: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Pixels ``(C, N, 2)`` of points ``(N, 3)`` and ``d px / d X`` ``(C, N, 2, 3)`` (per mm)."""
        pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
        cam = self._camera(pts)  # (C, N, 3)
        z = cam[..., 2]
        ok = z > 1e-6
        zs = np.where(ok, z, 1.0)
        x, y = cam[..., 0] / zs, cam[..., 1] / zs
        k = self.distortion[:, None, :]
        k1, k2, p1, p2, k3 = (k[..., i] for i in range(5))
        xd, yd, r2, radial = distort_xy(x, y, k1, k2, p1, p2, k3)
        dxd_dx, dxd_dy, dyd_dy = distortion_jacobian(x, y, k1, k2, p1, p2, k3, r2, radial)
        if self.fisheye.any():
            fish = self.fisheye[:, None]
            fxd, fyd, scale, r = fisheye_distort_xy(x, y, k1, k2, p1, p2)  # (k1, k2, k3, k4) in the first four
            fj = fisheye_jacobian(x, y, k1, k2, p1, p2, scale, r)
            xd, yd = np.where(fish, fxd, xd), np.where(fish, fyd, yd)
            dxd_dx, dxd_dy, dyd_dy = (np.where(fish, f, p) for f, p in zip(fj, (dxd_dx, dxd_dy, dyd_dy), strict=True))
        dyd_dx = dxd_dy
        m = self.matrix
        fx, skew, cx = m[:, 0, 0, None], m[:, 0, 1, None], m[:, 0, 2, None]
        fy, cy = m[:, 1, 1, None], m[:, 1, 2, None]
        px = np.stack([fx * xd + skew * yd + cx, fy * yd + cy], axis=-1)
        # d(u,v)/d(xd,yd) · d(xd,yd)/d(x,y): (C, N, 2, 2)
        a = np.stack([np.stack([fx * dxd_dx + skew * dyd_dx, fx * dxd_dy + skew * dyd_dy], -1),
                      np.stack([fy * dyd_dx, fy * dyd_dy], -1)], -2)
        # d(x,y)/d cam: [[1/z, 0, −x/z], [0, 1/z, −y/z]] (C, N, 2, 3), then · R
        inv = 1.0 / zs
        zero = np.zeros_like(inv)
        dxy = np.stack([np.stack([inv, zero, -x * inv], -1), np.stack([zero, inv, -y * inv], -1)], -2)
        jac = a @ dxy @ self.rotation[:, None, :, :]
        px = np.where(ok[..., None], px, np.nan)
        jac = np.where(ok[..., None, None], jac, 0.0)
        return px, jac

    def view_cosines(self, points_mm: FloatArray, normals: FloatArray) -> FloatArray:
        """Cosine between each point's normal and its direction to each camera, ``(C, ...)``."""
        to_cam = self.centres_mm.reshape((self.n_cams,) + (1,) * (np.ndim(points_mm) - 1) + (3,)) - points_mm
        to_cam = to_cam / np.maximum(np.linalg.norm(to_cam, axis=-1, keepdims=True), 1e-9)
        return np.sum(to_cam * normals, axis=-1)

    def in_image(self, px: FloatArray, margin_px: float = 0.0) -> NDArray[np.bool_]:
        """``px (C, ..., 2)`` inside each camera's image (NaN → False)."""
        size = self.size_px.reshape((self.n_cams,) + (1,) * (px.ndim - 2) + (2,))
        with np.errstate(invalid="ignore"):
            inside = (px >= -0.5 + margin_px) & (px <= size - 0.5 - margin_px)
        return np.all(inside, axis=-1)

    def depth_mm(self, points_mm: FloatArray) -> FloatArray:
        """Depth along each camera's optical axis, ``(C, ...)``."""
        return self._camera(points_mm)[..., 2]


def focal_px(projector: Projector) -> FloatArray:
    """Mean focal length per camera, (C,)."""
    return 0.5 * (projector.matrix[:, 0, 0] + projector.matrix[:, 1, 1])
