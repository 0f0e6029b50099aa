"""``spinemocap plugins``: every plugin kind, name, source, and availability."""

from __future__ import annotations

import typer

from spinemocap.plugin.registry import Registry


def plugins() -> None:
    """List every plugin of every kind: name, source, available or why not."""
    registry = Registry.load()
    everything = [e for entries in registry.kinds().values() for e in entries]
    name_w = max([16, *(len(e.record.name) for e in everything)])
    source_w = max([44, *(len(e.source) for e in everything)])
    for kind, entries in registry.kinds().items():
        typer.echo(f"{kind}:")
        listed = list(entries)
        if not listed:
            typer.echo("  (none)")
        for entry in listed:
            state = "available" if entry.available else f"unavailable: {entry.unavailable_reason}"
            typer.echo(f"  {entry.record.name:<{name_w}} {entry.source:<{source_w}} {state}")
            if entry.record.description:
                typer.echo(f"  {'':<{name_w}} {entry.record.description}")


def register(app: typer.Typer) -> None:
    app.command("plugins")(plugins)
