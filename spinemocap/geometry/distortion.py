"""OpenCV's lens models, vectorised: radial–tangential ``(k1, k2, p1, p2, k3)`` and fisheye ``(k1..k4)``.

Points are normalised image coordinates ``(x, y) = (X/Z, Y/Z)`` with shape ``(..., 2)``.

The fisheye model is ``cv2.fisheye``'s: with ``r = ‖(x, y)‖`` and ``θ = atan r``,
``θd = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`` and the distorted point is ``(θd / r) (x, y)``.
A fisheye camera's coefficients are stored in the same 5-vector as ``(k1, k2, k3, k4, 0)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def distort_xy(x: FloatArray, y: FloatArray, k1: FloatArray, k2: FloatArray, p1: FloatArray, p2: FloatArray,
               k3: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The polynomial itself, on broadcastable arrays: ``(xd, yd, r2, radial)`` of normalised ``(x, y)``.

    Every caller (:func:`distort`, :func:`distortion_jacobian`, the stacked
    :class:`~spinemocap.geometry.projector.Projector`) evaluates it here, so all agree to the bit.
    """
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return xd, yd, r2, radial


def distortion_jacobian(x: FloatArray, y: FloatArray, k1: FloatArray, k2: FloatArray, p1: FloatArray,
                        p2: FloatArray, k3: FloatArray, r2: FloatArray,
                        radial: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(dxd/dx, dxd/dy, dyd/dy)`` of the polynomial at ``(x, y)``; ``dyd/dx = dxd/dy``.

    ``r2`` and ``radial`` are those :func:`distort_xy` returned for the same points.
    """
    dradial_dr2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    dxd_dx = radial + 2.0 * x * x * dradial_dr2 + 2.0 * p1 * y + 6.0 * p2 * x
    dxd_dy = 2.0 * x * y * dradial_dr2 + 2.0 * p1 * x + 2.0 * p2 * y
    dyd_dy = radial + 2.0 * y * y * dradial_dr2 + 6.0 * p1 * y + 2.0 * p2 * x
    return dxd_dx, dxd_dy, dyd_dy


def distort(xy: FloatArray, dist: FloatArray) -> FloatArray:
    """Apply distortion ``dist = (k1, k2, p1, p2, k3)`` to normalised points ``(..., 2)``."""
    k1, k2, p1, p2, k3 = dist
    xd, yd, _, _ = distort_xy(xy[..., 0], xy[..., 1], k1, k2, p1, p2, k3)
    return np.stack([xd, yd], axis=-1)


def _jacobian(xy: FloatArray, dist: FloatArray) -> FloatArray:
    """d distort / d xy, shape ``(..., 2, 2)``."""
    k1, k2, p1, p2, k3 = dist
    x, y = xy[..., 0], xy[..., 1]
    _, _, r2, radial = distort_xy(x, y, k1, k2, p1, p2, k3)
    dxd_dx, dxd_dy, dyd_dy = distortion_jacobian(x, y, k1, k2, p1, p2, k3, r2, radial)
    return np.stack([np.stack([dxd_dx, dxd_dy], -1), np.stack([dxd_dy, dyd_dy], -1)], -2)


def undistort(xy_distorted: FloatArray, dist: FloatArray, *, iterations: int = 20) -> FloatArray:
    """Invert :func:`distort` by Gauss–Newton, vectorised; exact to ~1e-12 for lens-like models."""
    target = np.asarray(xy_distorted, dtype=float)
    if not np.any(dist):
        return target.copy()
    xy = target.copy()
    for _ in range(iterations):
        residual = distort(xy, dist) - target  # (..., 2)
        step = np.linalg.solve(_jacobian(xy, dist), residual[..., None])[..., 0]
        xy = xy - step
        if np.nanmax(np.abs(residual), initial=0.0) < 1e-14:
            break
    return xy


# --- fisheye (cv2.fisheye) ---------------------------------------------------------------------
_SMALL_R = 1e-8


def fisheye_distort_xy(x: FloatArray, y: FloatArray, k1: FloatArray, k2: FloatArray, k3: FloatArray,
                       k4: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``(xd, yd, scale, r)`` of normalised ``(x, y)`` on broadcastable arrays; ``scale = θd / r``."""
    r = np.sqrt(x * x + y * y)
    theta = np.arctan(r)
    t2 = theta * theta
    theta_d = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    small = r < _SMALL_R
    scale = np.where(small, 1.0, theta_d / np.where(small, 1.0, r))
    return x * scale, y * scale, scale, r


def fisheye_jacobian(x: FloatArray, y: FloatArray, k1: FloatArray, k2: FloatArray, k3: FloatArray,
                     k4: FloatArray, scale: FloatArray, r: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(dxd/dx, dxd/dy, dyd/dy)`` of the fisheye model; ``dyd/dx = dxd/dy``.

    ``d(s·x)/dx = s + x² g`` with ``g = (ds/dr) / r``; near ``r = 0``, ``g → 2 (k1 − 1/3)``.
    """
    theta = np.arctan(r)
    t2 = theta * theta
    dtheta_d = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))  # dθd/dθ
    small = r < _SMALL_R
    rs = np.where(small, 1.0, r)
    ds_dr = (dtheta_d / (1.0 + rs * rs) - scale) / rs
    g = np.where(small, 2.0 * (k1 - 1.0 / 3.0), ds_dr / rs)
    return scale + x * x * g, x * y * g, scale + y * y * g


def fisheye_distort(xy: FloatArray, dist: FloatArray) -> FloatArray:
    """Apply fisheye coefficients ``dist = (k1, k2, k3, k4[, 0])`` to normalised points ``(..., 2)``."""
    k1, k2, k3, k4 = dist[:4]
    xd, yd, _, _ = fisheye_distort_xy(xy[..., 0], xy[..., 1], k1, k2, k3, k4)
    return np.stack([xd, yd], axis=-1)


def fisheye_undistort(xy_distorted: FloatArray, dist: FloatArray, *, iterations: int = 20) -> FloatArray:
    """Invert :func:`fisheye_distort`: solve ``θd(θ)`` for ``θ`` by Newton's method (``cv2.fisheye`` semantics).

    Points whose ``θd`` the model cannot reach within ``θ < π/2`` are NaN.
    """
    target = np.asarray(xy_distorted, dtype=float)
    k1, k2, k3, k4 = dist[:4]
    theta_d = np.sqrt(target[..., 0] ** 2 + target[..., 1] ** 2)
    theta = np.minimum(theta_d, 1.5)
    for _ in range(iterations):
        t2 = theta * theta
        f = theta * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
        df = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
        theta = theta - f / df
        if np.nanmax(np.abs(f), initial=0.0) < 1e-15:
            break
    with np.errstate(invalid="ignore"):
        bad = ~((theta >= 0) & (theta < np.pi / 2))
    small = theta_d < _SMALL_R
    factor = np.where(small, 1.0, np.tan(np.where(bad, 0.0, theta)) / np.where(small, 1.0, theta_d))
    out = target * factor[..., None]
    return np.where(bad[..., None] & ~small[..., None], np.nan, out)


def distort_model(xy: FloatArray, dist: FloatArray, fisheye: bool) -> FloatArray:
    """:func:`distort` or :func:`fisheye_distort` by the camera's model."""
    return fisheye_distort(xy, dist) if fisheye else distort(xy, dist)


def undistort_model(xy_distorted: FloatArray, dist: FloatArray, fisheye: bool) -> FloatArray:
    """:func:`undistort` or :func:`fisheye_undistort` by the camera's model."""
    return fisheye_undistort(xy_distorted, dist) if fisheye else undistort(xy_distorted, dist)
