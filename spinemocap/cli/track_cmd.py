"""``spinemocap track SESSION``: the end-to-end command."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from spinemocap.cli.summary_json import JSON_HELP, emit_json, human_echo
from spinemocap.config import FrameRange, read_config_file, resolve_config
from spinemocap.io.track import Track
from spinemocap.types import DotStatus


def summary_lines(track: Track) -> list[str]:
    """The end-of-run summary: frames tracked/failed, dots by status, median residuals."""
    n = len(track.frames)
    failed = track.failed_frames
    status = track.status
    counts = {s.name.lower(): int(np.sum(status == s)) for s in DotStatus}
    lines = [f"frames: {n - len(failed)} tracked, {len(failed)} failed (of {n})",
             "dots: " + ", ".join(f"{k} {v}" for k, v in counts.items() if v or k == "missing")]
    measured = status == DotStatus.MEASURED
    if measured.any():
        lines.append(f"median residual of measured dots: {np.nanmedian(track.residual_px[measured]):.3f} px, "
                     f"{np.nanmedian(track.residual_mm[measured]):.3f} mm")
    reasons: dict[str, int] = {}
    for record in failed:
        reasons[record.reason] = reasons.get(record.reason, 0) + 1
    for reason, count in sorted(reasons.items(), key=lambda kv: -kv[1])[:5]:
        lines.append(f"  failed ×{count}: {reason}")
    return lines


def summary_dict(track: Track) -> dict[str, Any]:
    """The summary of :func:`summary_lines` as data (``--json``)."""
    n = len(track.frames)
    failed = track.failed_frames
    status = track.status
    measured = status == DotStatus.MEASURED
    reasons: dict[str, int] = {}
    for record in failed:
        reasons[record.reason] = reasons.get(record.reason, 0) + 1
    return {
        "frames": n, "tracked": n - len(failed), "failed": len(failed), "failed_reasons": reasons,
        "rate_hz": track.meta.rate_hz, "first_frame": int(track.frames[0]) if n else None,
        "dots": {s.name.lower(): int(np.sum(status == s)) for s in DotStatus},
        "median_residual_px": float(np.nanmedian(track.residual_px[measured])) if measured.any() else None,
        "median_residual_mm": float(np.nanmedian(track.residual_mm[measured])) if measured.any() else None,
    }


def track(
    session: Annotated[Path, typer.Argument(help="Session folder (calibration.toml + videos/ or images/).")],
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Track file (default SESSION/track.npz).")] = None,
    method: Annotated[str | None, typer.Option(
        help="Method preset (spinemocap methods): default or paper; --config and the other options override it.")] = None,
    layout: Annotated[str | None, typer.Option(help="Layout name or JSON file.")] = None,
    rows: Annotated[int | None, typer.Option(help="Row count for named layouts.")] = None,
    detector: Annotated[str | None, typer.Option(help="Tape detector plugin.")] = None,
    weights: Annotated[Path | None, typer.Option(help="Weights file for the tape detector (maskrcnn).")] = None,
    dots: Annotated[str | None, typer.Option("--dots", help="Dot detector plugin.")] = None,
    solver: Annotated[str | None, typer.Option(help="LP solver backend plugin.")] = None,
    mrf: Annotated[str | None, typer.Option(help="MRF variant plugin.")] = None,
    frames: Annotated[str | None, typer.Option(help="START:STOP[:STEP] (stop exclusive).")] = None,
    cameras: Annotated[str | None, typer.Option(help="Comma-separated camera names.")] = None,
    jobs: Annotated[int | None, typer.Option(help="Local worker processes.")] = None,
    temporal: Annotated[bool | None, typer.Option("--temporal/--per-frame", help="Warm start from the previous frame.")] = None,
    executor: Annotated[str | None, typer.Option(help="local or dask.")] = None,
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address.")] = None,
    fps: Annotated[float | None, typer.Option(help="Frame rate, when the session states none.")] = None,
    trim: Annotated[bool | None, typer.Option("--trim", help="Trim cameras to the shortest frame count.")] = None,
    translation_unit: Annotated[str | None, typer.Option(
        help="Unit of the calibration's translations: m or mm (Anipose writes the board's unit).")] = None,
    calibration: Annotated[Path | None, typer.Option(
        help="Calibration file instead of SESSION/calibration.toml.")] = None,
    refine_calibration: Annotated[bool, typer.Option(
        "--refine-calibration", help="Track, refine the calibration from the tracked dots (calibrate refine), "
        "and track again with the refined one; the track keeps both.")] = False,
    config: Annotated[Path | None, typer.Option(help="TOML config file; options here override it.")] = None,
    restart: Annotated[bool, typer.Option(help="Discard a partial run instead of resuming it.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help=JSON_HELP)] = False,
) -> None:
    """Track the tape in every frame of SESSION and write labelled 3D trajectories."""
    from spinemocap.tracking import Progress, run_track

    file_values: dict[str, Any] = read_config_file(config) if config is not None else {}
    overrides: dict[str, Any] = {
        "method": method, "layout": layout, "rows": rows, "tape_detector": detector, "dot_detector": dots, "solver": solver,
        "mrf": mrf, "jobs": jobs, "temporal": temporal, "executor": executor, "scheduler": scheduler,
        "fps": fps, "trim": trim or None, "translation_unit": translation_unit,
        "calibration": str(calibration) if calibration is not None else None,
        "frames": FrameRange.parse(frames).model_dump() if frames else None,
        "cameras": [c.strip() for c in cameras.split(",") if c.strip()] if cameras else None,
    }
    if weights is not None:
        options = dict(file_values.get("tape_detector_options", {}))
        options["weights"] = str(weights)
        overrides["tape_detector_options"] = options
    resolved = resolve_config(file_values, overrides, source=str(config) if config else "<options>")
    out = output if output is not None else session / "track.npz"

    from spinemocap.cli.progress import progress_bar

    with progress_bar("tracking", quiet=quiet) as update:

        def on_progress(p: Progress) -> None:
            update(p.done, p.failed, p.total)

        result = run_track(session, out, resolved, progress=on_progress, restart=restart)
    if refine_calibration:
        result = _refine_and_track_again(session, out, resolved, result, quiet=quiet, restart=restart)
    echo = human_echo(as_json)
    for line in summary_lines(result):
        echo(line)
    echo(f"wrote {out}")
    if as_json:
        emit_json("track", {**summary_dict(result), "output": str(out)})


def _refine_and_track_again(session: Path, out: Path, resolved: Any, first: Track, *, quiet: bool,
                            restart: bool) -> Track:
    """Refine the calibration from ``first`` (already written to ``out``), track again, store both calibrations."""
    from dataclasses import replace

    from spinemocap.calibration.refine import refine_from_session
    from spinemocap.cli.calibrate_cmd import refinement_lines
    from spinemocap.cli.progress import progress_bar
    from spinemocap.io.calibration import rig_to_toml, write_calibration
    from spinemocap.io.track import CalibrationRefinement, write_track
    from spinemocap.tracking import Progress, run_track

    refinement = refine_from_session(session, first.positions_m, first.status, first.frames, resolved)
    for line in refinement_lines(refinement):
        typer.echo(line, err=True)
    refined_path = out.with_name(out.stem + "_refined_calibration.toml")
    metadata: dict[str, object] = {"adjusted": True, "generator": "spinemocap track --refine-calibration"}
    if first.meta.rate_hz is not None:
        metadata["fps"] = first.meta.rate_hz
    write_calibration(refinement.rig, refined_path, metadata=metadata)
    again = resolved.model_copy(update={"calibration": str(refined_path), "translation_unit": "m"})
    with progress_bar("tracking (refined calibration)", quiet=quiet) as update:

        def on_progress(p: Progress) -> None:
            update(p.done, p.failed, p.total)

        second = run_track(session, out, again, progress=on_progress, restart=restart)
    meta = second.meta.model_copy(update={"refinement": CalibrationRefinement(
        original_calibration_toml=rig_to_toml(first.rig), summary=refinement.summary())})
    final = replace(second, meta=meta)
    write_track(out, final)
    typer.echo(f"wrote the refined calibration to {refined_path}", err=True)
    return final


def register(app: typer.Typer) -> None:
    app.command("track")(track)
