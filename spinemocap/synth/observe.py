"""Geometric simulation without rendering: a tape on a curved back, a paper-like rig, noisy 2D dots.

For unit tests and stage benchmarks that need ground-truth correspondences quickly. Rendered
captures with images live in :mod:`spinemocap.synth`.

World frame: metres, +Z up; the back's outward normal points towards −Y, where the cameras stand
on an arc (docs/data_model.md#conventions: the back faces the cameras). Row 1 is lowest; L (x < 0) is the subject's
left, ``n × up`` with ``n`` the outward normal: (0,−1,0) × (0,0,1) = (−1,0,0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import matrix_to_rodrigues
from spinemocap.layout import TapeLayout
from spinemocap.types import Dots2D, FrameDetections

FloatArray = NDArray[np.float64]


def look_at_camera(name: str, centre_m: FloatArray, target_m: FloatArray, *, size_px: tuple[int, int],
                   focal_px: float, up: FloatArray | None = None,
                   distortion: FloatArray | None = None) -> Camera:
    """A camera at ``centre_m`` looking at ``target_m`` with image-up along world ``up`` (default +Z)."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=float)
    forward = np.asarray(target_m, float) - np.asarray(centre_m, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])  # rows: camera x, y, z in world
    w, h = size_px
    matrix = np.array([[focal_px, 0.0, (w - 1) / 2], [0.0, focal_px, (h - 1) / 2], [0.0, 0.0, 1.0]])
    return Camera(name=name, size_px=size_px, matrix=matrix,
                  distortion=np.zeros(5) if distortion is None else distortion,
                  rotation_rodrigues=matrix_to_rodrigues(rotation),
                  translation_m=-rotation @ np.asarray(centre_m, float))


def arc_rig(n_cams: int = 6, *, size_px: tuple[int, int] = (2448, 1600), focal_px: float = 3000.0,
            radius_m: float = 2.5, arc_deg: float = 180.0, height_m: float = 1.3,
            target_m: FloatArray | None = None, distortion: FloatArray | None = None) -> Rig:
    """Cameras evenly on a horizontal arc of ``arc_deg`` behind the subject (centred on −Y)."""
    target = np.array([0.0, 0.0, 1.25]) if target_m is None else np.asarray(target_m, float)
    angles = np.deg2rad(np.linspace(-arc_deg / 2, arc_deg / 2, n_cams)) if n_cams > 1 else np.zeros(1)
    cams = []
    for i, a in enumerate(angles):
        centre = np.array([radius_m * np.sin(a), -radius_m * np.cos(a), height_m])
        cams.append(look_at_camera(f"cam{i + 1}", centre, target, size_px=size_px, focal_px=focal_px,
                                   distortion=distortion))
    return Rig(tuple(cams))


@dataclass(frozen=True, slots=True, eq=False)
class TapePose:
    """Ground-truth 3D dots of a tape: positions (D, 3) and outward unit normals (D, 3)."""

    positions_m: FloatArray
    normals: FloatArray


def tape_on_back(layout: TapeLayout, *, base_m: FloatArray | None = None, bend_radius_m: float = 0.6,
                 across_radius_m: float = 0.25, twist_deg: float = 0.0, lateral_deg: float = 0.0) -> TapePose:
    """Lay ``layout`` on a doubly curved back: bent along the spine (radius ``bend_radius_m``,
    concave towards the body) and across it (radius ``across_radius_m``), its outward normal
    towards −Y, optionally twisted about and tilted sideways from the vertical axis."""
    base = np.array([0.0, 0.0, 1.05]) if base_m is None else np.asarray(base_m, float)
    x = layout.xy_m[:, 0]
    y = layout.xy_m[:, 1] - layout.xy_m[:, 1].mean()
    # Along the spine an arc of radius R in the Y-Z plane, across it an arc of radius r; both bulge
    # towards −Y (the cameras), so dots away from the middle lie deeper (+Y): a convex back.
    phi = y / bend_radius_m
    theta = x / across_radius_m
    pos = np.stack([
        across_radius_m * np.sin(theta),
        across_radius_m * (1 - np.cos(theta)) + bend_radius_m * (1 - np.cos(phi)),
        bend_radius_m * np.sin(phi),
    ], axis=1)
    normal = np.stack([np.sin(theta) * np.cos(phi), -np.cos(theta) * np.cos(phi), np.sin(phi) * np.cos(theta)], 1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    rot = _rotation_z(np.deg2rad(twist_deg)) @ _rotation_y(np.deg2rad(lateral_deg))
    return TapePose(pos @ rot.T + base, normal @ rot.T)


def _rotation_z(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation_y(a: float) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True, slots=True, eq=False)
class SimulatedObservation:
    """2D detections plus ground truth: ``truth_ids[c][k]`` is the dot index of blob k (−1 spurious)."""

    detections: FrameDetections
    truth_ids: tuple[NDArray[np.int64], ...]
    visible: NDArray[np.bool_]  # (C, D)


def observe(rig: Rig, pose: TapePose, *, dot_diameter_m: float = 0.010, noise_px: float = 0.2,
            miss_rate: float = 0.0, n_spurious: int = 0, max_view_angle_deg: float = 80.0,
            occluded: NDArray[np.bool_] | None = None, rng: np.random.Generator | None = None,
            spurious_near_tape: bool = True) -> SimulatedObservation:
    """Project the dots into every camera with Gaussian noise, random misses and spurious blobs.

    A dot is visible in a camera when it projects into the image, faces the camera within
    ``max_view_angle_deg`` and is not marked in ``occluded (C, D)``.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    projected = rig.project(pose.positions_m)  # (C, D, 2)
    dots, truth, visible_all = [], [], []
    for c, cam in enumerate(rig):
        to_cam = cam.centre_m - pose.positions_m
        to_cam /= np.linalg.norm(to_cam, axis=1, keepdims=True)
        cos_view = np.sum(to_cam * pose.normals, axis=1)
        visible = cam.in_image(projected[c], margin_px=2) & (cos_view > np.cos(np.deg2rad(max_view_angle_deg)))
        if occluded is not None:
            visible &= ~occluded[c]
        visible_all.append(visible.copy())
        keep = visible & (rng.random(len(visible)) >= miss_rate)
        ids = np.flatnonzero(keep)
        centres = projected[c, ids] + rng.normal(0, noise_px, (len(ids), 2))
        depth = cam.depth_m(pose.positions_m[ids])
        diameter = cam.matrix[0, 0] * dot_diameter_m / depth * np.clip(cos_view[ids], 0.2, 1) ** 0.5
        if n_spurious:
            if spurious_near_tape and visible.any():
                lo = projected[c, visible].min(axis=0) - 60
                hi = projected[c, visible].max(axis=0) + 60
            else:
                lo, hi = np.zeros(2), np.array(cam.size_px, float)
            extra = rng.uniform(lo, hi, (n_spurious, 2))
            centres = np.vstack([centres, extra])
            diameter = np.concatenate([diameter, np.full(n_spurious, np.median(diameter) if len(diameter) else 20.0)])
            ids = np.concatenate([ids, -np.ones(n_spurious, dtype=np.int64)])
        order = rng.permutation(len(ids))
        dots.append(Dots2D(centres[order], diameter[order], np.ones(len(ids))))
        truth.append(ids[order])
    return SimulatedObservation(FrameDetections(tuple(dots), (None,) * len(rig)), tuple(truth),
                                np.array(visible_all))
