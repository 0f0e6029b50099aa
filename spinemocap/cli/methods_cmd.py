"""``spinemocap methods [NAME]``: the shipped method presets, or one of them as TOML."""

from __future__ import annotations

from typing import Annotated

import typer


def methods(
    name: Annotated[str | None, typer.Argument(help="A preset to print as TOML (copy it, edit it, pass it "
                                               "with track --config FILE).")] = None,
) -> None:
    """List the method presets of spinemocap track --method, or print one as TOML."""
    from spinemocap.methods import method_description, method_names, method_text

    if name is not None:
        typer.echo(method_text(name), nl=False)
        return
    names = method_names()
    width = max(len(n) for n in names)
    for preset in names:
        typer.echo(f"{preset:<{width}}  {method_description(preset)}")
    typer.echo("\nspinemocap methods NAME prints one as TOML; spinemocap track SESSION --method NAME uses it "
               "(docs/methods.md).")


def register(app: typer.Typer) -> None:
    app.command("methods")(methods)
