"""``spinemocap calibrate board|refine``: a rig from a board recording, or a rig refined from the tape."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spinemocap.errors import UsageError

calibrate_app = typer.Typer(help="Calibrate cameras: from a board recording, or refined from a tracked session.",
                            no_args_is_help=True)


def _squares(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise UsageError(f"--squares {text!r}: expected COLUMNSxROWS, e.g. 7x5")
    return int(parts[0]), int(parts[1])


def track_config_values(stored: dict[str, object]) -> dict[str, object]:
    """The TrackConfig fields of a track's stored configuration (it also records notes, e.g. the colour learnt)."""
    from spinemocap.config import TrackConfig

    return {k: v for k, v in stored.items() if k in TrackConfig.model_fields}


def refinement_lines(refinement: object) -> list[str]:
    """The per-camera table of a refinement: observations, reprojection before/after, movement."""
    from spinemocap.calibration.refine import Refinement

    assert isinstance(refinement, Refinement)
    lines = [f"refined {', '.join(refinement.free)} from {refinement.n_observations} observations of "
             f"{refinement.n_points} dots in {refinement.n_frames} frames",
             f"{'camera':<12}{'obs':>7}{'before px':>11}{'after px':>10}{'moved mm':>10}{'turned °':>10}"]
    for c in refinement.cameras:
        if c.before_px != c.before_px:  # NaN: not refined
            lines.append(f"{c.name:<12}{c.n_observations:>7}   not refined (too few tracked dots seen)")
            continue
        lines.append(f"{c.name:<12}{c.n_observations:>7}{c.before_px:>11.3f}{c.after_px:>10.3f}"
                     f"{c.moved_mm:>10.3f}{c.turned_deg:>10.4f}")
    return lines


@calibrate_app.command("board")
def board(
    recording: Annotated[Path, typer.Argument(help="Folder with images/<camera>/ or videos/<camera>.* of the board.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Calibration TOML to write.")],
    kind: Annotated[str, typer.Option("--board", help="charuco or checkerboard.")] = "charuco",
    squares: Annotated[str, typer.Option(help="Squares COLUMNSxROWS.")] = "7x5",
    square_mm: Annotated[float, typer.Option(help="Square side in mm.")] = 60.0,
    marker_mm: Annotated[float | None, typer.Option(help="ArUco marker side in mm (ChArUco; default 0.75 square).")] = None,
    dictionary: Annotated[str, typer.Option(help="ArUco dictionary (ChArUco), e.g. 4X4_50.")] = "4X4_50",
    origin: Annotated[str, typer.Option(help="World axes from the origin frame's board: floor (lying face up, Z up), "
                                        "wall (upright, facing the cameras, Z up), or camera (the first camera's).")] = "floor",
    origin_frame: Annotated[int | None, typer.Option(help="Frame whose board sets the world (default: the first "
                                                     "frame with a board).")] = None,
    frames: Annotated[str | None, typer.Option(help="START:STOP[:STEP] frames to use.")] = None,
    cameras: Annotated[str | None, typer.Option(help="Comma-separated camera names (default: all).")] = None,
    min_views: Annotated[int, typer.Option(help="Warn for cameras with fewer board views.")] = 10,
    k3: Annotated[bool, typer.Option("--k3", help="Also fit the higher-order radial coefficients: k3 (with "
                                       "--fisheye: k3 and k4).")] = False,
    fisheye: Annotated[bool, typer.Option("--fisheye", help="Fisheye lenses: OpenCV's fisheye model for every "
                                          "camera (k1, k2; k3, k4 with --k3).")] = False,
    overlays: Annotated[Path | None, typer.Option(help="Folder for one overlay picture per camera "
                                                  "(default: OUTPUT's folder/<stem>_overlays).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Calibrate every camera (intrinsics and extrinsics) from a recording of a board; write Anipose TOML."""
    import cv2

    from spinemocap.calibration.board import BoardSpec
    from spinemocap.calibration.from_board import calibrate_board, detect_all, draw_board_overlay
    from spinemocap.cli.progress import progress_bar
    from spinemocap.config import FrameRange
    from spinemocap.io.atomic import write_atomic
    from spinemocap.io.calibration import write_calibration
    from spinemocap.io.recording import Recording

    if origin not in ("floor", "wall", "camera"):
        raise UsageError(f"--origin {origin!r}; choose one of: floor, wall, camera")
    if kind not in ("charuco", "checkerboard"):
        raise UsageError(f"--board {kind!r}; choose one of: charuco, checkerboard")
    sx, sy = _squares(squares)
    spec = BoardSpec(kind=kind, squares_x=sx, squares_y=sy, square_m=square_mm / 1000,  # type: ignore[arg-type]
                     marker_m=(marker_mm if marker_mm is not None else 0.75 * square_mm) / 1000,
                     dictionary=dictionary)
    names = [c.strip() for c in cameras.split(",") if c.strip()] if cameras else None
    with Recording(recording, cameras=names) as rec:
        indices = list((FrameRange.parse(frames) if frames else FrameRange()).indices(rec.n_frames))
        if not indices:
            raise UsageError(f"no frames selected (the recording has {rec.n_frames})")
        with progress_bar("finding the board", total=len(indices), quiet=quiet) as update:
            detections = detect_all(rec.read, len(rec.camera_names), indices, spec,
                                    progress=lambda done, total: update(done, 0, total))
        sizes = rec.sizes_px()
        result = calibrate_board(detections, rec.camera_names, sizes, spec, origin=origin,  # type: ignore[arg-type]
                                 origin_frame=origin_frame, min_views=min_views, fix_k3=not k3,
                                 fisheye=fisheye)
        write_calibration(result.rig, output, metadata={
            "adjusted": True, "error": result.mean_reprojection_px, "generator": "spinemocap calibrate board",
            "board": spec.describe(), "origin": result.origin, "origin_frame": result.origin_frame,
            "views": {c.name: c.n_views for c in result.cameras}})
        out_dir = overlays if overlays is not None else output.parent / f"{output.stem}_overlays"
        for c, cam in enumerate(result.rig):
            seen = [(len(d), f) for (cc, f), d in detections.items() if cc == c]
            _, f = max(seen)
            picture = draw_board_overlay(rec.read(c, f), cam, detections[(c, f)], spec, result.board_poses[f])
            ok, data = cv2.imencode(".jpg", picture[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
            if ok:
                payload = data.tobytes()
                write_atomic(out_dir / f"{cam.name}.jpg", lambda tmp, payload=payload: tmp.write_bytes(payload))
    typer.echo(f"{'camera':<12}{'views':>7}{'corners':>9}{'mean px':>9}{'p95 px':>9}")
    for report in result.cameras:
        typer.echo(f"{report.name:<12}{report.n_views:>7}{report.n_corners:>9}{report.reprojection_px:>9.3f}"
                   f"{report.p95_px:>9.3f}")
    typer.echo(f"mean reprojection error {result.mean_reprojection_px:.3f} px ({result.n_outliers} outlying corners "
               f"left out); world from the board of frame {result.origin_frame} ({result.origin})")
    typer.echo(f"wrote {output}; overlays in {out_dir}")


@calibrate_app.command("refine")
def refine(
    session: Annotated[Path, typer.Argument(help="The session the track was made from.")],
    track: Annotated[Path, typer.Option("--track", help="Track file of the session.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Refined calibration TOML to write.")],
    max_frames: Annotated[int, typer.Option(help="Tracked frames to refine from (evenly spaced).")] = 40,
    intrinsics: Annotated[bool, typer.Option("--intrinsics/--extrinsics-only", help="Also refine focal lengths "
                                             "and principal points (held near the original by a prior).")] = True,
    match_px: Annotated[float, typer.Option(help="A blob within this of a tracked dot's projection is its view.")] = 2.0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Refine the session's calibration by bundle adjustment over the track's labelled dots."""
    from spinemocap.calibration.refine import refine_from_session
    from spinemocap.cli.progress import progress_bar
    from spinemocap.config import resolve_config
    from spinemocap.io.calibration import write_calibration
    from spinemocap.io.track import read_track

    if max_frames < 1:
        raise UsageError("--max-frames must be at least 1")
    tracked = read_track(track)
    config = resolve_config(track_config_values(tracked.meta.config), source=str(track))
    with progress_bar("detecting", total=max_frames, quiet=quiet) as update:
        result = refine_from_session(session, tracked.positions_m, tracked.status, tracked.frames, config,
                                     max_frames=max_frames, intrinsics=intrinsics, match_px=match_px,
                                     progress=lambda done, total: update(done, 0, total))
    metadata: dict[str, object] = {"adjusted": True, "generator": "spinemocap calibrate refine",
                                   "refined_from": str(track)}
    if tracked.meta.rate_hz is not None:  # a session without a rate writes none
        metadata["fps"] = tracked.meta.rate_hz
    write_calibration(result.rig, output, metadata=metadata)
    for line in refinement_lines(result):
        typer.echo(line)
    typer.echo(f"wrote {output}")


def register(app: typer.Typer) -> None:
    app.add_typer(calibrate_app, name="calibrate")
