"""``make_capture``: render a synthetic session folder with ground truth."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap import __version__
from spinemocap.errors import SessionError, UsageError
from spinemocap.geometry import Rig
from spinemocap.io.atomic import write_atomic, write_text_atomic
from spinemocap.io.calibration import write_calibration
from spinemocap.io.ground_truth import (
    GT_DIRNAME,
    LAYOUT_NAME,
    MASKS_DIRNAME,
    GroundTruthModel,
    visibility_counts,
    write_ground_truth,
)
from spinemocap.io.layout_file import layout_to_json, resolve_layout
from spinemocap.layout import TapeLayout
from spinemocap.synth.bodies import SceneBody, make_body
from spinemocap.synth.body import SpinePose
from spinemocap.synth.colours import parse_colour
from spinemocap.synth.imaging import DistortionMap, to_sensor
from spinemocap.synth.motion import MOTIONS, motion_poses
from spinemocap.synth.occluders import FallingBalls
from spinemocap.synth.presets import (
    OccluderPreset,
    RigPreset,
    build_rig,
    occluder_preset,
    rig_preset,
)
from spinemocap.synth.render import HOLE_BASE, ID_TAPE, SceneRenderer
from spinemocap.synth.tape import BodySurface, TapeModel

FloatArray = NDArray[np.float64]
ProgressFn = Callable[[int, int], None]
MAX_VIEW_ANGLE_DEG = 80.0
BACKGROUND_RGB = (0.09, 0.09, 0.1)
TAPE_START_M = 0.17


@dataclass(frozen=True, slots=True, eq=False)
class CaptureInfo:
    """What :func:`make_capture` wrote.

    ``visibility_table``: dot-frames seen by 0, 1, 2, 3, 4+ cameras (5,).
    ``render_s_per_frameset``: mean wall time to render and post-process one frame of all cameras.
    """

    session_dir: Path
    ground_truth_dir: Path
    preset: str
    n_frames: int
    rate_hz: float
    camera_names: tuple[str, ...]
    image_size_px: tuple[int, int]
    seed: int
    motion: str
    occluders: int
    layout: str
    visibility_table: NDArray[np.int64]
    seconds_total: float
    render_s_per_frameset: float
    rig: Rig


def _scene(body: SceneBody, pose: SpinePose, t_s: float, tape: TapeModel
           ) -> tuple[BodySurface, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    surface, bv, bn = body.frame(pose, t_s)
    tv, tn = tape.vertices(surface)
    hv, hn = tape.holes(surface)
    return surface, bv, bn, tv, tn, hv, hn


def _prepare_out(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and any(out_dir.iterdir()):
        if not overwrite:
            raise SessionError("output folder exists and is not empty (use overwrite)", path=out_dir)
        for sub in ("images", "videos", GT_DIRNAME):
            if (out_dir / sub).exists():
                shutil.rmtree(out_dir / sub)
        if (out_dir / "calibration.toml").exists():
            (out_dir / "calibration.toml").unlink()
    out_dir.mkdir(parents=True, exist_ok=True)


def _encode(image_rgb: NDArray[np.uint8], ext: str, jpeg_quality: int) -> bytes:
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if ext == ".jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(image_rgb[..., ::-1]), params)
    if not ok:  # pragma: no cover - cv2 always encodes uint8 images
        raise SessionError(f"cannot encode {ext} image")
    return buf.tobytes()


def _write_bytes(path: Path, data: bytes) -> None:
    write_atomic(path, lambda tmp: tmp.write_bytes(data))


def _hole_seen(dmap: DistortionMap, canvas_ids: NDArray[np.uint32], holes_m: FloatArray) -> NDArray[np.bool_]:
    """Whether the id at each hole centre's ideal canvas pixel is that hole, (D,)."""
    canvas_px = dmap.canvas_pixels(holes_m)  # (D, 2)
    h, w = canvas_ids.shape
    ok = np.isfinite(canvas_px).all(axis=1) & (canvas_px[:, 0] > -0.5) & (canvas_px[:, 0] < w - 0.5) \
        & (canvas_px[:, 1] > -0.5) & (canvas_px[:, 1] < h - 0.5)
    iu = np.clip(np.rint(np.nan_to_num(canvas_px[:, 0])), 0, w - 1).astype(int)
    iv = np.clip(np.rint(np.nan_to_num(canvas_px[:, 1])), 0, h - 1).astype(int)
    return ok & (canvas_ids[iv, iu] == HOLE_BASE + np.arange(len(holes_m)))


@dataclass(frozen=True, slots=True)
class _PostProcess:
    """Per-camera work after rendering (runs in worker threads): distortion, noise, files."""

    seed: int
    noise_dn: float
    shot_noise_gain: float
    n_dots: int
    ext: str
    jpeg_quality: int
    video: bool

    def camera(self, dmap: DistortionMap, colours: list[NDArray[np.uint8]], canvas_ids: NDArray[np.uint32],
               frame: int, cam: int, image_path: Path, mask_path: Path) -> NDArray[np.uint8] | None:
        ids = dmap.ids(canvas_ids)
        mask = (ids == ID_TAPE) | ((ids >= HOLE_BASE) & (ids < HOLE_BASE + self.n_dots))
        _, buf = cv2.imencode(".png", (mask * 255).astype(np.uint8))
        _write_bytes(mask_path, buf.tobytes())
        canvas = colours[0].astype(np.float32)
        for extra in colours[1:]:
            canvas += extra
        canvas *= np.float32(1.0 / (255.0 * len(colours)))
        rng = np.random.default_rng([self.seed, frame, cam, 0x5E75])
        image = to_sensor(dmap.colour(canvas), rng=rng, noise_dn=self.noise_dn,
                          shot_noise_gain=self.shot_noise_gain)
        if self.video:
            return image
        _write_bytes(image_path, _encode(image, self.ext, self.jpeg_quality))
        return None


def make_capture(
    out_dir: str | Path,
    *,
    preset: str = "small",
    n_frames: int = 10,
    occluders: int | str = 0,
    motion: str = "hip-circles",
    seed: int = 0,
    layout: str | TapeLayout = "kinesio-5cm",
    rows: int | None = None,
    tape_colour: str | tuple[float, float, float] = "blue",
    skin_tone: str | tuple[float, float, float] = "light",
    video: bool = False,
    video_codec: Literal["mp4v", "MJPG"] = "mp4v",
    image_format: Literal["png", "jpg"] = "png",
    jpeg_quality: int = 92,
    motion_blur: bool = False,
    blur_samples: int = 4,
    exposure_ms: float | None = None,
    noise: bool = True,
    tape_start_m: float = TAPE_START_M,
    body: str = "procedural",
    body_build: str = "average",
    furrow_mm: float | None = None,
    mesh_sequence: str | Path | None = None,
    mesh_up: str = "+z",
    mesh_back: str = "-y",
    mesh_scale: float = 1.0,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
) -> CaptureInfo:
    """Render a synthetic capture into ``out_dir`` as a session folder (docs/data_model.md#session-folder) plus ground truth.

    Parameters
    ----------
    out_dir : path
        Session folder to create (must be empty or absent unless ``overwrite``).
    preset : {"small", "paper"}
        Rig and image size (see :mod:`spinemocap.synth.presets`).
    n_frames : int
        Frames at the preset's rate (100 Hz).
    occluders : int or {"none", "moderate", "heavy"}
        Number of falling balls, or an occlusion preset.
    motion : {"hip-circles", "forward-bend", "serve", "static"}
    seed : int
        Body proportions, motion phase, camera intrinsics, balls and noise; same seed → same pixels.
    layout : str or TapeLayout
        Layout name (plugin) or JSON path; ``rows`` for named layouts.
    tape_colour, skin_tone : name or RGB in 0..1
    video : bool
        Write ``videos/<cam>.mp4`` (``mp4v``) or ``.avi`` (``MJPG``) instead of image folders.
    image_format : {"png", "jpg"}
    motion_blur : bool
        Average ``blur_samples`` renders over the exposure (``exposure_ms``, default the preset's 1 ms).
    noise : bool
        Add read and shot noise before quantisation.
    body : {"procedural", "anny"}
        The fast generalised-cylinder torso, or the ``anny`` body model (needs ``anny``).
    body_build : {"slim", "average", "broad", "obese"}
    furrow_mm : float, optional
        Procedural body: give the back a relief (furrow of this straight-edge depth, paraspinal
        muscles, scapulae, iliac crests, skin folds); default a smooth torso.
    mesh_sequence : path, optional
        Film a user's mesh sequence instead (folder of OBJ/PLY, or .npz; one capture frame per
        mesh frame); ``mesh_up``/``mesh_back``/``mesh_scale`` map its axes to the world.
    progress : callable(done, total), optional
        Called after every frame.

    Returns
    -------
    CaptureInfo
    """
    t_start = time.perf_counter()
    rp: RigPreset = rig_preset(preset)
    occ: OccluderPreset = occluder_preset(occluders)
    if motion not in MOTIONS:
        raise UsageError(f"unknown motion {motion!r}; choose one of: {', '.join(MOTIONS)}")
    if not 1 <= n_frames <= 100_000:
        raise UsageError(f"frames must be in 1..100000, got {n_frames}")
    if image_format not in ("png", "jpg"):
        raise UsageError(f"unknown image format {image_format!r}; choose one of: png, jpg")
    if video_codec not in ("mp4v", "MJPG"):
        raise UsageError(f"unknown video codec {video_codec!r}; choose one of: mp4v, MJPG")
    if isinstance(layout, TapeLayout):
        tape_layout = layout
    else:
        from spinemocap.plugin.registry import Registry

        tape_layout = resolve_layout(layout, rows=rows, layouts=Registry.load().layouts)
    skin_rgb = parse_colour(skin_tone, kind="skin")
    tape_rgb = parse_colour(tape_colour, kind="tape")
    out = Path(out_dir)
    _prepare_out(out, overwrite)

    scene_body = make_body(body, seed=seed, build=body_build, furrow_mm=furrow_mm, mesh_sequence=mesh_sequence,
                           mesh_up=mesh_up, mesh_back=mesh_back, mesh_scale=mesh_scale, rate_hz=rp.rate_hz,
                           n_frames=n_frames, rings=rp.body_rings, columns=rp.body_columns)
    shape = scene_body.shape
    rest_surface = scene_body.rest_surface()
    try:
        tape = TapeModel.build(rest_surface, tape_layout, start_m=tape_start_m, step_mm=rp.tape_step_mm)
    except ValueError as exc:
        raise UsageError(f"the tape does not fit on the back: {exc}") from None
    rest_holes, _ = tape.holes(rest_surface)
    if not np.isfinite(rest_holes).all():
        raise UsageError("the tape runs off the body's back chart (try a smaller tape_start_m or fewer rows)")
    target = rest_holes.mean(axis=0)
    rig = build_rig(rp, target, seed=seed)
    maps = [DistortionMap.for_camera(cam) for cam in rig]
    balls = FallingBalls.create(occ.count, radius_m=occ.radius_m, radius_spread=occ.radius_spread,
                                centre_m=target, seed=seed, rolling=occ.rolling,
                                rolling_radius_m=occ.rolling_radius_m)

    times = np.arange(n_frames) / rp.rate_hz
    exposure_s = (rp.exposure_ms if exposure_ms is None else exposure_ms) / 1000.0
    n_sub = max(1, blur_samples) if motion_blur else 1
    offsets = (np.arange(n_sub) + 0.5) / n_sub * exposure_s - exposure_s / 2 if n_sub > 1 else np.zeros(1)
    sub_times = (times[:, None] + offsets[None, :]).ravel()
    poses = motion_poses(motion, np.concatenate([times, sub_times]), shape, seed=seed)
    frame_poses, sub_poses = poses[:n_frames], poses[n_frames:]

    write_calibration(rig, out / "calibration.toml", metadata={
        "generator": f"spinemocap {__version__} synth", "preset": rp.name, "fps": rp.rate_hz})
    gt_dir = out / GT_DIRNAME
    write_text_atomic(gt_dir / LAYOUT_NAME, layout_to_json(tape_layout))
    ext = "." + image_format
    writers: list[cv2.VideoWriter] = []
    if video:
        (out / "videos").mkdir(parents=True, exist_ok=True)
        suffix = ".mp4" if video_codec == "mp4v" else ".avi"
        for cam in rig:
            writer = cv2.VideoWriter(str(out / "videos" / f"{cam.name}{suffix}"),
                                     cv2.VideoWriter.fourcc(*video_codec), rp.rate_hz, cam.size_px)
            if not writer.isOpened():
                raise SessionError(f"OpenCV cannot write {video_codec} video here", path=out / "videos")
            writers.append(writer)

    n_dots, n_cams = tape_layout.n_dots, len(rig)
    dots = np.empty((n_frames, n_dots, 3))
    normals = np.empty((n_frames, n_dots, 3))
    unoccluded = np.zeros((n_frames, n_dots, n_cams), bool)
    mesh_vertices = np.empty((n_frames, scene_body.n_vertices, 3), np.float32)
    ball_centres = np.empty((n_frames, balls.count, 3), np.float32)
    centres_m = np.array([cam.centre_m for cam in rig])  # (C, 3)
    render_time = 0.0
    post = _PostProcess(seed=seed, noise_dn=rp.noise_dn if noise else 0.0,
                        shot_noise_gain=rp.shot_noise_gain if noise else 0.0, n_dots=n_dots, ext=ext,
                        jpeg_quality=jpeg_quality, video=video)
    in_flight: list[Future[NDArray[np.uint8] | None]] = []

    def drain() -> None:
        for c, future in enumerate(in_flight):
            image = future.result()
            if image is not None:
                writers[c].write(np.ascontiguousarray(image[..., ::-1]))
        in_flight.clear()

    with SceneRenderer(n_body_vertices=scene_body.n_vertices, body_faces=scene_body.faces, n_tape_vertices=len(tape.s),
                       tape_faces=tape.faces, tape_uv_mm=tape.uv_mm, hole_uv_mm=tape.hole_uv_mm,
                       hole_radius_mm=tape.hole_radius_mm, skin_rgb=skin_rgb, tape_rgb=tape_rgb,
                       ball_rgb=skin_rgb, max_balls=balls.count) as renderer, \
            ThreadPoolExecutor(max_workers=2) as pool:
        for f in range(n_frames):
            t0 = time.perf_counter()
            surface, bv, bn, tv, tn, hv, hn = _scene(scene_body, frame_poses[f], float(times[f]), tape)
            dots[f], normals[f], mesh_vertices[f] = hv, hn, bv
            ball_centres[f] = frame_balls = balls.centres(times[f], surface)
            subs = [(frame_poses[f], times[f])] if n_sub == 1 else [
                (sub_poses[f * n_sub + k], sub_times[f * n_sub + k]) for k in range(n_sub)]
            colours: list[list[NDArray[np.uint8]]] = [[] for _ in range(n_cams)]
            id_images: list[NDArray[np.uint32] | None] = [None] * n_cams
            for k, (pose, t_sub) in enumerate(subs):
                if n_sub > 1:
                    surface, bv, bn, tv, tn, _, _ = _scene(scene_body, pose, float(t_sub), tape)
                    frame_balls = balls.centres(t_sub, surface)
                renderer.set_body(bv, bn)
                renderer.set_tape(tv, tn)
                renderer.set_balls(frame_balls, balls.radius_m)
                for c in range(n_cams):
                    result = renderer.render(maps[c].render_camera, BACKGROUND_RGB)
                    colours[c].append(result.colour)
                    if k == len(subs) // 2:
                        id_images[c] = result.ids
                        unoccluded[f, :, c] = _hole_seen(maps[c], result.ids, hv)
            drain()  # the previous frame's images are written before this frame's are queued
            for c in range(n_cams):
                ids_c = id_images[c]
                assert ids_c is not None
                in_flight.append(pool.submit(
                    post.camera, maps[c], colours[c], ids_c, f, c,
                    out / "images" / rig[c].name / f"{f:06d}{ext}",
                    gt_dir / MASKS_DIRNAME / rig[c].name / f"{f:06d}.png"))
            render_time += time.perf_counter() - t0
            if progress is not None and f > 0:
                progress(f, n_frames)
        drain()
        if progress is not None:
            progress(n_frames, n_frames)
    for writer in writers:
        writer.release()

    projected = np.stack([cam.project(dots) for cam in rig], axis=2)  # (T, D, C, 2)
    in_image = np.stack([cam.in_image(projected[:, :, c]) for c, cam in enumerate(rig)], axis=2)
    view = centres_m[None, None] - dots[:, :, None]  # (T, D, C, 3)
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    facing = np.sum(view * normals[:, :, None], axis=-1) > np.cos(np.deg2rad(MAX_VIEW_ANGLE_DEG))
    visible = in_image & facing & unoccluded
    table = visibility_counts(visible)
    meta = GroundTruthModel(
        generator=f"spinemocap {__version__} synth", rate_hz=rp.rate_hz, n_frames=n_frames,
        labels=list(tape_layout.labels), camera_names=[c.name for c in rig],
        image_sizes_px=[c.size_px for c in rig], layout_name=tape_layout.name,
        max_view_angle_deg=MAX_VIEW_ANGLE_DEG, arrays={},
        capture={"preset": rp.name, "seed": seed, "motion": motion, "occluders": occ.name,
                 "n_balls": balls.count, "n_rolling_balls": occ.rolling,
                 "ball_radius_m": occ.radius_m, "rolling_ball_radius_m": occ.rolling_radius_m, "tape_colour": str(tape_colour),
                 "skin_tone": str(skin_tone), "tape_start_m": tape_start_m,
                 "dot_radius_m": tape_layout.dot_diameter_mm / 2000.0, "motion_blur": motion_blur,
                 "exposure_ms": exposure_s * 1000.0, "noise": noise, "video": video,
                 "image_format": image_format, "tape_rgb": list(tape_rgb), "skin_rgb": list(skin_rgb),
                 "body": scene_body.name, "body_build": body_build,
                 "furrow_mm": -1.0 if furrow_mm is None else float(furrow_mm),
                 "mesh_sequence": "" if mesh_sequence is None else str(mesh_sequence)},
        visibility_table={k: int(v) for k, v in zip(("0", "1", "2", "3", "4+"), table, strict=True)})
    write_ground_truth(gt_dir, meta, {
        "dots_m": dots, "normals": normals, "projected_px": projected, "visible": visible,
        "in_image": in_image, "facing": facing, "unoccluded": unoccluded, "mesh_vertices_m": mesh_vertices,
        "mesh_faces": scene_body.faces, "mesh_material_sa": scene_body.material_sa,
        "dots_material_sa": np.stack([tape.hole_s, tape.hole_a], 1), "ball_centres_m": ball_centres,
        "ball_radii_m": balls.radius_m.astype(np.float32)})
    return CaptureInfo(session_dir=out, ground_truth_dir=gt_dir, preset=rp.name, n_frames=n_frames,
                       rate_hz=rp.rate_hz, camera_names=tuple(c.name for c in rig), image_size_px=rp.size_px,
                       seed=seed, motion=motion, occluders=balls.count, layout=tape_layout.name,
                       visibility_table=table, seconds_total=time.perf_counter() - t_start,
                       render_s_per_frameset=render_time / n_frames, rig=rig)
