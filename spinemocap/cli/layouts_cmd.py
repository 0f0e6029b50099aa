"""``spinemocap layouts``: list layouts, or show one as a table and a PNG picture."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from spinemocap.errors import OutputError, UsageError
from spinemocap.io.layout_file import resolve_layout
from spinemocap.plugin.registry import Registry


def layouts(
    name: Annotated[str | None, typer.Argument(help="Layout name or JSON file to show.")] = None,
    rows: Annotated[int | None, typer.Option(help="Row count for named layouts.")] = None,
    png: Annotated[Path | None, typer.Option(help="Save a picture of dots and edges to this PNG.")] = None,
) -> None:
    """List tape layouts, or show one (dots, derived edges, LP bounds)."""
    registry = Registry.load()
    if name is None:
        if rows is not None or png is not None:
            raise UsageError("--rows and --png apply when showing one layout: spinemocap layouts NAME ...")
        entries = list(registry.layouts)
        name_w = max([16, *(len(e.record.name) for e in entries)])
        source_w = max([40, *(len(e.source) for e in entries)])
        for entry in entries:
            state = "" if entry.available else f"  (unavailable: {entry.unavailable_reason})"
            typer.echo(f"{entry.record.name:<{name_w}} {entry.source:<{source_w}} {entry.record.description}{state}")
        return
    layout = resolve_layout(name, rows=rows, layouts=registry.layouts)
    info = layout.describe()
    for key, value in info.items():
        typer.echo(f"{key:<22} {value}")
    typer.echo("")
    typer.echo(f"{'label':<8} {'row':>4} {'x_mm':>8} {'y_mm':>8}")
    for label, row, (x, y) in zip(layout.labels, layout.rows, layout.xy_mm, strict=True):
        typer.echo(f"{label:<8} {row:>4} {x:>8.2f} {y:>8.2f}")
    if png is not None:
        from spinemocap.evaluation.plotting import plot_layout

        try:
            plot_layout(layout, png)
        except OSError as exc:
            raise OutputError(f"cannot write the PNG: {exc.strerror or exc}", path=png) from None
        typer.echo(f"wrote {png}")


def register(app: typer.Typer) -> None:
    app.command("layouts")(layouts)
