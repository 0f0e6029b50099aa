"""``spinemocap inspect TRACK``: overlays, plots and an HTML report."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spinemocap.io.track import read_track


def inspect(
    track: Annotated[Path, typer.Argument(help="Track file.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("inspect"),
    session: Annotated[Path | None, typer.Option(help="Session folder (default: the one in the track).")] = None,
    overlays: Annotated[int, typer.Option(help="Number of frames to overlay.")] = 6,
) -> None:
    """Write reprojected-dot overlays, trajectory/residual/status plots and report.html."""
    from spinemocap.evaluation.inspect import inspect as run
    from spinemocap.io.outputs import check_output_dir

    check_output_dir(out, option="--out")
    report = run(read_track(track), out, session=session, n_overlays=overlays)
    typer.echo(f"wrote {report}")


def register(app: typer.Typer) -> None:
    app.command("inspect")(inspect)
