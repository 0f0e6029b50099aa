"""Refining a rig's calibration from the tape itself: bundle adjustment over tracked, labelled dots.

A track says where every labelled dot was in 3D; the session's images say where each camera saw
it. For a subset of the tracked frames the dots are detected again (with the track's detectors),
each camera's blob nearest to the tracked dot's projection is taken when it is unambiguous, and a
robust (Huber) bundle adjustment moves the cameras' extrinsics — optionally focal lengths and
principal points — and the dots' 3D positions to fit those observations. The gauge (where the
world is, how it is turned, how large it is), which the dots cannot tell, stays the original
calibration's at the tape: the refined rig is moved by the similarity that best maps the refined dots
onto the original calibration's triangulation of their refined images, so that both calibrations put
the scene in the same place and differ only in its shape (:func:`~spinemocap.calibration.gauge.scene_gauge`;
in the fit itself the cameras' mean pose and spread are held).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from spinemocap.calibration.bundle import (
    EXTRINSICS,
    FOCAL_AND_CENTRE,
    adjust_points,
    camera_rows,
    rig_from_rows,
)
from spinemocap.calibration.gauge import scene_gauge, transform_rig
from spinemocap.errors import CalibrationError
from spinemocap.geometry import Rig
from spinemocap.types import DotStatus, FrameDetections

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
MIN_OBSERVATIONS_PER_CAMERA = 30
"""Cameras that saw fewer tracked dots keep their calibration (reported with NaN errors)."""


@dataclass(frozen=True, slots=True)
class CameraRefinement:
    name: str
    n_observations: int
    before_px: float  # mean reprojection error of the tracked dots, original calibration (NaN: not refined)
    after_px: float  # after refinement (dots re-estimated too)
    moved_mm: float  # how far the camera centre moved
    turned_deg: float  # how far the camera turned


@dataclass(frozen=True, slots=True, eq=False)
class Refinement:
    rig: Rig
    cameras: tuple[CameraRefinement, ...]
    n_frames: int
    n_points: int
    n_observations: int
    free: tuple[str, ...]

    def summary(self) -> dict[str, object]:
        """A JSON-able record (stored in the track file)."""
        return {"n_frames": self.n_frames, "n_points": self.n_points, "n_observations": self.n_observations,
                "free": list(self.free),
                "cameras": [{"name": c.name, "n_observations": c.n_observations, "before_px": c.before_px,
                             "after_px": c.after_px, "moved_mm": c.moved_mm, "turned_deg": c.turned_deg}
                            for c in self.cameras]}


def match_observations(rig: Rig, positions_m: FloatArray, detections: FrameDetections, *,
                       match_px: float = 2.0, ambiguity: float = 2.0) -> tuple[IntArray, IntArray, FloatArray]:
    """``(camera, dot, pixels)`` of every camera blob matched to a tracked dot of one frame.

    A blob matches dot ``d`` in camera ``c`` when it is the blob nearest to ``d``'s projection, lies
    within ``match_px`` of it, and the next blob is at least ``ambiguity`` times as far; and ``d`` is
    the dot nearest to that blob. ``positions_m (D, 3)`` NaN for dots not tracked.
    """
    cams, dots, pixels = [], [], []
    for c, (cam, found) in enumerate(zip(rig, detections.dots, strict=True)):
        blobs = np.asarray(found.centres_px, dtype=float).reshape(-1, 2)
        ok = np.all(np.isfinite(positions_m), axis=1)
        if len(blobs) < 1 or not ok.any():
            continue
        projected = cam.project(positions_m[ok])  # (D', 2)
        ids = np.flatnonzero(ok)
        dist = np.linalg.norm(projected[:, None] - blobs[None], axis=-1)  # (D', B)
        dist = np.where(np.isfinite(dist), dist, np.inf)
        order = np.argsort(dist, axis=1)
        nearest = order[:, 0]
        d1 = dist[np.arange(len(ids)), nearest]
        d2 = dist[np.arange(len(ids)), order[:, 1]] if len(blobs) > 1 else np.full(len(ids), np.inf)
        back = np.argmin(dist, axis=0)  # nearest dot of each blob
        good = (d1 <= match_px) & (d2 >= ambiguity * np.maximum(d1, 0.25)) & (back[nearest] == np.arange(len(ids)))
        cams.append(np.full(good.sum(), c))
        dots.append(ids[good])
        pixels.append(blobs[nearest[good]])
    if not cams:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2))
    return np.concatenate(cams).astype(np.int64), np.concatenate(dots).astype(np.int64), np.concatenate(pixels)


def refine_rig(rig: Rig, positions_m: FloatArray, status: NDArray[np.int8], detections: Sequence[FrameDetections], *,
               intrinsics: bool = True, match_px: float = 2.0, f_scale_px: float = 1.0, prior_deg: float = 0.01,
               prior_mm: float = 0.5, prior_focal: float = 0.001, prior_centre_px: float = 0.1) -> Refinement:
    """Refine ``rig`` from tracked dots and the detections of the same frames.

    Parameters
    ----------
    rig : the calibration the track was made with
    positions_m : (T, D, 3) tracked dots of the frames used; status : (T, D) their :class:`DotStatus`
    detections : T frames of 2D detections (every camera), in rig order
    intrinsics : also refine focal lengths and principal points (on by default: a focal length that is
        off by 0.1 % otherwise moves the camera ~0.1 % of its distance along its axis to compensate)
    prior_deg, prior_mm, prior_focal, prior_centre_px : the original calibration's uncertainty (rotation,
        camera position, relative focal length, principal point): a weak prior that keeps what the dots
        hardly constrain (a camera's distance against its focal length) near the original
    """
    use = np.where((status == DotStatus.MEASURED)[..., None], positions_m, np.nan)  # only measured dots
    all_cam, all_point, all_px, points = [], [], [], []
    n_points = 0
    for t, found in enumerate(detections):
        cam, dot, px = match_observations(rig, use[t], found, match_px=match_px)
        if not len(cam):
            continue
        seen = np.bincount(dot, minlength=use.shape[1])
        keep = seen[dot] >= 2  # a point needs two views
        dots_used = np.unique(dot[keep])
        index = {d: n_points + i for i, d in enumerate(dots_used)}
        all_cam.append(cam[keep])
        all_point.append(np.array([index[d] for d in dot[keep]], dtype=np.int64))
        all_px.append(px[keep])
        points.append(use[t, dots_used])
        n_points += len(dots_used)
    if not points:
        raise CalibrationError("no tracked dot was matched to a detection in two cameras; nothing to refine from")
    cam_index, point_index = np.concatenate(all_cam), np.concatenate(all_point)
    pixels, points_m = np.concatenate(all_px), np.concatenate(points)
    counts = np.bincount(cam_index, minlength=len(rig))
    active = np.flatnonzero(counts >= MIN_OBSERVATIONS_PER_CAMERA)  # cameras that saw enough dots move
    if len(active) < 2:
        raise CalibrationError(f"fewer than two cameras saw {MIN_OBSERVATIONS_PER_CAMERA} tracked dots; use more "
                               "frames to refine from")
    for lacking in np.flatnonzero(counts < MIN_OBSERVATIONS_PER_CAMERA):
        log.warning("calibration refinement: camera %s saw %d tracked dots (fewer than %d); it keeps its "
                    "calibration", rig[int(lacking)].name, counts[lacking], MIN_OBSERVATIONS_PER_CAMERA)
    on = np.isin(cam_index, active)
    remap = np.full(len(rig), -1)
    remap[active] = np.arange(len(active))
    cam_index, point_index, pixels = remap[cam_index[on]], point_index[on], pixels[on]
    seen = np.bincount(point_index, minlength=len(points_m)) >= 2
    renumber = np.cumsum(seen) - 1
    keep = seen[point_index]
    cam_index, point_index, pixels = cam_index[keep], renumber[point_index[keep]], pixels[keep]
    points_m = points_m[seen]
    free = EXTRINSICS | FOCAL_AND_CENTRE if intrinsics else EXTRINSICS.copy()
    sub = rig.subset([rig[c].name for c in active])
    rows = camera_rows(sub)
    fisheye = np.array([c.fisheye for c in sub])
    focal = rows[:, 6:8].mean()
    sigma = np.r_[np.full(3, np.deg2rad(prior_deg)), np.full(3, prior_mm / 1000), np.full(2, prior_focal * focal),
                  np.full(2, prior_centre_px), np.ones(5)]
    result = adjust_points(rows, fisheye, free, points_m, cam_index, point_index, pixels, f_scale_px=f_scale_px,
                           prior_sigma=sigma)
    # the gauge at the tape: the refined rig moved so that it triangulates the scene where the original does
    # (the best similarity from the refined dots to the original calibration's triangulation of their images)
    fitted = rig_from_rows(result.rows, sub)
    seen = np.zeros((len(sub), len(points_m)), bool)
    seen[cam_index, point_index] = True
    adjusted = {c.name: c for c in transform_rig(fitted, scene_gauge(sub, fitted, result.extra, seen))}
    refined = Rig(tuple(adjusted.get(c.name, c) for c in rig))
    reports = []
    for c, (old, new) in enumerate(zip(rig, refined, strict=True)):
        if remap[c] < 0:
            reports.append(CameraRefinement(name=old.name, n_observations=int(counts[c]), before_px=float("nan"),
                                            after_px=float("nan"), moved_mm=0.0, turned_deg=0.0))
            continue
        mine = cam_index == remap[c]
        turn = np.rad2deg(np.arccos(np.clip((np.trace(new.rotation @ old.rotation.T) - 1) / 2, -1, 1)))
        reports.append(CameraRefinement(name=old.name, n_observations=int(mine.sum()),
                                        before_px=float(result.initial_px[mine].mean()),
                                        after_px=float(result.residual_px[mine].mean()),
                                        moved_mm=float(np.linalg.norm(new.centre_m - old.centre_m) * 1000),
                                        turned_deg=float(turn)))
    names = ["rotation", "translation"] + (["focal length", "principal point"] if intrinsics else [])
    log.debug("calibration refinement: %d observations of %d dots in %d frames; mean residual %.3f → %.3f px",
              len(pixels), len(points_m), len(detections), float(result.initial_px.mean()),
              float(result.residual_px.mean()))
    return Refinement(rig=refined, cameras=tuple(reports), n_frames=len(detections), n_points=len(points_m),
                      n_observations=len(pixels), free=tuple(names))


def choose_frames(frames: NDArray[np.int64], status: NDArray[np.int8], max_frames: int) -> IntArray:
    """Rows of a track to refine from: up to ``max_frames`` evenly spaced rows with measured dots."""
    rows = np.flatnonzero(np.any(status == DotStatus.MEASURED, axis=1))
    if len(rows) > max_frames:
        rows = rows[np.unique(np.linspace(0, len(rows) - 1, max_frames).round().astype(int))]
    return rows


def refine_from_session(session_path: str | Path, track_positions_m: FloatArray, track_status: NDArray[np.int8],
                        track_frames: NDArray[np.int64], config: object, *, max_frames: int = 40,
                        intrinsics: bool = True, match_px: float = 2.0,
                        progress: Callable[[int, int], None] | None = None) -> Refinement:
    """Detect the dots again in up to ``max_frames`` tracked frames of the session and refine its rig.

    ``config`` is the :class:`~spinemocap.config.TrackConfig` the track was made with (its
    detectors, cameras and calibration).
    """
    from spinemocap.config import TrackConfig
    from spinemocap.io.layout_file import resolve_layout
    from spinemocap.io.session import FrameReadError, open_session_for
    from spinemocap.plugin.registry import Registry
    from spinemocap.stages.detect import detect_frame
    from spinemocap.tracking import build_pipeline, session_tape_detector

    if not isinstance(config, TrackConfig):
        raise TypeError("config must be a TrackConfig")
    rows = choose_frames(track_frames, track_status, max_frames)
    if not len(rows):
        raise CalibrationError("the track has no frame with measured dots; nothing to refine from")
    registry = Registry.load()
    frames = [int(track_frames[r]) for r in rows]
    tape_detector, _ = session_tape_detector(Path(session_path), config, frames, registry)
    layout = resolve_layout(config.layout, rows=config.rows, layouts=registry.layouts)
    detections: list[FrameDetections] = []
    used: list[int] = []
    with open_session_for(session_path, config) as session:
        rig = session.rig
        pipeline = build_pipeline(config, rig, layout, registry, tape_detector=tape_detector)
        for i, (row, (_, images)) in enumerate(zip(rows, session.iter_frames(frames), strict=True)):
            if not isinstance(images, FrameReadError):
                detections.append(detect_frame(images, pipeline.tape_detector, pipeline.dot_detector))
                used.append(int(row))
            if progress is not None:
                progress(i + 1, len(rows))
    return refine_rig(rig, track_positions_m[used], track_status[used], detections, intrinsics=intrinsics,
                      match_px=match_px)
