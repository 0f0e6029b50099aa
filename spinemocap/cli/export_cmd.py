"""``spinemocap export``: a track file to C3D, TRC, an OpenSim spine model + IK, or any exporter plugin."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Any

import typer

from spinemocap.cli.summary_json import JSON_HELP, emit_json, human_echo
from spinemocap.errors import UsageError

log = logging.getLogger(__name__)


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
        help="Any exporter plugin as NAME=PATH, e.g. csv=dots.csv or csv-wide=wide.csv (repeatable).")] = None,
    filter_: Annotated[str | None, typer.Option(
        "--filter", help="Zero-lag low-pass before export: butterworth:CUTOFF_HZ[:ORDER] (order 4).")] = None,
    frames: Annotated[str | None, typer.Option(help="Session frames START:STOP (stop exclusive).")] = None,
    fps: Annotated[float | None, typer.Option(
        help="Camera frame rate (Hz) when the track states none (an image-folder session); overrides the "
             "track's.")] = None,
    units: Annotated[str | None, typer.Option(help="C3D/TRC units: mm (default) or m.")] = None,
    status_channels: Annotated[bool | None, typer.Option(
        "--status-channels/--no-status-channels",
        help="C3D: per-dot status and camera-count analog channels (≤ 127 dots; default on).")] = None,
    up_axis: Annotated[str | None, typer.Option(
        help="Override the track's world up axis (x, y, z, -x, -y, -z).")] = None,
    subject: Annotated[str | None, typer.Option(
        help="C3D/TRC: subject name: SUBJECTS:NAMES, USES_PREFIXES = 1 and labels NAME:label (Vicon Nexus "
             "style).")] = None,
    model: Annotated[Path | None, typer.Option(
        help="OpenSim: attach the markers to this model instead of generating one.")] = None,
    levels: Annotated[str | None, typer.Option(
        help="OpenSim: vertebral levels the tape spans, e.g. T10:S1 (default: from the tape length).")] = None,
    reference: Annotated[str | None, typer.Option(
        help="OpenSim: session frames START:STOP of a still reference posture (angles 0) to average.")] = None,
    spine_dof: Annotated[str | None, typer.Option(
        help="OpenSim: lateral bending/axial rotation per level: regularised (default), free or coupled.")] = None,
    skin_depth: Annotated[float | None, typer.Option(
        help="OpenSim: depth (m) of the joint centres under the tape for a nominal-size spine (default "
             "0.07).")] = None,
    s1_body: Annotated[str | None, typer.Option(
        help="OpenSim --model: the body that is S1 (default: a sacrum body, else the pelvis or the parent "
             "of the lowest lumbar body).")] = None,
    model_markers: Annotated[bool | None, typer.Option(
        "--model-markers", help="OpenSim --model: use the model's own markers named like the dots (a model "
                                "this tool wrote, then scaled or edited).")] = None,
    marker_map: Annotated[Path | None, typer.Option(
        help="OpenSim --model: CSV 'label,marker[,body]' naming the model marker of each dot.")] = None,
    plots: Annotated[bool | None, typer.Option(
        "--plots/--no-plots", help="OpenSim: write angle and error plots (PNG; default on).")] = None,
    config: Annotated[Path | None, typer.Option(help="TOML export config file; options here override it.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help=JSON_HELP)] = False,
) -> None:
    """Export TRACK's labelled dot trajectories (several outputs at once allowed)."""
    from spinemocap.config import read_config_file
    from spinemocap.export.export_config import resolve_export_config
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

    file_values: dict[str, Any] = read_config_file(config) if config is not None else {}
    given = {"c3d": c3d, "trc": trc, "opensim": opensim, "filter": filter_, "frames": frames, "fps": fps,
             "units": units, "status_channels": status_channels, "up_axis": up_axis, "subject": subject,
             "model": model, "levels": levels, "reference": reference, "spine_dof": spine_dof,
             "skin_depth": skin_depth, "s1_body": s1_body, "model_markers": model_markers, "marker_map": marker_map,
             "plots": plots}
    if exporter:
        given["exporter"] = {**file_values.get("exporter", {}), **{n: str(p) for n, p in _parse_exporters(exporter)}}
    cfg = resolve_export_config(file_values, given, source=str(config) if config else "<options>")
    echo = human_echo(as_json)

    jobs: list[tuple[str, Path, dict[str, Any]]] = []
    if cfg.c3d is not None:
        jobs.append(("c3d", cfg.c3d, {"units": cfg.units, "status_channels": cfg.status_channels,
                                      "subject": cfg.subject or ""}))
    if cfg.trc is not None:
        jobs.append(("trc", cfg.trc, {"units": cfg.units, "subject": cfg.subject or ""}))
    if cfg.opensim is not None:
        options: dict[str, Any] = {"model_path": cfg.model, "spine_dof": cfg.spine_dof,
                                   "skin_depth_m": cfg.skin_depth, "plots": cfg.plots, "s1_body": cfg.s1_body,
                                   "model_markers": cfg.model_markers, "marker_map": cfg.marker_map}
        if cfg.levels is not None:
            options["levels"] = parse_levels(cfg.levels)
        if cfg.reference is not None:
            start, stop = parse_frame_range(cfg.reference)
            if start is None or stop is None:
                raise UsageError("--reference needs both START and STOP")
            options["reference"] = (start, stop)
        if cfg.model is None and (cfg.s1_body or cfg.model_markers or cfg.marker_map):
            raise UsageError("--s1-body, --model-markers and --marker-map apply to --model")
        jobs.append(("opensim", cfg.opensim, options))
    elif cfg.model is not None or cfg.levels is not None or cfg.reference is not None:
        raise UsageError("--model, --levels and --reference apply to --opensim")
    jobs.extend((name, path, {}) for name, path in cfg.exporter.items())
    if not jobs:
        raise UsageError("nothing to export: give --c3d, --trc, --opensim or --exporter NAME=PATH")

    registry = Registry.load()
    records = [(name, path, registry.exporters.get(name), options) for name, path, options in jobs]
    check_export_outputs([(name, path, record.suffix == "") for name, path, record, _ in records])
    exporters = [(name, path, record.factory(), options) for name, path, record, options in records]
    loaded = read_track(track)
    trajectories = loaded.trajectories_at(cfg.fps)
    layout = loaded.layout
    if cfg.up_axis is not None:
        trajectories = with_up_axis(trajectories, cfg.up_axis)
    if cfg.frames is not None:
        trajectories = select_frames(trajectories, *parse_frame_range(cfg.frames))
    if cfg.filter is not None:
        cutoff, order = parse_filter(cfg.filter)
        trajectories = filter_trajectories(trajectories, cutoff, order)
    echo(f"{track}: {trajectories.n_frames} frames from {trajectories.first_frame}, "
         f"{len(trajectories.labels)} dots, {trajectories.rate_hz:g} Hz, up {trajectories.up_axis}")
    outputs: list[dict[str, Any]] = []
    for name, path, instance, options in exporters:
        log.info("exporting %s to %s", name, path)
        entry: dict[str, Any] = {"exporter": name, "path": str(path)}
        if name == "opensim":
            from spinemocap.cli.progress import progress_bar

            with progress_bar("inverse kinematics", trajectories.n_frames, quiet=quiet) as update:
                written = instance.export(trajectories, path, layout=layout,
                                          progress=lambda done, total: update(done), **options)
            entry["ik"] = _ik_report(path, echo)
        else:
            written = instance.export(trajectories, path, layout=layout, **options)
        entry["files"] = [str(f) for f in written]
        outputs.append(entry)
        for file in written:
            echo(f"wrote {file}")
    if as_json:
        emit_json("export", {"track": str(track), "frames": trajectories.n_frames,
                             "first_frame": trajectories.first_frame, "dots": len(trajectories.labels),
                             "rate_hz": trajectories.rate_hz, "up_axis": trajectories.up_axis, "outputs": outputs})


POOR_REGISTRATION_MM = 25.0
"""Registration RMS (tape vs model spine) above which ``export --opensim`` warns (14–17 mm on the
Christophy, passenger and Pose2Sim models with a nominal tape; 62 mm with ``--levels T4:S1`` on the
passenger model)."""
POOR_IK_MM = 10.0
"""IK marker RMS above which ``export --opensim`` warns."""


def _ik_report(folder: Path, echo: Any) -> dict[str, Any]:
    """Print (and return) the IK summary of an OpenSim export: RMS, frames solved, registration."""
    import json

    from spinemocap.export.opensim.export import SUMMARY_FILE

    summary = json.loads((folder / SUMMARY_FILE).read_text(encoding="utf-8"))
    report = {key: summary.get(key) for key in ("rms_mm", "solved_frames", "frames", "registration_rms_mm",
                                                "unmeasured_levels")}
    rms = report["rms_mm"]
    line = (f"inverse kinematics: {report['solved_frames']} of {report['frames']} frames solved, marker RMS "
            + (f"{rms:.2f} mm" if rms is not None else "n/a"))
    if report["registration_rms_mm"] is not None:
        line += f", registration RMS {report['registration_rms_mm']:.2f} mm"
    echo(line)
    registration = report["registration_rms_mm"]
    if registration is not None and registration > POOR_REGISTRATION_MM:
        log.warning("poor registration of the tape on the model: %.1f mm RMS (over %g mm); check --levels and "
                    "--s1-body", registration, POOR_REGISTRATION_MM)
    if rms is not None and rms > POOR_IK_MM:
        log.warning("poor inverse kinematics: marker RMS %.1f mm (over %g mm)", rms, POOR_IK_MM)
    if report["solved_frames"] is not None and report["frames"] and report["solved_frames"] < report["frames"]:
        log.warning("inverse kinematics failed on %d of %d frames", report["frames"] - report["solved_frames"],
                    report["frames"])
    return report


def register(app: typer.Typer) -> None:
    app.command("export")(export)
