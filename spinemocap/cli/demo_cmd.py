"""``spinemocap demo``: render a small synthetic capture, track it, export C3D, report the error."""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Annotated

import typer


def demo(
    out: Annotated[Path | None, typer.Argument(help="Folder for the capture and results (default: a temp folder).")] = None,
    frames: Annotated[int, typer.Option(help="Frames to render and track.")] = 10,
    preset: Annotated[str, typer.Option(help="Rig preset: small or paper.")] = "small",
    occluders: Annotated[str, typer.Option(help="Occluder preset or ball count.")] = "none",
    mrf: Annotated[str, typer.Option(help="MRF variant.")] = "fast",
    seed: Annotated[int, typer.Option(help="Random seed of the capture.")] = 0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """The built-in demo: synth → track → export C3D → evaluate against ground truth."""
    from spinemocap.cli.progress import progress_bar
    from spinemocap.cli.track_cmd import summary_lines
    from spinemocap.config import FrameRange, resolve_config
    from spinemocap.evaluation.tracks import evaluate_track, format_evaluation
    from spinemocap.io.outputs import check_output_dir
    from spinemocap.plugin.registry import Registry
    from spinemocap.synth import make_capture
    from spinemocap.tracking import Progress, run_track

    if out is not None:
        check_output_dir(out, option="OUT")
    registry = Registry.load()
    root = out if out is not None else Path(tempfile.mkdtemp(prefix="spinemocap-demo-"))
    session = root / "session"
    typer.echo(f"rendering a {preset} synthetic capture ({frames} frames) into {session}")
    with progress_bar("rendering", total=frames, quiet=quiet) as update:
        make_capture(session, preset=preset, n_frames=frames, occluders=occluders, seed=seed,
                     progress=lambda done, total: update(done, 0, total))
    config = resolve_config({"mrf": mrf, "frames": FrameRange(start=0, stop=frames).model_dump()})
    track_path = root / "track.npz"
    with progress_bar("tracking", quiet=quiet) as update:
        track = run_track(session, track_path, config, restart=True, registry=registry,
                          progress=lambda p: update(p.done, p.failed, p.total) if isinstance(p, Progress) else None)
    for line in summary_lines(track):
        typer.echo(line)
    c3d_path = root / "track.c3d"
    registry.exporters.get("c3d").factory().export(track.trajectories, c3d_path)
    typer.echo(f"wrote {track_path} and {c3d_path}")
    typer.echo("")
    typer.echo("accuracy against the ground truth:")
    for line in format_evaluation(evaluate_track(track, session)):
        typer.echo(line)


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
