"""OpenCV's radial–tangential distortion model (k1, k2, p1, p2, k3), vectorised.

Points are normalised image coordinates ``(x, y) = (X/Z, Y/Z)`` with shape ``(..., 2)``.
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
