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
    preset: Annotated[str, typer.Option(help="Rig preset: paper (2448x1600, 6 cams, 100 fps) or small (612x400).")] = "small",
    frames: Annotated[int, typer.Option(help="Number of frames (100 Hz).")] = 10,
    occluders: Annotated[str, typer.Option(help="Falling balls: none, moderate, heavy, or a count.")] = "none",
    motion: Annotated[str, typer.Option(help="hip-circles, forward-bend, serve or static.")] = "hip-circles",
    seed: Annotated[int, typer.Option(help="Random seed (same seed, same pixels).")] = 0,
    layout: Annotated[str, typer.Option(help="Tape layout name or JSON file.")] = "kinesio-5cm",
    rows: Annotated[int | None, typer.Option(help="Row count for named layouts.")] = None,
    tape_colour: Annotated[str, typer.Option(help="blue, black, pink, beige or r,g,b in 0..1.")] = "blue",
    skin_tone: Annotated[str, typer.Option(help="light, medium, tan, dark or r,g,b in 0..1.")] = "light",
    video: Annotated[bool, typer.Option("--video", help="Write videos/<cam>.mp4 instead of image folders.")] = False,
    codec: Annotated[str, typer.Option(help="Video codec with --video: mp4v (.mp4) or MJPG (.avi).")] = "mp4v",
    image_format: Annotated[str, typer.Option("--format", help="Image files: png or jpg.")] = "png",
    motion_blur: Annotated[bool, typer.Option("--motion-blur", help="Average renders over the exposure.")] = False,
    exposure_ms: Annotated[float | None, typer.Option(help="Exposure for motion blur (default 1 ms).")] = None,
    no_noise: Annotated[bool, typer.Option("--no-noise", help="No sensor noise.")] = False,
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
                            overwrite=overwrite, progress=lambda done, total: update(done, 0, total))
    typer.echo(f"wrote {info.n_frames} frames x {len(info.camera_names)} cameras "
               f"({info.image_size_px[0]}x{info.image_size_px[1]}) to {info.session_dir}; "
               f"ground truth in {info.ground_truth_dir}")
    typer.echo(f"{info.render_s_per_frameset:.2f} s per {len(info.camera_names)}-camera frame-set, "
               f"{info.seconds_total:.1f} s total")
    if stats:
        for line in format_visibility_table(info.visibility_table,
                                            title=f"visibility ({info.occluders} balls, {info.motion}):"):
            typer.echo(line)


def register(app: typer.Typer) -> None:
    app.command("synth")(synth)
