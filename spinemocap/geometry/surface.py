"""Local frames on the body surface."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def tangent_basis(normals: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two unit tangents ``(N, 3)`` orthogonal to unit ``normals (N, 3)`` and to each other.

    ``e1 = n × h / |n × h|`` with ``h`` the z axis (the x axis where ``|n_z| ≥ 0.9``), ``e2 = n × e1``.
    """
    normals = np.asarray(normals, dtype=float)
    helper = np.where(np.abs(normals[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    e1 = np.cross(normals, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(normals, e1)
