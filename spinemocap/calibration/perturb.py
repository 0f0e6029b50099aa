"""Calibration error as a test condition: a rig moved and re-focused by known amounts."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import matrix_to_rodrigues


def perturb_rig(rig: Rig, *, rotation_deg: float = 0.01, translation_mm: float = 0.5, focal_rel: float = 0.001,
                seed: int = 0, relative: bool = False) -> Rig:
    """Every camera turned by ``rotation_deg`` about a random axis, its centre moved by ``translation_mm`` in a
    random direction, and its focal lengths scaled by ``1 ± focal_rel`` (random sign); the rest unchanged.

    The defaults give about 0.3 px of reprojection error on the ``small`` rig.

    ``relative``: remove the perturbations' mean over the cameras (the mean centre shift and the mean
    turn), so that only the cameras' poses relative to one another are wrong, not where the whole rig
    is: the error that no self-calibration can see (the world frame's own error) is then zero.
    """
    rng = np.random.default_rng([seed, 0xE770])
    axes = rng.normal(size=(len(rig), 3))
    turns = np.deg2rad(rotation_deg) * axes / np.linalg.norm(axes, axis=1, keepdims=True)  # (C, 3) world frame
    directions = rng.normal(size=(len(rig), 3))
    shifts = translation_mm / 1000 * directions / np.linalg.norm(directions, axis=1, keepdims=True)  # (C, 3)
    if relative:
        turns, shifts = turns - turns.mean(axis=0), shifts - shifts.mean(axis=0)
    cams = []
    for cam, rotvec, shift in zip(rig, turns, shifts, strict=True):
        turn = Rotation.from_rotvec(rotvec).as_matrix()
        centre = cam.centre_m + shift
        rotation = cam.rotation @ turn.T  # the camera turned by ``turn`` in the world frame
        matrix = cam.matrix.copy()
        matrix[[0, 1], [0, 1]] *= 1 + focal_rel * rng.choice([-1.0, 1.0])
        cams.append(Camera(name=cam.name, size_px=cam.size_px, matrix=matrix, distortion=cam.distortion,
                           rotation_rodrigues=matrix_to_rodrigues(rotation), translation_m=-rotation @ centre,
                           fisheye=cam.fisheye))
    return Rig(tuple(cams))
