"""Calibration error as a test condition: a rig moved and re-focused by known amounts."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from spinemocap.calibration.gauge import without_scene_gauge
from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import matrix_to_rodrigues


def perturb_rig(rig: Rig, *, rotation_deg: float = 0.01, translation_mm: float = 0.5, focal_rel: float = 0.001,
                seed: int = 0, keep_gauge_at: ArrayLike | None = None) -> Rig:
    """Every camera turned by ``rotation_deg`` about a random axis, its centre moved by ``translation_mm`` in a
    random direction, and its focal lengths scaled by ``1 ± focal_rel`` (random sign); the rest unchanged.

    The defaults give about 0.3 px of reprojection error on the ``small`` rig.

    ``keep_gauge_at (N, 3)``: points of the scene; the perturbed rig is moved by the world similarity
    that makes it triangulate their true images where they are (up to its internal error;
    :func:`~spinemocap.calibration.gauge.without_scene_gauge`), so that only the cameras relative to one
    another are wrong, not where the world is: the error no self-calibration can see is then zero.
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
    return bad if keep_gauge_at is None else without_scene_gauge(bad, rig, keep_gauge_at)
