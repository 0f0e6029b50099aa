"""``spinemocap annotate export SESSION``: the frames a person labels for a real-recording evaluation."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from spinemocap.errors import UsageError

annotate_app = typer.Typer(help="Manual hole annotations for evaluating real recordings.", no_args_is_help=True)


@annotate_app.command("export")
def export(
    session: Annotated[Path, typer.Argument(help="Session folder (calibration.toml + videos/ or images/).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the frames to label.")],
    every: Annotated[int, typer.Option(help="Every N-th frame (the paper labelled every 50th).")] = 50,
    layout: Annotated[str, typer.Option(help="Layout name or JSON file (the keypoint names).")] = "kinesio-5cm",
    rows: Annotated[int | None, typer.Option(help="Row count for named layouts.")] = None,
) -> None:
    """Write OUT/<camera>/<frame>.png for every N-th frame, a CSV to fill in and a COCO keypoint file
    (for CVAT / Label Studio) that names the layout's dots; `evaluate --annotations` reads either back."""
    import cv2

    from spinemocap.evaluation.annotations import CSV_COLUMNS, image_name
    from spinemocap.io.atomic import write_atomic, write_text_atomic
    from spinemocap.io.layout_file import resolve_layout
    from spinemocap.io.outputs import check_output_dir
    from spinemocap.io.session import FrameReadError, open_session
    from spinemocap.plugin.registry import Registry

    if every < 1:
        raise UsageError("--every must be ≥ 1")
    check_output_dir(out, option="--out")
    tape = resolve_layout(layout, rows=rows, layouts=Registry.load().layouts)
    images: list[dict[str, object]] = []
    with open_session(session) as sess:
        frames = list(range(0, sess.n_frames, every))
        for index, frame_images in sess.iter_frames(frames):
            if isinstance(frame_images, FrameReadError):
                typer.echo(f"warning: frame {index} unreadable, skipped: {frame_images}", err=True)
                continue
            for name, image in zip(sess.camera_names, frame_images, strict=True):
                relative = image_name(name, index)
                target = out / relative
                target.parent.mkdir(parents=True, exist_ok=True)

                ok, encoded = cv2.imencode(".png", image[:, :, ::-1])
                if not ok:
                    raise UsageError(f"cannot encode camera {name} frame {index} as PNG")
                write_atomic(target, lambda tmp, data=encoded.tobytes(): tmp.write_bytes(data))
                height, width = image.shape[:2]
                images.append({"id": len(images) + 1, "file_name": relative, "width": width, "height": height})
    coco = {"images": images, "annotations": [],
            "categories": [{"id": 1, "name": "tape", "keypoints": list(tape.labels), "skeleton": []}]}
    write_text_atomic(out / "coco_keypoints.json", json.dumps(coco, indent=1))
    write_text_atomic(out / "annotations.csv", ",".join(CSV_COLUMNS) + "\n")
    typer.echo(f"wrote {len(images)} images ({len(frames)} frames every {every}) to {out}; label the hole centres "
               f"in {out / 'annotations.csv'} (camera,frame,label,u,v; pixels, centres at integers) or import "
               f"{out / 'coco_keypoints.json'} into CVAT / Label Studio")


def register(app: typer.Typer) -> None:
    app.add_typer(annotate_app, name="annotate")
