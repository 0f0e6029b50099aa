"""``spinemocap export``: a track file to C3D, TRC, an OpenSim spine model + IK, or any exporter plugin."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import typer

from spinemocap.errors import UsageError


def _parse_exporters(pairs: list[str] | None) -> list[tuple[str, Path]]:
    out = []
    for pair in pairs or []:
        name, sep, path = pair.partition("=")
        if not sep or not name.strip() or not path.strip():
            raise UsageError(f"--exporter {pair!r}: expected NAME=PATH (e.g. csv=out.csv)")
        out.append((name.strip(), Path(path.strip())))
    return out


def check_export_outputs(outputs: list[tuple[str, Path, bool]]) -> None:
    """Check every output path of one export before anything is read or written:
    ``(exporter, path, is_folder)``; file outputs must not be folders, folders must not be files,
    an OpenSim folder is new, empty or an earlier export, and no two outputs share a path."""
    from spinemocap.export.opensim.export import SUMMARY_FILE
    from spinemocap.io.outputs import (
        check_distinct,
        check_output_dir,
        check_output_file,
        check_replaceable_dir,
    )

    named: dict[str, Path] = {}
    folders: set[str] = set()
    for name, path, is_folder in outputs:
        option = f"--{name}" if name in ("c3d", "trc", "opensim") else f"--exporter {name}"
        if option in named:
            option = f"{option} ({path})"
        if name == "opensim":
            check_replaceable_dir(path, option=option, signature=SUMMARY_FILE)
        elif is_folder:
            check_output_dir(path, option=option)
        else:
            check_output_file(path, option=option)
        named[option] = path
        if is_folder:
            folders.add(option)
    check_distinct(named, folders=frozenset(folders))


def export(
    track: Annotated[Path, typer.Argument(help="Track file written by `spinemocap track` (.npz).")],
    c3d: Annotated[Path | None, typer.Option("--c3d", help="Write a C3D file.")] = None,
    trc: Annotated[Path | None, typer.Option("--trc", help="Write a TRC file (OpenSim, Y up).")] = None,
    opensim: Annotated[Path | None, typer.Option(
        "--opensim", help="Folder for the OpenSim spine model, IK setup, .mot and plots.")] = None,
    exporter: Annotated[list[str] | None, typer.Option(
        help="Any exporter plugin as NAME=PATH, e.g. csv=dots.csv (repeatable).")] = None,
    filter_: Annotated[str | None, typer.Option(
        "--filter", help="Zero-lag low-pass before export: butterworth:CUTOFF_HZ[:ORDER] (order 4).")] = None,
    frames: Annotated[str | None, typer.Option(help="Session frames START:STOP (stop exclusive).")] = None,
    fps: Annotated[float | None, typer.Option(
        help="Camera frame rate (Hz) when the track states none (an image-folder session); overrides the "
             "track's.")] = None,
    units: Annotated[str, typer.Option(help="C3D/TRC units: mm or m.")] = "mm",
    status_channels: Annotated[bool, typer.Option(
        help="C3D: per-dot status and camera-count analog channels (≤ 127 dots).")] = True,
    up_axis: Annotated[str | None, typer.Option(
        help="Override the track's world up axis (x, y, z, -x, -y, -z).")] = None,
    model: Annotated[Path | None, typer.Option(
        help="OpenSim: attach the markers to this model instead of generating one.")] = None,
    levels: Annotated[str | None, typer.Option(
        help="OpenSim: vertebral levels the tape spans, e.g. T10:S1 (default: from the tape length).")] = None,
    reference: Annotated[str | None, typer.Option(
        help="OpenSim: session frames START:STOP of a still reference posture (angles 0) to average.")] = None,
    spine_dof: Annotated[str, typer.Option(
        help="OpenSim: lateral bending/axial rotation per level: regularised, free or coupled.")] = "regularised",
    skin_depth: Annotated[float, typer.Option(
        help="OpenSim: depth (m) of the joint centres under the tape for a nominal-size spine.")] = 0.07,
    plots: Annotated[bool, typer.Option(help="OpenSim: write angle and error plots (PNG).")] = True,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Export TRACK's labelled dot trajectories (several outputs at once allowed)."""
    from spinemocap.export.opensim.spine_levels import parse_levels
    from spinemocap.export.prepare import (
        filter_trajectories,
        parse_filter,
        parse_frame_range,
        select_frames,
        with_up_axis,
    )
    from spinemocap.io.track import read_track
    from spinemocap.plugin.registry import Registry

    jobs: list[tuple[str, Path, dict[str, Any]]] = []
    if units not in ("mm", "m"):
        raise UsageError(f"--units must be mm or m, got {units!r}")
    if c3d is not None:
        jobs.append(("c3d", c3d, {"units": units, "status_channels": status_channels}))
    if trc is not None:
        jobs.append(("trc", trc, {"units": units}))
    if opensim is not None:
        options: dict[str, Any] = {"model_path": model, "spine_dof": spine_dof, "skin_depth_m": skin_depth,
                                   "plots": plots}
        if levels is not None:
            options["levels"] = parse_levels(levels)
        if reference is not None:
            start, stop = parse_frame_range(reference)
            if start is None or stop is None:
                raise UsageError("--reference needs both START and STOP")
            options["reference"] = (start, stop)
        jobs.append(("opensim", opensim, options))
    elif model is not None or levels is not None or reference is not None:
        raise UsageError("--model, --levels and --reference apply to --opensim")
    jobs.extend((name, path, {}) for name, path in _parse_exporters(exporter))
    if not jobs:
        raise UsageError("nothing to export: give --c3d, --trc, --opensim or --exporter NAME=PATH")

    registry = Registry.load()
    records = [(name, path, registry.exporters.get(name), options) for name, path, options in jobs]
    check_export_outputs([(name, path, record.suffix == "") for name, path, record, _ in records])
    exporters = [(name, path, record.factory(), options) for name, path, record, options in records]
    if fps is not None and not (math.isfinite(fps) and 0 < fps <= 1e6):
        raise UsageError(f"--fps must be a positive frame rate in Hz, got {fps:g}")
    loaded = read_track(track)
    trajectories = loaded.trajectories_at(fps)
    layout = loaded.layout
    if up_axis is not None:
        trajectories = with_up_axis(trajectories, up_axis)
    if frames is not None:
        trajectories = select_frames(trajectories, *parse_frame_range(frames))
    if filter_ is not None:
        cutoff, order = parse_filter(filter_)
        trajectories = filter_trajectories(trajectories, cutoff, order)
    typer.echo(f"{track}: {trajectories.n_frames} frames from {trajectories.first_frame}, "
               f"{len(trajectories.labels)} dots, {trajectories.rate_hz:g} Hz, up {trajectories.up_axis}")
    for name, path, instance, options in exporters:
        if name == "opensim":
            from spinemocap.cli.progress import progress_bar

            with progress_bar("inverse kinematics", trajectories.n_frames, quiet=quiet) as update:
                written = instance.export(trajectories, path, layout=layout,
                                          progress=lambda done, total: update(done), **options)
        else:
            written = instance.export(trajectories, path, layout=layout, **options)
        for file in written:
            typer.echo(f"wrote {file}")


def register(app: typer.Typer) -> None:
    app.command("export")(export)
