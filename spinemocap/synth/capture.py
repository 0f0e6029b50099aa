"""``make_capture``: render a synthetic session folder with ground truth."""

from __future__ import annotations

import dataclasses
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
from spinemocap.synth.cameras import (
    camera_time_offsets_s,
    exposure_schedule,
    perturb_rig,
    row_times_s,
    triangulation_residual_px,
)
from spinemocap.synth.colours import parse_colour, pattern_index, tape_finish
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
from spinemocap.synth.render import HOLE_BASE, ID_TAPE, LIGHTING_PRESETS, SceneRenderer
from spinemocap.synth.scenery import build_scenery
from spinemocap.synth.skin import SkinMotion
from spinemocap.synth.tape import BodySurface, TapeModel

FloatArray = NDArray[np.float64]
ProgressFn = Callable[[int, int], None]
MAX_VIEW_ANGLE_DEG = 80.0
TAPE_START_M = 0.17
TRUE_CALIBRATION_NAME = "calibration_true.toml"
VIDEO_CODECS = ("mp4v", "MJPG")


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
    written_rig: Rig | None = None
    calibration_error_px: NDArray[np.float64] | None = None
    calibration_residual_px: float = 0.0
    camera_time_offsets_s: NDArray[np.float64] | None = None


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

    def camera(self, dmap: DistortionMap, colour: NDArray[np.float32], remapped: bool,
               canvas_ids: NDArray[np.uint32], frame: int, cam: int, image_path: Path,
               mask_path: Path) -> NDArray[np.uint8] | None:
        """``colour``: linear colour in 0..1 on the pinhole canvas, or already in the image (``remapped``)."""
        ids = dmap.ids(canvas_ids)
        mask = (ids == ID_TAPE) | ((ids >= HOLE_BASE) & (ids < HOLE_BASE + self.n_dots))
        _, buf = cv2.imencode(".png", (mask * 255).astype(np.uint8))
        _write_bytes(mask_path, buf.tobytes())
        rng = np.random.default_rng([self.seed, frame, cam, 0x5E75])
        image = to_sensor(colour if remapped else dmap.colour(colour), rng=rng, noise_dn=self.noise_dn,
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
    blur_samples: int | None = None,
    exposure_ms: float | None = None,
    noise: bool = True,
    tape_start_m: float = TAPE_START_M,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
    tape_pattern: str = "plain",
    pattern_colour: str | tuple[float, float, float] = "white",
    tape_finish_name: str = "matte",
    background: str = "dark",
    lighting: str = "studio",
    shadows: bool = False,
    n_cams: int | None = None,
    arc_deg: float | None = None,
    rate_hz: float | None = None,
    noise_scale: float = 1.0,
    video_bitrate_mbps: float | None = None,
    rolling_shutter_ms: float = 0.0,
    desync_ms: float = 0.0,
    calibration_error_px: float = 0.0,
    tape_stretch: float = 0.0,
    skin_slide_mm: float = 0.0,
    max_blur_samples: int = 64,
    start_s: float = 0.0,
    body: str = "procedural",
    body_build: str = "average",
    furrow_mm: float | None = None,
    mesh_sequence: str | Path | None = None,
    mesh_up: str = "+z",
    mesh_back: str = "-y",
    mesh_scale: float = 1.0,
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
    motion : one of :data:`spinemocap.synth.motion.MOTIONS`
        ``hip-circles``, ``forward-bend`` (to 70°), ``extension``, ``lateral-bend``, ``serve``,
        ``golf-swing``, ``walking``, ``jogging``, ``static``.
    seed : int
        Body proportions, motion phase, camera intrinsics, balls and noise; same seed → same pixels.
    layout : str or TapeLayout
        Layout name (plugin) or JSON path; ``rows`` for named layouts.
    tape_colour, skin_tone : name or RGB in 0..1
    video : bool
        Write ``videos/<cam>.mp4`` (``mp4v``) or ``.avi`` (``MJPG``) instead of image folders.
    image_format : {"png", "jpg"}
    motion_blur : bool
        Integrate over the exposure (``exposure_ms``, default the preset's 1 ms): renders spaced so
        that holes move ≤ 0.5 px between them (at most ``max_blur_samples``), or ``blur_samples``
        of them (see :mod:`spinemocap.synth.cameras`).
    noise : bool
        Add read and shot noise before quantisation; ``noise_scale`` multiplies its standard deviation.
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
    tape_pattern, pattern_colour : {"plain", "stripes", "camo"} and its second colour
    tape_finish_name : {"matte", "glossy"}
    background : {"dark", "bright", "cluttered"} (see :mod:`spinemocap.synth.scenery`)
    lighting : {"studio", "single", "many"}
    shadows : bool
        Every light casts shadows (the arms on the back, balls on the skin): a shadow map per light
        (see :meth:`spinemocap.synth.render.SceneRenderer._render_shadow_maps`).
    n_cams, arc_deg, rate_hz : override the preset's camera count (2..12), arc (default 180° for
        6+ cameras, 36° per gap below) and frame rate.
    video_bitrate_mbps : target bit rate of ``mp4v`` video per camera (default OpenCV's, which the
        encoder's finest quantiser caps: ≈ 5.7 Mbit/s on ``small`` at 100 fps with noise); MPEG-4's
        coarsest quantiser keeps small images above ≈ 1 Mbit/s. The rate of the written files is
        recorded as ``capture.video_bitrate_achieved_mbps``. ``jpeg_quality`` sets JPEG files and
        MJPG video quality.
    rolling_shutter_ms : readout time top row → bottom row (0: global shutter).
    desync_ms : sub-frame offsets between cameras, ``U(0, desync)`` (camera 1 at 0).
    calibration_error_px : RMS pixel error of the written calibration against the true one, which
        is kept as ``ground_truth/calibration_true.toml``: the cameras' internal error, the world
        frame (gauge) left true at the tape (:mod:`spinemocap.synth.cameras`).
    tape_stretch, skin_slide_mm : peak non-uniform along-tape stretch (0.1 = 10 %) and skin
        sliding amplitude (see :mod:`spinemocap.synth.skin`).
    start_s : time of frame 0 in the motion (e.g. to start at the deepest part of a bend).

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
    if video_codec not in VIDEO_CODECS:
        raise UsageError(f"unknown video codec {video_codec!r}; choose one of: {', '.join(VIDEO_CODECS)}")
    if lighting not in LIGHTING_PRESETS:
        raise UsageError(f"unknown lighting {lighting!r}; choose one of: {', '.join(LIGHTING_PRESETS)}")
    if n_cams is not None and not 2 <= n_cams <= 12:
        raise UsageError(f"cameras must be in 2..12, got {n_cams}")
    if rate_hz is not None and not 1 <= rate_hz <= 1000:
        raise UsageError(f"frame rate must be in 1..1000 Hz, got {rate_hz}")
    if rolling_shutter_ms < 0 or noise_scale < 0 or (video_bitrate_mbps is not None and video_bitrate_mbps <= 0):
        raise UsageError("rolling shutter, noise scale and video bit rate must be positive")
    if not 1 <= jpeg_quality <= 100:
        raise UsageError(f"JPEG quality must be in 1..100, got {jpeg_quality}")
    pattern_id = pattern_index(tape_pattern)
    finish = tape_finish(tape_finish_name)
    pattern_rgb = parse_colour(pattern_colour, kind="tape")
    if n_cams is not None or arc_deg is not None or rate_hz is not None:
        cams = rp.n_cams if n_cams is None else n_cams
        arc = arc_deg if arc_deg is not None else (rp.arc_deg if cams >= 6 else 36.0 * (cams - 1))
        rp = dataclasses.replace(rp, n_cams=cams, arc_deg=arc, rate_hz=rp.rate_hz if rate_hz is None else rate_hz)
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

    scenery = build_scenery(background, target_m=target, camera_centres_m=np.array([c.centre_m for c in rig]),
                            seed=seed)
    skin = SkinMotion.create(tape, shape, stretch=tape_stretch, slide_mm=skin_slide_mm, seed=seed)
    n_dots, n_cams_, = tape_layout.n_dots, len(rig)
    cam_offsets = camera_time_offsets_s(n_cams_, desync_ms, seed=seed)
    times = start_s + np.arange(n_frames) / rp.rate_hz
    exposure_s = (rp.exposure_ms if exposure_ms is None else exposure_ms) / 1000.0
    blur_s = exposure_s if motion_blur else 0.0
    readout_s = rolling_shutter_ms / 1000.0
    window_s = blur_s + readout_s

    def pose_at(t_s: float) -> SpinePose:
        return motion_poses(motion, np.array([t_s]), shape, seed=seed)[0]

    def holes_at(t_s: float) -> FloatArray:
        return skin.tape_at(tape, t_s).holes(scene_body.frame(pose_at(t_s), t_s)[0])[0]

    gt_dir = out / GT_DIRNAME
    write_text_atomic(gt_dir / LAYOUT_NAME, layout_to_json(tape_layout))
    ext = "." + image_format
    writers: list[cv2.VideoWriter] = []
    if video:
        (out / "videos").mkdir(parents=True, exist_ok=True)
        suffix = ".mp4" if video_codec == "mp4v" else ".avi"
        params: list[int] = []
        backend = cv2.CAP_FFMPEG
        if video_codec == "MJPG":  # OpenCV's own MJPEG writer honours the quality
            backend, params = cv2.CAP_OPENCV_MJPEG, [cv2.VIDEOWRITER_PROP_QUALITY, jpeg_quality]
        elif video_bitrate_mbps is not None:
            params = [cv2.VIDEOWRITER_PROP_BITRATE, round(video_bitrate_mbps * 1e6)]  # bit/s (FFmpeg bit_rate)
        for cam in rig:
            writer = cv2.VideoWriter(str(out / "videos" / f"{cam.name}{suffix}"), backend,
                                     cv2.VideoWriter.fourcc(*video_codec), rp.rate_hz, cam.size_px, params)
            if not writer.isOpened():
                raise SessionError(f"OpenCV cannot write {video_codec} video here", path=out / "videos")
            writers.append(writer)

    dots = np.empty((n_frames, n_dots, 3))
    normals = np.empty((n_frames, n_dots, 3))
    dots_sa = np.empty((n_frames, n_dots, 2))
    projected = np.empty((n_frames, n_dots, n_cams_, 2))
    blur_px = np.zeros((n_frames, n_dots, n_cams_))
    n_renders = np.zeros((n_frames, n_cams_), np.int32)
    unoccluded = np.zeros((n_frames, n_dots, n_cams_), bool)
    mesh_vertices = np.empty((n_frames, scene_body.n_vertices, 3), np.float32)
    ball_centres = np.empty((n_frames, balls.count, 3), np.float32)
    centres_m = np.array([cam.centre_m for cam in rig])  # (C, 3)
    render_time = 0.0
    post = _PostProcess(seed=seed, noise_dn=rp.noise_dn * noise_scale if noise else 0.0,
                        shot_noise_gain=rp.shot_noise_gain * noise_scale**2 if noise else 0.0, n_dots=n_dots, ext=ext,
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
                       ball_rgb=skin_rgb, max_balls=balls.count, lighting=LIGHTING_PRESETS[lighting],
                       tape_pattern=pattern_id, pattern_rgb=pattern_rgb, tape_specular=finish.specular,
                       tape_shininess=finish.shininess, scenery=scenery.mesh, shadows=shadows) as renderer, \
            ThreadPoolExecutor(max_workers=2) as pool:
        for f in range(n_frames):
            t0 = time.perf_counter()
            frame_tape = skin.tape_at(tape, times[f])
            surface_f, bv, _, _, _, hv, hn = _scene(scene_body, pose_at(times[f]), float(times[f]), frame_tape)
            dots[f], normals[f], mesh_vertices[f] = hv, hn, bv
            ball_centres[f] = balls.centres(times[f], surface_f)
            dots_sa[f] = np.stack([frame_tape.hole_s, frame_tape.hole_a], 1)
            # the renders every camera needs: one exposure schedule per camera (shared sample count)
            camera_t = times[f] + cam_offsets  # (C,)
            speeds = np.zeros(n_cams_)
            if window_s > 0:
                for c, cam in enumerate(rig):
                    step = cam.project(holes_at(camera_t[c] + window_s / 2)) - cam.project(
                        holes_at(camera_t[c] - window_s / 2))
                    blur_px[f, :, c] = np.linalg.norm(step, axis=1) * (blur_s / window_s)
                    speeds[c] = float(np.nanmax(np.linalg.norm(step, axis=1))) / window_s
            schedules = [exposure_schedule(exposure_s=blur_s, readout_s=readout_s, height_px=cam.size_px[1],
                                           speed_px_s=float(speeds.max()), samples=blur_samples,
                                           max_samples=max_blur_samples) for cam in rig]
            wanted: dict[float, list[tuple[int, int]]] = {}
            for c, sched in enumerate(schedules):
                n_renders[f, c] = sched.n
                for k, off in enumerate(sched.offsets_s):
                    wanted.setdefault(round(float(camera_t[c] + off), 12), []).append((c, k))
            colour_acc: list[NDArray[np.float32] | None] = [None] * n_cams_
            id_images: list[NDArray[np.uint32] | None] = [None] * n_cams_
            for t_sub in sorted(wanted):
                surface, sbv, sbn, stv, stn, shv, _ = _scene(scene_body, pose_at(t_sub), float(t_sub), skin.tape_at(tape, t_sub))
                frame_balls = balls.centres(t_sub, surface)
                renderer.set_body(sbv, sbn)
                renderer.set_tape(stv, stn)
                renderer.set_balls(frame_balls, balls.radius_m)
                for c, k in wanted[t_sub]:
                    sched = schedules[c]
                    result = renderer.render(maps[c].render_camera, scenery.clear_rgb)
                    sample = result.colour.astype(np.float32) * np.float32(1.0 / 255.0)
                    if sched.row_weights is not None:
                        sample = maps[c].colour(sample) * sched.row_weights[k].astype(np.float32)[:, None, None]
                    else:
                        sample *= np.float32(1.0 / sched.n)
                    acc = colour_acc[c]
                    colour_acc[c] = sample if acc is None else acc + sample
                    if k == sched.middle:
                        id_images[c] = result.ids
                        unoccluded[f, :, c] = _hole_seen(maps[c], result.ids, shv)
                        projected[f, :, c] = rig[c].project(shv)
            if readout_s > 0:  # where each hole is in the image: at the time its row was exposed
                for c, cam in enumerate(rig):
                    rt = row_times_s(projected[f, :, c], height_px=cam.size_px[1], readout_s=readout_s)
                    grid = np.linspace(-readout_s / 2, readout_s / 2, 9)
                    stack = np.stack([cam.project(holes_at(camera_t[c] + g)) for g in grid])  # (9, D, 2)
                    for axis in range(2):
                        projected[f, :, c, axis] = [np.interp(rt[d], grid, stack[:, d, axis]) for d in range(n_dots)]
            drain()  # the previous frame's images are written before this frame's are queued
            for c in range(n_cams_):
                ids_c, colour_c = id_images[c], colour_acc[c]
                assert ids_c is not None and colour_c is not None
                in_flight.append(pool.submit(
                    post.camera, maps[c], colour_c, schedules[c].row_weights is not None, ids_c, f, c,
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
    achieved_mbps = [8e-6 * (out / "videos" / f"{cam.name}{suffix}").stat().st_size * rp.rate_hz / n_frames
                     for cam in rig] if video else []

    in_image = np.stack([cam.in_image(projected[:, :, c]) for c, cam in enumerate(rig)], axis=2)
    view = centres_m[None, None] - dots[:, :, None]  # (T, D, C, 3)
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    facing = np.sum(view * normals[:, :, None], axis=-1) > np.cos(np.deg2rad(MAX_VIEW_ANGLE_DEG))
    visible = in_image & facing & unoccluded
    table = visibility_counts(visible)

    # the written calibration: the true rig, or the rig off by calibration_error_px
    seen_points = [dots[visible[:, :, c]] if visible[:, :, c].any() else dots[in_image[:, :, c]]
                   for c in range(n_cams_)]
    flat_seen = visible.reshape(-1, n_cams_).T  # (C, T·D)
    # the world frame (gauge) stays the true one at the tape: the written rig triangulates the holes' true
    # images where they are, up to its internal error (at most 2000 evenly spaced dot-frames)
    pick = np.unique(np.linspace(0, flat_seen.shape[1] - 1, min(2000, flat_seen.shape[1])).round().astype(int))
    written_rig, achieved_px = perturb_rig(rig, seen_points, calibration_error_px, seed=seed,
                                           scene_m=dots.reshape(-1, 3)[pick], scene_seen=flat_seen[:, pick])
    residual_px = triangulation_residual_px(rig, written_rig, dots.reshape(-1, 3), flat_seen) \
        if calibration_error_px > 0 else 0.0
    cal_meta: dict[str, object] = {"generator": f"spinemocap {__version__} synth", "preset": rp.name,
                                   "fps": rp.rate_hz}
    write_calibration(written_rig, out / "calibration.toml", metadata={
        **cal_meta, "calibration_error_px": float(calibration_error_px)})
    write_calibration(rig, gt_dir / TRUE_CALIBRATION_NAME, metadata={**cal_meta, "role": "true calibration"})
    meta = GroundTruthModel(
        generator=f"spinemocap {__version__} synth", rate_hz=rp.rate_hz, n_frames=n_frames,
        labels=list(tape_layout.labels), camera_names=[c.name for c in rig],
        image_sizes_px=[c.size_px for c in rig], layout_name=tape_layout.name,
        max_view_angle_deg=MAX_VIEW_ANGLE_DEG, arrays={}, true_calibration_file=TRUE_CALIBRATION_NAME,
        capture={"preset": rp.name, "seed": seed, "motion": motion, "occluders": occ.name,
                 "n_balls": balls.count, "n_rolling_balls": occ.rolling,
                 "ball_radius_m": occ.radius_m, "rolling_ball_radius_m": occ.rolling_radius_m, "tape_colour": str(tape_colour),
                 "skin_tone": str(skin_tone), "tape_start_m": tape_start_m,
                 "dot_radius_m": tape_layout.dot_diameter_mm / 2000.0, "motion_blur": motion_blur,
                 "exposure_ms": exposure_s * 1000.0, "noise": noise, "video": video,
                 "image_format": image_format, "tape_rgb": list(tape_rgb), "skin_rgb": list(skin_rgb),
                 "tape_pattern": tape_pattern, "pattern_rgb": list(pattern_rgb), "tape_finish": finish.name,
                 "background": background, "lighting": lighting, "shadows": bool(shadows), "n_cams": n_cams_, "arc_deg": rp.arc_deg,
                 "noise_scale": noise_scale, "jpeg_quality": jpeg_quality, "video_codec": video_codec,
                 "video_bitrate_mbps": 0.0 if video_bitrate_mbps is None else video_bitrate_mbps,
                 "video_bitrate_achieved_mbps": achieved_mbps,
                 "rolling_shutter_ms": rolling_shutter_ms, "desync_ms": desync_ms,
                 "calibration_error_px": calibration_error_px,
                 "calibration_error_achieved_px": [float(v) for v in achieved_px],
                 "calibration_triangulation_residual_px": residual_px,
                 "tape_stretch": tape_stretch, "skin_slide_mm": skin_slide_mm, "start_s": start_s,
                 "camera_time_offsets_ms": [float(v) * 1000.0 for v in cam_offsets],
                 "body": scene_body.name, "body_build": body_build,
                 "furrow_mm": -1.0 if furrow_mm is None else float(furrow_mm),
                 "mesh_sequence": "" if mesh_sequence is None else str(mesh_sequence)},
        visibility_table={k: int(v) for k, v in zip(("0", "1", "2", "3", "4+"), table, strict=True)})
    write_ground_truth(gt_dir, meta, {
        "dots_m": dots, "normals": normals, "projected_px": projected, "visible": visible,
        "in_image": in_image, "facing": facing, "unoccluded": unoccluded, "mesh_vertices_m": mesh_vertices,
        "mesh_faces": scene_body.faces, "mesh_material_sa": scene_body.material_sa,
        "dots_material_sa": np.stack([tape.hole_s, tape.hole_a], 1), "ball_centres_m": ball_centres,
        "ball_radii_m": balls.radius_m.astype(np.float32), "dots_material_sa_t": dots_sa,
        "camera_time_offsets_s": cam_offsets, "blur_px": blur_px, "renders_per_image": n_renders})
    return CaptureInfo(session_dir=out, ground_truth_dir=gt_dir, preset=rp.name, n_frames=n_frames,
                       rate_hz=rp.rate_hz, camera_names=tuple(c.name for c in rig), image_size_px=rp.size_px,
                       seed=seed, motion=motion, occluders=balls.count, layout=tape_layout.name,
                       visibility_table=table, seconds_total=time.perf_counter() - t_start,
                       render_s_per_frameset=render_time / n_frames, rig=rig, written_rig=written_rig,
                       calibration_error_px=achieved_px, calibration_residual_px=residual_px,
                       camera_time_offsets_s=cam_offsets)
