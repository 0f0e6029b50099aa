"""Imperfect cameras: exposure integration, rolling shutter, desynchronisation, calibration error.

**Time.** Frame ``f`` of camera ``c`` is taken at ``t_c = f / rate + δ_c``: ``δ_c`` is the camera's
sub-frame offset (``desync_ms``: camera 1 is the reference, ``δ_1 = 0``; the others draw
``δ_c ~ U(0, desync)`` from the seed). With a rolling shutter of readout time ``ρ`` the rows are
exposed one after another: row ``r`` of an image ``H`` rows high is centred on
``t_c + (r / (H − 1) − ½) ρ`` (the middle row at ``t_c``). Each row integrates the scene over its
exposure window ``[centre − e/2, centre + e/2]`` (``e`` the exposure; motion blur).

**The integral.** The union of all rows' windows, of length ``L = ρ + e``, is cut into ``n`` equal
bins and the scene is rendered at every bin's middle; a row's colour is the sum of the renders
weighted by the overlap of each bin with the row's window divided by ``e`` (for ``e = 0``: the bin
holding the row's instant). ``n`` is odd (the middle render is at ``t_c`` exactly) and large enough
that no hole centre moves more than ``max_step_px`` (0.5 px) between renders: the midpoint rule
then differs from the exact box integral by less than a tenth of a pixel of smear, not a few
ghost copies. The image speed is measured per frame and camera from the ground-truth holes.

**Calibration error.** The written ``calibration.toml`` is the true rig with every camera's
rotation, translation, focal length and principal point perturbed along a random direction
(seeded), scaled per camera so that the root-mean-square distance between the true and the
written projections of the ground-truth hole centres the camera sees equals the requested
``calibration_error_px``; the written rig is then moved by the world similarity that makes it
triangulate the true images of the tape's holes where they are (best similarity over the holes; the
scene's gauge, :func:`spinemocap.calibration.gauge.scene_gauge`), which takes away part of each
camera's error (more of a camera whose perturbation happened to be mostly a move of the whole
scene), and all perturbations are scaled by one factor until the RMS over the cameras is the requested
error (the per-camera values are in the ground truth). The error is then the cameras' *internal* error — their poses and intrinsics relative to one another,
what a reprojection error measures and a refinement from the tape can remove — and the world frame
is exact, as it is when a calibration takes its world frame from a board on the floor (see
:mod:`spinemocap.calibration.gauge`; the error of that board's pose is one similarity of the whole
world, a separate error no camera sees). What a calibration tool would report is smaller, since part of such an
error is absorbed by the 3D points: :func:`triangulation_residual_px` triangulates the true image
positions with the written rig and reprojects them (the "reprojection error" of Anipose or
Pose2Sim), and both figures are stated in the ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import UsageError
from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import matrix_to_rodrigues, rodrigues_to_matrix

FloatArray = NDArray[np.float64]
MAX_STEP_PX = 0.5


def camera_time_offsets_s(n_cams: int, desync_ms: float, *, seed: int) -> FloatArray:
    """Sub-frame time offsets ``δ_c`` (C,) in seconds: 0 for the first camera, ``U(0, desync)`` else."""
    if desync_ms < 0:
        raise UsageError(f"desync must be ≥ 0 ms, got {desync_ms}")
    rng = np.random.default_rng([seed, 0xDE5C])
    offsets = rng.uniform(0.0, desync_ms / 1000.0, n_cams)
    offsets[0] = 0.0
    return offsets


@dataclass(frozen=True, slots=True, eq=False)
class ExposureSchedule:
    """Render times of one camera frame and how rows combine them.

    ``offsets_s (n,)``: render times relative to ``t_c``; ``row_weights (n, H)`` or ``None`` when
    every row takes the plain mean of the renders (global shutter).
    """

    offsets_s: FloatArray
    row_weights: FloatArray | None

    @property
    def n(self) -> int:
        return len(self.offsets_s)

    @property
    def middle(self) -> int:
        return self.n // 2


def exposure_schedule(*, exposure_s: float, readout_s: float, height_px: int, speed_px_s: float,
                      samples: int | None = None, max_samples: int = 64,
                      max_step_px: float = MAX_STEP_PX) -> ExposureSchedule:
    """The renders of one camera frame (see the module notes).

    ``speed_px_s``: the fastest hole's image speed; ``samples`` forces the count (else chosen so
    that holes move at most ``max_step_px`` between renders, at most ``max_samples``).
    """
    total = exposure_s + readout_s
    if total <= 0:
        return ExposureSchedule(np.zeros(1), None)
    if samples is None:
        n = int(np.ceil(total * speed_px_s / max_step_px))
        n = min(max(n, 1), max_samples)
    else:
        n = max(int(samples), 1)
    if n > 1 and n % 2 == 0:
        n += 1
    edges = np.linspace(-total / 2, total / 2, n + 1)
    mids = 0.5 * (edges[1:] + edges[:-1])
    if readout_s <= 0:
        return ExposureSchedule(mids, None)
    rows = (np.arange(height_px) / max(height_px - 1, 1) - 0.5) * readout_s  # (H,) row centre times
    if exposure_s > 0:
        lo = np.maximum(edges[:-1, None], rows[None, :] - exposure_s / 2)
        hi = np.minimum(edges[1:, None], rows[None, :] + exposure_s / 2)
        weights = np.clip(hi - lo, 0.0, None) / exposure_s  # (n, H)
    else:
        k = np.clip(np.searchsorted(edges, rows, side="right") - 1, 0, n - 1)
        weights = np.zeros((n, height_px))
        weights[k, np.arange(height_px)] = 1.0
    return ExposureSchedule(mids, weights / weights.sum(axis=0, keepdims=True))


def row_times_s(projected_px: FloatArray, *, height_px: int, readout_s: float) -> FloatArray:
    """Exposure centre of the row each image point falls on, relative to ``t_c`` (..., )."""
    v = np.clip(np.nan_to_num(np.asarray(projected_px)[..., 1]), 0, height_px - 1)
    return (v / max(height_px - 1, 1) - 0.5) * readout_s


def _perturbed(camera: Camera, direction: FloatArray, scale: float) -> Camera:
    rot_d, trans_d, focal_d, pp_d = direction[:3], direction[3:6], direction[6], direction[7:9]
    rotation = rodrigues_to_matrix(scale * rot_d) @ camera.rotation
    k = np.array(camera.matrix, dtype=float)
    k[0, 0] *= 1 + scale * focal_d
    k[1, 1] *= 1 + scale * focal_d
    k[:2, 2] += scale * pp_d
    return Camera(name=camera.name, size_px=camera.size_px, matrix=k, distortion=camera.distortion,
                  rotation_rodrigues=matrix_to_rodrigues(rotation),
                  translation_m=camera.translation_m + scale * trans_d, fisheye=camera.fisheye)


def _rms(a: FloatArray, b: FloatArray) -> float:
    d = np.linalg.norm(a - b, axis=-1)
    return float(np.sqrt(np.mean(d[np.isfinite(d)] ** 2)))


def perturb_rig(rig: Rig, points_m: list[FloatArray], error_px: float, *, seed: int,
                scene_m: FloatArray | None = None, scene_seen: NDArray[np.bool_] | None = None
                ) -> tuple[Rig, FloatArray]:
    """The rig to write: each camera perturbed so that its points ``points_m[c] (N_c, 3)`` project
    ``error_px`` (RMS) away from the true projections; with ``scene_m (N, 3)`` (seen by the cameras
    ``scene_seen (C, N)``) the rig is then moved so that it triangulates the scene where the true rig
    does (the gauge; see the module notes), which changes each camera's error, and all perturbations
    are scaled by one factor until the RMS over the cameras is ``error_px``. Returns the rig and the
    achieved RMS per camera (C,)."""
    if error_px < 0:
        raise UsageError(f"calibration error must be ≥ 0 px, got {error_px}")
    if error_px == 0:
        return rig, np.zeros(len(rig))
    from spinemocap.calibration.gauge import without_scene_gauge

    rng = np.random.default_rng([seed, 0xCA1E])
    points = [np.asarray(pts, dtype=float).reshape(-1, 3) for pts in points_m]
    directions, scales = [], []
    for cam, pts in zip(rig, points, strict=True):
        if not len(pts):
            raise UsageError(f"camera {cam.name} sees no hole: cannot size its calibration error")
        f = float(cam.matrix[0, 0])
        depth = float(np.median(cam.depth_m(pts)))
        spread = float(np.median(np.linalg.norm(cam.project(pts) - cam.matrix[:2, 2], axis=1))) + 1.0
        # one pixel's worth of each parameter, so that all of them contribute alike
        unit = np.concatenate([np.full(3, 1.0 / f), np.full(3, depth / f), [1.0 / spread], np.ones(2)])
        direction = rng.normal(size=9) * unit
        directions.append(direction)
        scales.append(error_px / max(_rms(_perturbed(cam, direction, 1.0).project(pts), cam.project(pts)), 1e-12))
    scale = np.array(scales)  # each camera's own perturbation is error_px
    written = Rig(tuple(_perturbed(cam, d, k) for cam, d, k in zip(rig, directions, scale, strict=True)))
    achieved = np.array([_rms(w.project(pts), cam.project(pts)) for w, cam, pts in zip(written, rig, points,
                                                                                       strict=True)])
    for _ in range(8 if scene_m is not None else 0):  # without the gauge: one common scale to the requested RMS
        written = Rig(tuple(_perturbed(cam, d, k) for cam, d, k in zip(rig, directions, scale, strict=True)))
        written = without_scene_gauge(written, rig, scene_m, scene_seen)
        achieved = np.array([_rms(w.project(pts), cam.project(pts)) for w, cam, pts in zip(written, rig, points,
                                                                                           strict=True)])
        overall = float(np.sqrt(np.mean(achieved ** 2)))
        if abs(overall - error_px) < 1e-4 * error_px:
            break
        scale = scale * error_px / max(overall, 1e-12)
    return written, achieved


def triangulation_residual_px(true_rig: Rig, written_rig: Rig, points_m: FloatArray,
                              seen: NDArray[np.bool_]) -> float:
    """RMS reprojection residual (px) of the true image positions of ``points_m (N, 3)``
    triangulated with ``written_rig`` (points seen by ≥ 2 cameras; ``seen (C, N)``)."""
    pixels = np.stack([cam.project(points_m) for cam in true_rig])  # (C, N, 2)
    pixels = np.where(seen[..., None], pixels, np.nan)
    use = seen.sum(axis=0) >= 2
    if not use.any():
        return float("nan")
    estimate = written_rig.triangulate(pixels[:, use])
    residual = written_rig.reprojection_error_px(estimate, pixels[:, use])  # (C, N)
    return float(np.sqrt(np.nanmean(residual[seen[:, use]] ** 2)))
