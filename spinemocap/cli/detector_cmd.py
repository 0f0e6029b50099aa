"""``spinemocap detector train``: train a tape detector on synthetic renders or annotated images."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from spinemocap.errors import PluginError, UsageError


def train(
    data: Annotated[list[Path], typer.Argument(help="Synthetic captures (with ground_truth/), COCO .json files, "
                                                    "or folders with annotations.json; plain sessions for "
                                                    "the classical detector.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Weights file to write.")],
    detector: Annotated[str, typer.Option(help="Tape detector plugin to train.")] = "maskrcnn",
    epochs: Annotated[int, typer.Option(min=1, help="Training epochs.")] = 20,
    batch_size: Annotated[int, typer.Option(min=1, help="Images per step.")] = 2,
    lr: Annotated[float, typer.Option(min=0.0, help="Learning rate.")] = 1e-3,
    time_limit: Annotated[float | None, typer.Option(help="Stop after this many minutes (checkpointed).")] = None,
    val_fraction: Annotated[float, typer.Option(min=0.0, max=0.9, help="Frames held out for validation.")] = 0.2,
    image_size: Annotated[int, typer.Option(help="Long side of the working images, px.")] = 640,
    backbone: Annotated[str, typer.Option(help="mobilenet_v3 (CPU-friendly) or resnet50.")] = "mobilenet_v3",
    max_frames: Annotated[int | None, typer.Option(help="At most this many frames per capture.")] = None,
    device: Annotated[str, typer.Option(help="auto, cpu or cuda.")] = "auto",
    threads: Annotated[int | None, typer.Option(help="CPU threads for torch.")] = None,
    seed: Annotated[int, typer.Option(help="Random seed (order, augmentation, split).")] = 0,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from OUT.checkpoint (same data).")] = False,
    init_weights: Annotated[Path | None, typer.Option(
        "--init-weights", help="Start from this weights file (e.g. to train on new data); 'shipped': from the "
                               "weights that ship with the maskrcnn detector (fine-tune them).")] = None,
    allow_download: Annotated[bool, typer.Option(
        "--allow-download", help="Start from torchvision's pretrained weights (downloads them).")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Train a tape detector and write its weights (use them with --detector NAME --weights OUT)."""
    from spinemocap.cli.detect_cmd import build_detector
    from spinemocap.cli.progress import progress_bar
    from spinemocap.io.outputs import check_output_file

    check_output_file(out, option="--out")
    for path in data:
        if not path.exists():
            raise UsageError(f"training data not found: {path}")
    options: dict[str, Any] = {}
    if detector == "maskrcnn":
        options = {"backbone": backbone, "image_size": image_size, "device": device, "threads": threads,
                   "allow_download": allow_download}
    if init_weights is not None:
        if detector != "maskrcnn":
            raise UsageError("--init-weights is for the maskrcnn detector")
        if str(init_weights) != "shipped" and not init_weights.is_file():
            raise UsageError(f"initial weights not found: {init_weights}")
    from spinemocap.plugin.registry import Registry

    model = build_detector(Registry.load(), "tape", detector, options)
    if not hasattr(model, "train"):
        raise PluginError(f"tape detector {detector!r} cannot be trained")
    last_epoch: list[str] = []

    with progress_bar("loading, then training", quiet=quiet) as update:

        def on_load(where: str, done: int, total: int) -> None:
            update(done, 0, total)

        def on_progress(p: Any) -> None:
            update((p.epoch - 1) * p.steps + p.step, 0, p.epochs * p.steps)
            if p.kind == "epoch":
                iou = "n/a" if p.val_iou is None else f"{p.val_iou:.4f}"
                line = f"epoch {p.epoch}/{p.epochs}: loss {p.loss:.4f}, validation IoU {iou}, {p.elapsed_s:.0f} s"
                last_epoch.append(line)
                typer.echo(line, err=quiet)

        report = model.train(data, out, epochs=epochs, batch_size=batch_size, lr=lr,
                             time_limit_s=None if time_limit is None else 60.0 * time_limit,
                             val_fraction=val_fraction, seed=seed, max_frames=max_frames, resume=resume,
                             progress=on_progress, load_progress=on_load,
                             **({} if init_weights is None else {"init_weights": init_weights}))
    if report.stopped_by_time:
        typer.echo(f"stopped by the time limit after {report.elapsed_s / 60:.1f} min; continue with --resume")
    if report.best_val_iou is not None:
        typer.echo(f"best validation IoU {report.best_val_iou:.4f}")
    typer.echo(f"wrote {out}")


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="Train tape detectors.", no_args_is_help=True)
    group.command("train")(train)
    app.add_typer(group, name="detector")
