"""Calibrating a rig from a recording of a board: intrinsics, extrinsics, bundle adjustment, world axes.

1. Board corners in every camera and frame (:class:`~spinemocap.calibration.board.BoardDetector`).
2. Intrinsics per camera from its own views (``cv2.calibrateCamera``), giving each view's board pose.
3. Extrinsics by chaining cameras that saw the board in the same frame (a maximum spanning tree of
   shared views from the reference camera).
4. A robust bundle adjustment of every camera (intrinsics, distortion, pose) and every board pose
   (:func:`~spinemocap.calibration.bundle.adjust_board`), then a second, least-squares pass without
   the observations the first pass found to be outliers.
5. World axes from the board of one frame (``origin``): ``floor`` — the board lies face up, world
   Z up out of it, X along its rows; ``wall`` — the board stands upright facing the cameras, Z up
   its columns (against the printed image's y), X along its rows; ``camera`` — the reference camera's
   frame (OpenCV axes). The origin is the board's corner (0, 0).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from spinemocap.calibration.board import BoardDetection, BoardDetector, BoardSpec
from spinemocap.calibration.bundle import N_CAM, adjust_board, rig_from_rows
from spinemocap.errors import CalibrationError
from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import matrix_to_rodrigues

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
Origin = Literal["floor", "wall", "camera"]
AXES: dict[str, FloatArray] = {  # board coordinates → world coordinates
    "floor": np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),
    "wall": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
}
MIN_VIEWS_FOR_INTRINSICS = 3
OUTLIER_PX = 1.0


@dataclass(frozen=True, slots=True)
class CameraReport:
    name: str
    n_views: int
    n_corners: int
    reprojection_px: float  # mean over the corners kept
    p95_px: float
    warning: str = ""


@dataclass(frozen=True, slots=True, eq=False)
class BoardCalibration:
    """The calibrated rig, per-camera reports, and what was observed (for overlays)."""

    rig: Rig
    cameras: tuple[CameraReport, ...]
    origin: str
    origin_frame: int
    mean_reprojection_px: float
    n_outliers: int
    detections: dict[tuple[int, int], BoardDetection] = field(repr=False)
    board_poses: dict[int, FloatArray] = field(repr=False)  # frame → (4, 4) board → world


def detect_all(read: Callable[[int, int], NDArray[np.uint8]], n_cams: int, frames: list[int], board: BoardSpec,
               progress: Callable[[int, int], None] | None = None) -> dict[tuple[int, int], BoardDetection]:
    """Board corners ``{(camera, frame): detection}`` of every image where the board was found."""
    detector = BoardDetector(board)
    found: dict[tuple[int, int], BoardDetection] = {}
    for i, f in enumerate(frames):
        for c in range(n_cams):
            detection = detector.detect(read(c, f))
            if detection is not None:
                found[(c, f)] = detection
        if progress is not None:
            progress(i + 1, len(frames))
    return found


def _pose_matrix(rvec: FloatArray, tvec: FloatArray) -> FloatArray:
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(np.ravel(rvec)).as_matrix()
    out[:3, 3] = np.ravel(tvec)
    return out


def _fisheye_intrinsics(name: str, size: tuple[int, int], views: list[BoardDetection], board: BoardSpec,
                        fix_k3: bool) -> tuple[FloatArray, FloatArray, list[FloatArray]]:
    """``cv2.fisheye.calibrate`` (``k1, k2``, and ``k3, k4`` unless ``fix_k3``), started from a
    radial–tangential fit's focal length and centre."""
    objects = [board.object_points_m[d.ids].astype(np.float64).reshape(-1, 1, 3) for d in views]
    images = [d.pixels.astype(np.float64).reshape(-1, 1, 2) for d in views]
    start = np.array([[max(size), 0.0, (size[0] - 1) / 2], [0.0, max(size), (size[1] - 1) / 2], [0.0, 0.0, 1.0]])
    try:
        _, start, _, _, _ = cv2.calibrateCamera([o.reshape(-1, 3).astype(np.float32) for o in objects],
                                                [i.reshape(-1, 1, 2).astype(np.float32) for i in images], size,
                                                start.copy(), None, flags=cv2.CALIB_USE_INTRINSIC_GUESS
                                                | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST)
    except cv2.error:
        pass
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
    if fix_k3:
        flags |= cv2.fisheye.CALIB_FIX_K3 | cv2.fisheye.CALIB_FIX_K4
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    try:
        _, matrix, dist, rvecs, tvecs = cv2.fisheye.calibrate(objects, images, size, np.asarray(start, dtype=float),
                                                              np.zeros((4, 1)), flags=flags, criteria=criteria)
    except cv2.error as exc:
        raise CalibrationError(f"camera {name!r}: the fisheye intrinsic calibration failed "
                               f"({str(exc).strip().splitlines()[-1][:120]}); record more, and more varied, board "
                               "views") from None
    if not np.all(np.isfinite(matrix)):
        raise CalibrationError(f"camera {name!r}: the fisheye intrinsic calibration did not converge")
    return (np.asarray(matrix, dtype=float), np.r_[np.asarray(dist, dtype=float).ravel()[:4], 0.0],
            [_pose_matrix(r, t) for r, t in zip(rvecs, tvecs, strict=True)])


def _intrinsics(name: str, size: tuple[int, int], views: list[BoardDetection], board: BoardSpec, fix_k3: bool
                ) -> tuple[FloatArray, FloatArray, list[FloatArray]]:
    objects = [board.object_points_m[d.ids].astype(np.float32) for d in views]
    images = [d.pixels.astype(np.float32).reshape(-1, 1, 2) for d in views]
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    _, matrix, dist, rvecs, tvecs = cv2.calibrateCamera(objects, images, size, None, None, flags=flags)
    if not np.all(np.isfinite(matrix)):
        raise CalibrationError(f"camera {name!r}: the intrinsic calibration did not converge")
    return (np.asarray(matrix, dtype=float), np.asarray(dist, dtype=float).ravel()[:5],
            [_pose_matrix(r, t) for r, t in zip(rvecs, tvecs, strict=True)])


def _spanning_tree(n_cams: int, shared: NDArray[np.int64], root: int) -> list[tuple[int, int]]:
    """Edges ``(parent, child)`` of a maximum spanning tree of shared-view counts, from ``root`` (Prim)."""
    inside = {root}
    edges: list[tuple[int, int]] = []
    while len(inside) < n_cams:
        best = max(((shared[i, j], i, j) for i in inside for j in range(n_cams) if j not in inside), default=None)
        if best is None or best[0] == 0:
            missing = sorted(set(range(n_cams)) - inside)
            raise CalibrationError(f"cameras {missing} never saw the board together with the others; record the "
                                   "board where neighbouring cameras see it at the same time")
        edges.append((best[1], best[2]))
        inside.add(best[2])
    return edges


def calibrate_board(detections: dict[tuple[int, int], BoardDetection], names: tuple[str, ...],
                    sizes_px: tuple[tuple[int, int], ...], board: BoardSpec, *, origin: Origin = "floor",
                    origin_frame: int | None = None, min_views: int = 10, fix_k3: bool = True,
                    fisheye: bool = False) -> BoardCalibration:
    """Calibrate the rig from board detections (see the module docstring).

    Parameters
    ----------
    detections : {(camera, frame): BoardDetection}
    names, sizes_px : the cameras, in the order of the detection indices
    origin : world axes: ``floor``, ``wall`` or ``camera``
    origin_frame : the frame whose board defines the world (default: the first frame with a board)
    min_views : cameras with fewer board views get a warning
    fix_k3 : keep the higher-order radial coefficients at zero: ``k3`` of the radial–tangential model,
        ``k3, k4`` of the fisheye model (fitted from views that miss the image corners they diverge there)
    fisheye : every camera has OpenCV's fisheye model (``cv2.fisheye.calibrate``, then the same bundle
        adjustment through the fisheye projection)
    """
    n_cams = len(names)
    per_cam: list[list[tuple[int, BoardDetection]]] = [[] for _ in range(n_cams)]
    for (c, f), d in sorted(detections.items()):
        per_cam[c].append((f, d))
    for c, views in enumerate(per_cam):
        if len(views) < MIN_VIEWS_FOR_INTRINSICS:
            raise CalibrationError(f"camera {names[c]!r} saw the board in {len(views)} frames; at least "
                                   f"{MIN_VIEWS_FOR_INTRINSICS} are needed (and {min_views} recommended)")
    # 2. intrinsics and per-view poses (board → camera)
    matrices, dists, view_pose = [], [], {}
    for c, views in enumerate(per_cam):
        views_c = [d for _, d in views]
        matrix, dist, poses = (_fisheye_intrinsics(names[c], sizes_px[c], views_c, board, fix_k3) if fisheye
                               else _intrinsics(names[c], sizes_px[c], views_c, board, fix_k3))
        matrices.append(matrix)
        dists.append(np.r_[dist, np.zeros(5 - len(dist))])
        for (f, _), pose in zip(views, poses, strict=True):
            view_pose[(c, f)] = pose
    # 3. extrinsics through shared frames
    frames_of = [{f for f, _ in views} for views in per_cam]
    shared = np.array([[len(frames_of[i] & frames_of[j]) if i != j else 0 for j in range(n_cams)]
                       for i in range(n_cams)])
    root = 0
    cam_from_ref = {root: np.eye(4)}  # (4, 4) reference camera → camera
    for parent, child in _spanning_tree(n_cams, shared, root):
        common = sorted(frames_of[parent] & frames_of[child],
                        key=lambda f: -min(len(detections[(parent, f)]), len(detections[(child, f)])))
        f = common[0]
        child_from_parent = view_pose[(child, f)] @ np.linalg.inv(view_pose[(parent, f)])
        cam_from_ref[child] = child_from_parent @ cam_from_ref[parent]
    frames = sorted({f for _, f in detections})
    board_in_ref = {}
    for f in frames:
        seen = [c for c in range(n_cams) if (c, f) in detections]
        best = max(seen, key=lambda c: len(detections[(c, f)]))
        board_in_ref[f] = np.linalg.inv(cam_from_ref[best]) @ view_pose[(best, f)]
    # 4. bundle adjustment
    rows = np.zeros((n_cams, N_CAM))
    for c in range(n_cams):
        rows[c, 0:3] = matrix_to_rodrigues(cam_from_ref[c][:3, :3])
        rows[c, 3:6] = cam_from_ref[c][:3, 3]
        rows[c, 6:10] = matrices[c][0, 0], matrices[c][1, 1], matrices[c][0, 2], matrices[c][1, 2]
        rows[c, 10:15] = dists[c]
    free = np.ones(N_CAM, bool)
    if fix_k3 or fisheye:  # the fisheye model has four coefficients; the fifth is always zero
        free[14] = False
    if fisheye and fix_k3:
        free[12:14] = False  # k3, k4: board views rarely reach the image corners, where only they matter
    frame_index = {f: i for i, f in enumerate(frames)}
    keys = sorted(detections)
    cam_index = np.concatenate([np.full(len(detections[k]), k[0]) for k in keys]).astype(np.int64)
    view_index = np.concatenate([np.full(len(detections[k]), frame_index[k[1]]) for k in keys]).astype(np.int64)
    board_points = np.concatenate([board.object_points_m[detections[k].ids] for k in keys])
    pixels = np.concatenate([detections[k].pixels for k in keys])
    poses = np.stack([np.r_[matrix_to_rodrigues(board_in_ref[f][:3, :3]), board_in_ref[f][:3, 3]] for f in frames])
    lens = np.full(n_cams, fisheye, bool)
    first = adjust_board(rows, lens, free, poses, cam_index, view_index, board_points, pixels, fixed_camera=root)
    keep = first.residual_px < max(OUTLIER_PX, 5 * float(np.median(first.residual_px)))
    log.debug("board calibration: robust bundle adjustment over %d corners in %d frames: mean %.3f px; %d "
              "outlying corners left out", len(pixels), len(frames), float(first.residual_px.mean()),
              int((~keep).sum()))
    second = adjust_board(first.rows, lens, free, first.extra, cam_index[keep], view_index[keep],
                          board_points[keep], pixels[keep], fixed_camera=root, loss="linear")
    # 5. world axes
    poses_ref = {f: _pose_matrix(second.extra[i, :3], second.extra[i, 3:]) for f, i in frame_index.items()}
    if origin_frame is None:
        origin_frame = frames[0]
    if origin != "camera" and origin_frame not in poses_ref:
        raise CalibrationError(f"no camera saw the board in the origin frame {origin_frame}; choose another "
                               "with --origin-frame (frames with a board: "
                               f"{', '.join(map(str, frames[:10]))}{'…' if len(frames) > 10 else ''})")
    if origin == "camera":
        world_from_ref = np.eye(4)
    else:
        board_from_ref = np.linalg.inv(poses_ref[origin_frame])
        world_from_board = np.eye(4)
        world_from_board[:3, :3] = AXES[origin]
        world_from_ref = world_from_board @ board_from_ref
    ref_from_world = np.linalg.inv(world_from_ref)
    out_rows = second.rows.copy()
    for c in range(n_cams):
        cam_from_world = _pose_matrix(out_rows[c, :3], out_rows[c, 3:6]) @ ref_from_world
        out_rows[c, 0:3] = matrix_to_rodrigues(cam_from_world[:3, :3])
        out_rows[c, 3:6] = cam_from_world[:3, 3]
    like = Rig(tuple(Camera(name=n, size_px=s, matrix=np.eye(3), distortion=np.zeros(5), rotation_rodrigues=np.zeros(3),
                            translation_m=np.zeros(3), fisheye=fisheye) for n, s in zip(names, sizes_px, strict=True)))
    rig = rig_from_rows(out_rows, like)
    kept_cam = cam_index[keep]
    reports = []
    for c in range(n_cams):
        errors = second.residual_px[kept_cam == c]
        n_views = len(per_cam[c])
        warning = (f"only {n_views} board views (at least {min_views} recommended): record the board longer in "
                   "front of this camera" if n_views < min_views else "")
        if warning:
            log.warning("camera %s: %s", names[c], warning)
        reports.append(CameraReport(name=names[c], n_views=n_views, n_corners=int(errors.size),
                                    reprojection_px=float(errors.mean()), p95_px=float(np.percentile(errors, 95)),
                                    warning=warning))
    return BoardCalibration(rig=rig, cameras=tuple(reports), origin=origin, origin_frame=int(origin_frame),
                            mean_reprojection_px=float(second.residual_px.mean()), n_outliers=int((~keep).sum()),
                            detections=detections,
                            board_poses={f: world_from_ref @ p for f, p in poses_ref.items()})


def draw_board_overlay(image: NDArray[np.uint8], camera: Camera, detection: BoardDetection, board: BoardSpec,
                       board_pose: FloatArray) -> NDArray[np.uint8]:
    """``image`` (RGB) with the detected corners (green circles) and the calibrated reprojection (red crosses)."""
    out = np.ascontiguousarray(image.copy())
    world = board.object_points_m[detection.ids] @ board_pose[:3, :3].T + board_pose[:3, 3]
    projected = camera.project(world)
    error = np.linalg.norm(projected - detection.pixels, axis=1)
    scale = max(1, round(max(out.shape[:2]) / 800))
    for (u, v), (pu, pv) in zip(detection.pixels, projected, strict=True):
        cv2.circle(out, (round(u * 16), round(v * 16)), 6 * 16 * scale, (0, 220, 0), scale, cv2.LINE_AA, 4)
        cv2.drawMarker(out, (round(pu), round(pv)), (255, 40, 40), cv2.MARKER_CROSS, 8 * scale, scale)
    cv2.putText(out, f"{camera.name}: {len(detection)} corners, mean {error.mean():.3f} px", (10, 24 * scale),
                cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, (255, 255, 0), scale, cv2.LINE_AA)
    return out
