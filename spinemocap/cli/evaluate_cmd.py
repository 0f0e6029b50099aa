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
    ground_truth: Annotated[Path | None, typer.Argument(
        help="Synthetic session folder with ground truth (or give --annotations).")] = None,
    annotations: Annotated[Path | None, typer.Option(
        help="Manual 2D hole annotations (CSV camera,frame,label,u,v or COCO keypoint JSON), triangulated.")] = None,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write the numbers as JSON.")] = None,
) -> None:
    """Per-frame and overall mean/median/p95 errors (mm), completeness, label accuracy, by views."""
    from spinemocap.errors import UsageError

    if (ground_truth is None) == (annotations is None):
        raise UsageError("give either GROUND_TRUTH (a synthetic session) or --annotations FILE")
    if json_out is not None:
        from spinemocap.io.outputs import check_output_file

        check_output_file(json_out, option="--json")
    loaded = read_track(track)
    if annotations is not None:
        from spinemocap.evaluation.annotations import (
            evaluate_against_annotations,
            format_annotation_summary,
            read_annotations,
        )

        ev, points = evaluate_against_annotations(loaded, read_annotations(annotations), source=annotations)
        for line in format_annotation_summary(points):
            typer.echo(line)
    else:
        assert ground_truth is not None
        ev = evaluate_track(loaded, ground_truth)
    for line in format_evaluation(ev):
        typer.echo(line)
    if json_out is not None:
        write_text_atomic(json_out, json.dumps(ev.to_dict(), indent=2, allow_nan=True))
        typer.echo(f"wrote {json_out}")


def register(app: typer.Typer) -> None:
    app.command("evaluate")(evaluate)
