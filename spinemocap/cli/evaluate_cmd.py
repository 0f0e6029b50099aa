"""``spinemocap evaluate TRACK GROUND_TRUTH``: errors in mm against ground truth."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from spinemocap.evaluation.tracks import evaluate_track, format_evaluation
from spinemocap.io.atomic import write_text_atomic
from spinemocap.io.track import read_track


def evaluate(
    track: Annotated[Path, typer.Argument(help="Track file.")],
    ground_truth: Annotated[Path, typer.Argument(help="Synthetic session folder with ground truth.")],
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the numbers as JSON.")] = None,
) -> None:
    """Per-frame and overall mean/median/p95 errors (mm), completeness, label accuracy, by views."""
    ev = evaluate_track(read_track(track), ground_truth)
    for line in format_evaluation(ev):
        typer.echo(line)
    if json_out is not None:
        write_text_atomic(json_out, json.dumps(ev.to_dict(), indent=2, allow_nan=True))
        typer.echo(f"wrote {json_out}")


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)
