"""Calibration error as a test condition: a rig moved and re-focused by known amounts."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import matrix_to_rodrigues


def perturb_rig(rig: Rig, *, rotation_deg: float = 0.01, translation_mm: float = 0.5, focal_rel: float = 0.001,
                seed: int = 0) -> Rig:
    """Every camera turned by ``rotation_deg`` about a random axis, its centre moved by ``translation_mm`` in a
    random direction, and its focal lengths scaled by ``1 ± focal_rel`` (random sign); the rest unchanged.

    The defaults give about 0.5 px of reprojection error on the ``small`` and ``paper`` rigs; twice them about 1 px.
    """
    rng = np.random.default_rng([seed, 0xE770])
    cams = []
    for cam in rig:
        axis = rng.normal(size=3)
        turn = Rotation.from_rotvec(np.deg2rad(rotation_deg) * axis / np.linalg.norm(axis)).as_matrix()
        direction = rng.normal(size=3)
        centre = cam.centre_m + translation_mm / 1000 * direction / np.linalg.norm(direction)
        rotation = turn @ cam.rotation
        matrix = cam.matrix.copy()
        matrix[[0, 1], [0, 1]] *= 1 + focal_rel * rng.choice([-1.0, 1.0])
        cams.append(Camera(name=cam.name, size_px=cam.size_px, matrix=matrix, distortion=cam.distortion,
                           rotation_rodrigues=matrix_to_rodrigues(rotation), translation_m=-rotation @ centre,
                           fisheye=cam.fisheye))
    return Rig(tuple(cams))
