"""Calibration error as a test condition: a rig moved and re-focused by known amounts."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from spinemocap.calibration.gauge import without_gauge_error
from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import matrix_to_rodrigues


def perturb_rig(rig: Rig, *, rotation_deg: float = 0.01, translation_mm: float = 0.5, focal_rel: float = 0.001,
                seed: int = 0, keep_gauge: bool | Sequence[str] = False) -> Rig:
    """Every camera turned by ``rotation_deg`` about a random axis, its centre moved by ``translation_mm`` in a
    random direction, and its focal lengths scaled by ``1 ± focal_rel`` (random sign); the rest unchanged.

    The defaults give about 0.3 px of reprojection error on the ``small`` rig.

    ``keep_gauge``: move the perturbed rig by the world similarity that gives it the original's gauge
    (mean camera centre, mean rotation, RMS centre spread; :mod:`spinemocap.calibration.gauge`) over
    all cameras (``True``) or the named ones, so that only the cameras' poses and focal lengths
    relative to one another are wrong, not where the world is: the error that no self-calibration can
    see (the world frame's own) is then zero over those cameras.
    """
    rng = np.random.default_rng([seed, 0xE770])
    axes = rng.normal(size=(len(rig), 3))
    turns = np.deg2rad(rotation_deg) * axes / np.linalg.norm(axes, axis=1, keepdims=True)  # (C, 3) world frame
    directions = rng.normal(size=(len(rig), 3))
    shifts = translation_mm / 1000 * directions / np.linalg.norm(directions, axis=1, keepdims=True)  # (C, 3)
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
    bad = Rig(tuple(cams))
    if keep_gauge is False:
        return bad
    return without_gauge_error(bad, rig, None if keep_gauge is True else list(keep_gauge))
