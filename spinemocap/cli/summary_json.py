"""``--json``: one machine-readable summary object on stdout; the human lines go to stderr then.

Every object has ``"command"`` (the command's name) and ``"spinemocap_version"``; the other keys are
listed per command in ``docs/cli.md``. Non-finite numbers are written as ``null``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

import typer

from spinemocap import __version__


def clean(value: Any) -> Any:
    """``value`` with NaN/inf → None, NumPy scalars → Python numbers, tuples → lists, paths → str."""
    if isinstance(value, dict):
        return {str(k): clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [clean(v) for v in value]
    if hasattr(value, "item") and callable(value.item):  # NumPy scalar
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    return str(value)


def emit_json(command: str, summary: dict[str, Any]) -> None:
    typer.echo(json.dumps({"command": command, "spinemocap_version": __version__, **clean(summary)},
                          allow_nan=False))


def human_echo(as_json: bool) -> Callable[[str], None]:
    """``echo(line)``: stdout normally, stderr when stdout carries the JSON summary."""
    return lambda line: typer.echo(line, err=as_json)


JSON_HELP = "Print a machine-readable JSON summary on stdout (the usual lines go to stderr)."
