"""``spinemocap synth``: render a synthetic capture (session folder + ground truth)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spinemocap.errors import UsageError


def format_visibility_table(counts: object, *, title: str = "") -> list[str]:
    """The paper's form: dot-frames seen by 0, 1, 2, 3, 4+ cameras (count and %)."""
    import numpy as np

    values = np.asarray(counts, dtype=np.int64)
    total = max(int(values.sum()), 1)
    head = f"{'cameras':<10}" + "".join(f"{k:>10}" for k in ("0", "1", "2", "3", "4+")) + f"{'total':>10}"
    lines = [title] if title else []
    lines += [head, f"{'dot-frames':<10}" + "".join(f"{int(v):>10}" for v in values) + f"{total:>10}",
              f"{'percent':<10}" + "".join(f"{100 * v / total:>9.1f}%" for v in values) + f"{100.0:>9.1f}%"]
    below4 = values[:4].sum()
    lines.append(f"seen by fewer than 4 cameras: {100 * below4 / total:.1f} %, by none: {100 * values[0] / total:.1f} %")
    return lines


def synth(
    out_dir: Annotated[Path, typer.Argument(help="Session folder to create.")],
    preset: Annotated[str, typer.Option(help="Rig preset: paper (2448x1600, 6 cams, 100 fps), hd1080, hd720 or "
                                            "small (612x400).")] = "small",
    frames: Annotated[int, typer.Option(help="Number of frames (100 Hz).")] = 10,
    occluders: Annotated[str, typer.Option(help="Falling balls: none, moderate, heavy, or a count.")] = "none",
    motion: Annotated[str, typer.Option(help="hip-circles, forward-bend, extension, lateral-bend, serve, golf-swing, "
                                            "walking, jogging or static.")] = "hip-circles",
    seed: Annotated[int, typer.Option(help="Random seed (same seed, same pixels).")] = 0,
    layout: Annotated[str, typer.Option(help="Tape layout name or JSON file.")] = "kinesio-5cm",
    rows: Annotated[int | None, typer.Option(help="Row count for named layouts.")] = None,
    tape_colour: Annotated[str, typer.Option(help="blue, black, white, beige (skin), pink, red, green or r,g,b in 0..1."
                                             )] = "blue",
    skin_tone: Annotated[str, typer.Option(help="fitzpatrick-1 .. fitzpatrick-6, light, medium, tan, dark or r,g,b."
                                           )] = "light",
    tape_pattern: Annotated[str, typer.Option(help="plain, stripes or camo (printed tape).")] = "plain",
    pattern_colour: Annotated[str, typer.Option(help="Second colour of a patterned tape.")] = "white",
    tape_finish: Annotated[str, typer.Option(help="matte or glossy tape.")] = "matte",
    background: Annotated[str, typer.Option(help="dark (studio), bright (wall) or cluttered (lab, another person).")
                          ] = "dark",
    lighting: Annotated[str, typer.Option(help="studio (3 lights), single or many.")] = "studio",
    shadows: Annotated[bool, typer.Option("--shadows", help="The lights cast shadows (shadow maps: arms, balls).")
                       ] = False,
    cameras: Annotated[int | None, typer.Option(help="Number of cameras, 2..12 (default the preset's 6).")] = None,
    arc_deg: Annotated[float | None, typer.Option(help="Arc of the cameras (default 180°, 36° per gap below 6).")
                       ] = None,
    fps: Annotated[float | None, typer.Option(help="Frame rate (default the preset's 100 Hz).")] = None,
    video: Annotated[bool, typer.Option("--video", help="Write videos/<cam>.mp4 instead of image folders.")] = False,
    codec: Annotated[str, typer.Option(help="Video codec with --video: mp4v (.mp4) or MJPG (.avi).")] = "mp4v",
    bitrate_mbps: Annotated[float | None, typer.Option(help="mp4v bit rate in Mbit/s per camera.")] = None,
    image_format: Annotated[str, typer.Option("--format", help="Image files: png or jpg.")] = "png",
    jpeg_quality: Annotated[int, typer.Option(help="JPEG quality of jpg files and MJPG video (1..100).")] = 92,
    motion_blur: Annotated[bool, typer.Option("--motion-blur", help="Integrate renders over the exposure.")] = False,
    exposure_ms: Annotated[float | None, typer.Option(help="Exposure for motion blur (default 1 ms).")] = None,
    rolling_shutter_ms: Annotated[float, typer.Option(help="Rolling-shutter readout time (0: global shutter).")
                                  ] = 0.0,
    desync_ms: Annotated[float, typer.Option(help="Sub-frame offsets between cameras, up to this.")] = 0.0,
    calibration_error_px: Annotated[float, typer.Option(
        help="Write a calibration this far (RMS px) from the true one (kept in ground_truth/).")] = 0.0,
    tape_stretch: Annotated[float, typer.Option(help="Peak non-uniform tape stretch, e.g. 0.1 for 10 %.")] = 0.0,
    skin_slide_mm: Annotated[float, typer.Option(help="Skin sliding amplitude (mm).")] = 0.0,
    noise_scale: Annotated[float, typer.Option(help="Sensor noise multiplier.")] = 1.0,
    no_noise: Annotated[bool, typer.Option("--no-noise", help="No sensor noise.")] = False,
    body: Annotated[str, typer.Option(help="procedural (fast torso) or anny (body model; pip install 'spinemocap[body]').")] = "procedural",
    body_build: Annotated[str, typer.Option(help="Body build: slim, average, broad or obese.")] = "average",
    furrow_mm: Annotated[float | None, typer.Option(help="Procedural body: spinal furrow depth (mm) with muscles, scapulae, iliac crests; default smooth.")] = None,
    mesh_sequence: Annotated[Path | None, typer.Option(help="Film a mesh sequence: folder of OBJ/PLY (one topology) or .npz (vertices, faces).")] = None,
    mesh_up: Annotated[str, typer.Option(help="Mesh sequence axis pointing up (+x, -x, +y, -y, +z, -z).")] = "+z",
    mesh_back: Annotated[str, typer.Option(help="Mesh sequence axis the back faces.")] = "-y",
    mesh_scale: Annotated[float, typer.Option(help="Mesh sequence units to metres (0.001 for mm).")] = 1.0,
    stats: Annotated[bool, typer.Option("--stats", help="Print the visibility table.")] = False,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing capture.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Render a synthetic capture with ground truth into OUT_DIR."""
    from spinemocap.cli.progress import progress_bar
    from spinemocap.synth import make_capture

    if image_format not in ("png", "jpg"):
        raise UsageError(f"--format must be png or jpg, got {image_format!r}")
    if codec not in ("mp4v", "MJPG"):
        raise UsageError(f"--codec must be mp4v or MJPG, got {codec!r}")
    occ: int | str = int(occluders) if occluders.strip().isdigit() else occluders
    from spinemocap.io.outputs import check_output_dir

    check_output_dir(out_dir, option="OUT_DIR")
    with progress_bar("rendering", total=frames, quiet=quiet) as update:
        info = make_capture(out_dir, preset=preset, n_frames=frames, occluders=occ, motion=motion, seed=seed,
                            layout=layout, rows=rows, tape_colour=tape_colour, skin_tone=skin_tone, video=video,
                            video_codec=codec,  # type: ignore[arg-type]
                            image_format=image_format,  # type: ignore[arg-type]
                            motion_blur=motion_blur, exposure_ms=exposure_ms, noise=not no_noise,
                            body=body, body_build=body_build, furrow_mm=furrow_mm, mesh_sequence=mesh_sequence,
                            mesh_up=mesh_up, mesh_back=mesh_back, mesh_scale=mesh_scale,
                            overwrite=overwrite, progress=lambda done, total: update(done, 0, total),
                            jpeg_quality=jpeg_quality, video_bitrate_mbps=bitrate_mbps, tape_pattern=tape_pattern,
                            pattern_colour=pattern_colour, tape_finish_name=tape_finish, background=background,
                            lighting=lighting, shadows=shadows, n_cams=cameras, arc_deg=arc_deg, rate_hz=fps,
                            noise_scale=noise_scale, rolling_shutter_ms=rolling_shutter_ms, desync_ms=desync_ms,
                            calibration_error_px=calibration_error_px, tape_stretch=tape_stretch,
                            skin_slide_mm=skin_slide_mm)
    typer.echo(f"wrote {info.n_frames} frames x {len(info.camera_names)} cameras "
               f"({info.image_size_px[0]}x{info.image_size_px[1]}) to {info.session_dir}; "
               f"ground truth in {info.ground_truth_dir}")
    typer.echo(f"{info.render_s_per_frameset:.2f} s per {len(info.camera_names)}-camera frame-set, "
               f"{info.seconds_total:.1f} s total")
    if calibration_error_px > 0 and info.calibration_error_px is not None:
        typer.echo(f"calibration.toml is off from ground_truth/calibration_true.toml by "
                   f"{float(info.calibration_error_px.mean()):.3f} px RMS per camera; triangulating with it "
                   f"leaves a reprojection error of {info.calibration_residual_px:.3f} px")
    if stats:
        for line in format_visibility_table(info.visibility_table,
                                            title=f"visibility ({info.occluders} balls, {info.motion}):"):
            typer.echo(line)


def register(app: typer.Typer) -> None:
    app.command("synth")(synth)
