"""``spinemocap evaluate TRACK GROUND_TRUTH``: errors in mm against ground truth."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from spinemocap.errors import TrackFileError
from spinemocap.evaluation.tracks import Evaluation, evaluate_positions, format_evaluation
from spinemocap.io.atomic import write_text_atomic
from spinemocap.io.track import Track, read_track


def evaluate_track(track: Track, ground_truth_path: str | Path) -> Evaluation:
    """Evaluate a track against the ground truth of a synthetic session (or its GT folder)."""
    from spinemocap.io.ground_truth import load_ground_truth

    gt = load_ground_truth(ground_truth_path)
    if tuple(gt.labels) != tuple(track.meta.labels):
        raise TrackFileError(f"ground truth has dots {len(gt.labels)} ({gt.labels[0]}…), the track "
                             f"{len(track.meta.labels)} ({track.meta.labels[0]}…): not the same layout",
                             path=ground_truth_path)
    frames = track.frames
    if len(frames) and frames.max() >= len(gt.dots_m):
        raise TrackFileError(f"track frame {int(frames.max())} is beyond the ground truth's {len(gt.dots_m)} frames",
                             path=ground_truth_path)
    cams = [list(gt.camera_names).index(n) for n in track.rig.names if n in gt.camera_names]
    views = gt.visible[frames][:, :, cams].sum(axis=-1)
    return evaluate_positions(frames, track.positions_m, track.status, gt.dots_m[frames], views)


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
