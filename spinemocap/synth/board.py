"""Rendered calibration-board recordings: a ChArUco board moving in front of a preset rig.

Each frame places the board (a plane) at a known pose; every camera's image is the board's
texture warped by the exact plane-to-canvas homography onto the padded pinhole canvas of
:class:`~spinemocap.synth.imaging.DistortionMap` (supersampled ``SUPERSAMPLE``× and area-averaged),
then resampled through the camera's lens distortion and given sensor noise, as tape captures are.

Frame 0 holds the board upright at the target, facing the cameras, with its axes on the world's
(board x = world X, board y = world −Z): it is the origin board of ``calibrate board --origin wall``.
The true rig, expressed in that board's frame, is written to ``ground_truth/calibration.toml``; the
rig in the synth world to ``calibration_true.toml`` beside the recording (a recording to be
calibrated has no calibration of its own).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.calibration.board import BoardSpec
from spinemocap.errors import UsageError
from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import matrix_to_rodrigues
from spinemocap.io.atomic import write_atomic
from spinemocap.io.calibration import write_calibration
from spinemocap.synth.imaging import DistortionMap, to_sensor
from spinemocap.synth.presets import build_rig, rig_preset

FloatArray = NDArray[np.float64]
SUPERSAMPLE = 3
TARGET_M = np.array([0.0, 0.0, 1.1])
TEXTURE_PX_PER_SQUARE = 120
BACKGROUND = 0.35
MIN_FACING_COS = 0.25


@dataclass(frozen=True, slots=True, eq=False)
class BoardCaptureInfo:
    """What :func:`make_board_capture` wrote: the folder, the true rig (synth world and origin-board frame)."""

    recording_dir: Path
    rig: Rig
    rig_in_board_frame: Rig
    board: BoardSpec
    board_rotations: FloatArray  # (T, 3, 3) board → world
    board_origins_m: FloatArray  # (T, 3)
    seconds_total: float


def _texture(board: BoardSpec) -> tuple[NDArray[np.float32], float]:
    """The board image (float gray, 1 = white) and its pixel pitch in metres (pixel (0, 0) at the board corner)."""
    cv_board = board.opencv_board()
    px = TEXTURE_PX_PER_SQUARE
    size = (board.squares_x * px, board.squares_y * px)
    if board.kind == "charuco":
        image = cv_board.generateImage(size, marginSize=0, borderBits=1)
    else:
        image = ((np.add.outer(np.arange(size[1]) // px, np.arange(size[0]) // px) % 2) * 255).astype(np.uint8)
        image = 255 - image  # black top-left square, as OpenCV's boards
    return image.astype(np.float32) / 255.0, board.square_m / px


def _board_poses(n_frames: int, rng: np.random.Generator, spread_m: float) -> tuple[FloatArray, FloatArray]:
    """Board → world rotations (T, 3, 3) and the world positions of the board centre (T, 3)."""
    from scipy.spatial.transform import Rotation

    upright = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # columns: board x, y, z in world
    rotations, centres = [upright], [TARGET_M.copy()]
    for k in range(1, n_frames):
        yaw = np.deg2rad(-80 + 160 * ((k * 0.618034) % 1.0) + rng.uniform(-8, 8))  # face every camera in turn
        tilt = np.deg2rad(rng.uniform(-25, 25))
        roll = np.deg2rad(rng.uniform(-20, 20))
        turn = Rotation.from_euler("zxy", [yaw, tilt, roll]).as_matrix()
        rotations.append(turn @ upright)
        centres.append(TARGET_M + rng.uniform(-spread_m, spread_m, 3) * np.array([1.0, 0.6, 0.6]))
    return np.stack(rotations), np.stack(centres)


def render_board_view(camera: Camera, dmap: DistortionMap, texture: NDArray[np.float32], pitch_m: float,
                      rotation: FloatArray, origin_m: FloatArray) -> NDArray[np.float32] | None:
    """One camera's (H, W) float image of the board at ``rotation`` (board → world) and ``origin_m``; None if unseen."""
    rc = dmap.render_camera
    r_cb = rc.rotation @ rotation  # board → camera
    t_cb = rc.rotation @ origin_m + rc.translation_m
    normal_to_cam = -(r_cb.T @ t_cb)  # camera centre in board coordinates
    if normal_to_cam[2] >= 0:  # the printed face is the board's −z side
        return None
    view = -normal_to_cam / np.linalg.norm(normal_to_cam)
    if view[2] < MIN_FACING_COS:
        return None
    fx, fy, cx, cy = rc.intrinsics
    s = SUPERSAMPLE
    k_canvas = np.array([[fx * s, 0.0, cx * s + (s - 1) / 2], [0.0, fy * s, cy * s + (s - 1) / 2], [0, 0, 1]])
    # texture pixel (i, j) → board metres ((i + ½) p, (j + ½) p, 0) → camera → supersampled canvas
    tex_to_board = np.array([[pitch_m, 0.0, 0.5 * pitch_m], [0.0, pitch_m, 0.5 * pitch_m], [0.0, 0.0, 1.0]])
    homography = k_canvas @ np.column_stack([r_cb[:, 0], r_cb[:, 1], t_cb]) @ tex_to_board
    cw, ch = rc.size_px
    big = cv2.warpPerspective(texture, homography, (cw * s, ch * s), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=BACKGROUND)
    canvas = cv2.resize(big, (cw, ch), interpolation=cv2.INTER_AREA)
    image = dmap.colour(canvas)
    return image if image.ndim == 2 else image[..., 0]


def make_board_capture(out_dir: str | Path, *, preset: str = "small", n_frames: int = 40, seed: int = 0,
                       board: BoardSpec | None = None, spread_m: float = 0.25, noise: bool = True,
                       overwrite: bool = False) -> BoardCaptureInfo:
    """Render a board recording (``images/<cam>/<frame>.png``) of the preset's rig into ``out_dir``.

    Parameters
    ----------
    out_dir : the recording folder to create.
    preset : a rig preset (:mod:`spinemocap.synth.presets`); the rig is the one ``make_capture`` builds
        for the same preset and seed, aimed at ``TARGET_M``.
    n_frames : board poses; frame 0 is the upright origin board.
    board : the board (default: :meth:`BoardSpec.default_for` the preset's image size).
    spread_m : the board centre moves within ± this (x) and ±0.6× this (y, z) of the target.
    """
    t0 = time.perf_counter()
    if not 2 <= n_frames <= 10_000:
        raise UsageError(f"board frames must be in 2..10000, got {n_frames}")
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise UsageError(f"{out} exists and is not empty (pass overwrite=True to replace it)")
    rp = rig_preset(preset)
    rig = build_rig(rp, TARGET_M, seed=seed)
    spec = board if board is not None else BoardSpec.default_for(rp.size_px, rp.focal_px, rp.radius_m)
    texture, pitch = _texture(spec)
    rng = np.random.default_rng([seed, 0xB0A7D])
    rotations, centres = _board_poses(n_frames, rng, spread_m)
    half = np.array([spec.squares_x, spec.squares_y, 0.0]) * spec.square_m / 2
    origins = centres - np.einsum("tij,j->ti", rotations, half)  # board corner (0, 0) in world
    maps = [DistortionMap.for_camera(cam) for cam in rig]
    noise_rng = np.random.default_rng([seed, 0x5E45])
    for f in range(n_frames):
        for cam, dmap in zip(rig, maps, strict=True):
            image = render_board_view(cam, dmap, texture, pitch, rotations[f], origins[f])
            if image is None:
                image = np.full((cam.size_px[1], cam.size_px[0]), BACKGROUND, np.float32)
            rgb = to_sensor(np.repeat(image[..., None], 3, axis=2), rng=noise_rng,
                            noise_dn=rp.noise_dn if noise else 0.0, shot_noise_gain=rp.shot_noise_gain if noise else 0.0)
            ok, data = cv2.imencode(".png", rgb[..., ::-1])
            if not ok:
                raise RuntimeError("PNG encoding failed")
            path = out / "images" / cam.name / f"{f:06d}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            payload = data.tobytes()
            write_atomic(path, lambda tmp, payload=payload: tmp.write_bytes(payload))
    # the true rig in the origin board's world frame (board x, −z, −y → X, Y, Z: the upright board at frame 0)
    axes = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # board → origin-board world
    world_to_board = rotations[0].T  # world → board
    rot_w2o = axes @ world_to_board  # world → origin world
    shifted = []
    for cam in rig:
        r_new = cam.rotation @ rot_w2o.T
        t_new = cam.translation_m + cam.rotation @ origins[0]
        shifted.append(Camera(name=cam.name, size_px=cam.size_px, matrix=cam.matrix, distortion=cam.distortion,
                              rotation_rodrigues=matrix_to_rodrigues(r_new), translation_m=t_new,
                              fisheye=cam.fisheye))
    in_board = Rig(tuple(shifted))
    meta = {"generator": "spinemocap synth board", "preset": rp.name, "seed": seed, "board": spec.describe()}
    write_calibration(in_board, out / "ground_truth" / "calibration.toml", metadata=meta)
    write_calibration(rig, out / "ground_truth" / "calibration_world.toml", metadata=meta)
    return BoardCaptureInfo(recording_dir=out, rig=rig, rig_in_board_frame=in_board, board=spec,
                            board_rotations=rotations, board_origins_m=origins, seconds_total=time.perf_counter() - t0)
