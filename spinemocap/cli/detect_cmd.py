"""``spinemocap detect``: tape masks and hole centres for every camera and frame of a session."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer

from spinemocap.cli.summary_json import JSON_HELP, emit_json, human_echo
from spinemocap.errors import SessionError, UsageError
from spinemocap.types import Dots2D, FrameDetections

if TYPE_CHECKING:
    from spinemocap.plugin.registry import Registry

log = logging.getLogger(__name__)


def parse_options(pairs: list[str] | None, what: str) -> dict[str, Any]:
    """``KEY=VALUE`` pairs → options; values are JSON where they parse (``2``, ``0.5``, ``true``), else text."""
    options: dict[str, Any] = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"{what} {pair!r}: expected KEY=VALUE")
        try:
            options[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            options[key.strip()] = value
    return options


def build_detector(registry: Registry, kind: str, name: str, options: dict[str, Any]) -> Any:
    """Build a tape or dot detector from the registry; bad options are a usage error."""
    record = registry.tape_detectors.get(name) if kind == "tape" else registry.dot_detectors.get(name)
    try:
        return record.factory(**options)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{kind} detector {name!r}: bad options {sorted(options)}: {exc}") from None


def draw_overlay(image: np.ndarray, mask: np.ndarray | None, dots: Dots2D) -> np.ndarray:
    """``image`` (RGB) with the mask outline (yellow) and the dots (green ≥ 0.8 score, orange below)."""
    import cv2

    out = np.ascontiguousarray(image.copy())
    thickness = max(1, round(max(out.shape[:2]) / 1200))
    if mask is not None and mask.any():
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, (255, 220, 0), thickness, cv2.LINE_AA)
    for (u, v), diameter, score in zip(dots.centres_px, dots.diameter_px, dots.score, strict=True):
        colour = (0, 230, 0) if score >= 0.8 else (255, 140, 0)
        centre = (round(u * 16), round(v * 16))
        cv2.circle(out, centre, max(round(diameter * 8 + 3 * 16), 16), colour, thickness, cv2.LINE_AA, 4)
    return out


def detect(
    session: Annotated[Path, typer.Argument(help="Session folder (calibration.toml + videos/ or images/).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Detections file to write (.npz).")],
    frames: Annotated[str | None, typer.Option(help="START:STOP[:STEP] (stop exclusive), or one frame.")] = None,
    cameras: Annotated[str | None, typer.Option(help="Comma-separated camera names (default: all).")] = None,
    detector: Annotated[str, typer.Option(help="Tape detector plugin.")] = "classical",
    weights: Annotated[Path | None, typer.Option(help="Weights/colour-model file for the tape detector.")] = None,
    option: Annotated[list[str] | None, typer.Option(help="Tape detector option KEY=VALUE (repeatable).")] = None,
    dots: Annotated[str, typer.Option("--dots", help="Dot detector plugin.")] = "centroid",
    dot_option: Annotated[list[str] | None, typer.Option(help="Dot detector option KEY=VALUE (repeatable).")] = None,
    learn_colour: Annotated[int, typer.Option(
        help="Learn the tape's colour from this many frames first (detectors that can; 0: per image).")] = 3,
    masks: Annotated[bool, typer.Option("--masks", help="Store the tape masks in the file.")] = False,
    overlay: Annotated[Path | None, typer.Option(help="Write overlay images (mask outline, dots) here.")] = None,
    trim: Annotated[bool, typer.Option("--trim", help="Trim cameras to the shortest frame count.")] = False,
    translation_unit: Annotated[str, typer.Option(
        help="Unit of the calibration's translations: m or mm (Anipose writes the board's unit).")] = "m",
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    as_json: Annotated[bool, typer.Option("--json", help=JSON_HELP)] = False,
) -> None:
    """Find the tape and its holes in every camera image of SESSION; write them to OUT."""
    import cv2

    from spinemocap import __version__
    from spinemocap.cli.progress import progress_bar
    from spinemocap.config import FrameRange
    from spinemocap.io.detections import DetectionsMeta, build_detections, write_detections
    from spinemocap.io.outputs import check_distinct, check_output_dir, check_output_file
    from spinemocap.io.session import FrameReadError, log_session, open_session
    from spinemocap.pipeline import learn_from_session
    from spinemocap.plugin.registry import Registry
    from spinemocap.stages.detect import detect_frame

    if learn_colour < 0:
        raise UsageError("--learn-colour must be ≥ 0")
    check_output_file(out, option="--out")
    if overlay is not None:
        check_output_dir(overlay, option="--overlay")
        check_distinct({"--out": out, "--overlay": overlay}, folders=frozenset({"--overlay"}))
    tape_options = parse_options(option, "--option")
    if weights is not None:
        tape_options["weights"] = str(weights)
    dot_options = parse_options(dot_option, "--dot-option")
    camera_list = [c.strip() for c in cameras.split(",") if c.strip()] if cameras else None
    registry = Registry.load()
    tape_detector = build_detector(registry, "tape", detector, tape_options)
    dot_detector = build_detector(registry, "dot", dots, dot_options)
    notes: list[str] = []
    with open_session(session, cameras=camera_list, trim=trim, translation_unit=translation_unit) as sess:
        indices = list((FrameRange.parse(frames) if frames else FrameRange()).indices(sess.n_frames))
        log_session(sess)
        if not indices:
            raise SessionError(f"no frames selected (the session has {sess.n_frames})", path=session)
        if learn_colour and weights is None and hasattr(tape_detector, "learn"):
            tape_detector, note = learn_from_session(tape_detector, sess, indices, learn_colour)
            notes.append(f"tape colour {note}")
            if note.startswith("not learned"):
                typer.echo(f"note: {notes[-1]}; colours found per image", err=True)
        results: list[FrameDetections] = []
        failed: dict[str, str] = {}
        n_cams = len(sess.camera_names)
        seconds = 0.0
        with progress_bar("detecting", total=len(indices), quiet=quiet) as update:
            for done, (index, images) in enumerate(sess.iter_frames(indices), start=1):
                if isinstance(images, FrameReadError):
                    failed[str(index)] = str(images)
                    log.info("frame %d unreadable: %s", index, images)
                    results.append(FrameDetections((Dots2D.empty(),) * n_cams, (None,) * n_cams))
                else:
                    t0 = time.perf_counter()
                    found = detect_frame(images, tape_detector, dot_detector, keep_masks=masks or overlay is not None)
                    seconds += time.perf_counter() - t0
                    log.debug("frame %d: holes per camera %s", index, [len(d) for d in found.dots])
                    if overlay is not None:
                        for name, image, mask, d in zip(sess.camera_names, images, found.masks, found.dots,
                                                        strict=True):
                            target = overlay / name / f"{index:06d}.jpg"
                            target.parent.mkdir(parents=True, exist_ok=True)
                            cv2.imwrite(str(target), draw_overlay(image, mask, d)[:, :, ::-1])
                    if not masks:
                        found = FrameDetections(found.dots, (None,) * n_cams)
                    results.append(found)
                update(done, len(failed))
        meta = DetectionsMeta(
            spinemocap_version=__version__, session=str(session), camera_names=list(sess.camera_names),
            image_sizes_px=[tuple(cam.size_px) for cam in sess.rig], tape_detector=detector,
            tape_detector_options=tape_options, dot_detector=dots, dot_detector_options=dot_options,
            failed=failed, notes=notes,
        )
    write_detections(out, build_detections(meta, indices, results))
    counts = np.array([[len(d) for d in fd.dots] for fd in results])
    n_ok = len(indices) - len(failed)
    echo = human_echo(as_json)
    echo(f"frames: {n_ok} detected, {len(failed)} unreadable (of {len(indices)})")
    for name, column in zip(meta.camera_names, counts.T, strict=True):
        echo(f"  {name:<12} dots per frame: mean {column.mean():.1f}, min {column.min()}, max {column.max()}")
    if n_ok:
        echo(f"time: {1e3 * seconds / (n_ok * n_cams):.1f} ms per image (detection only)")
    echo(f"wrote {out}")
    if as_json:
        emit_json("detect", {
            "frames": len(indices), "detected": n_ok, "unreadable": len(failed), "unreadable_frames": failed,
            "cameras": {name: {"dots_mean": float(column.mean()), "dots_min": int(column.min()),
                               "dots_max": int(column.max())}
                        for name, column in zip(meta.camera_names, counts.T, strict=True)},
            "ms_per_image": 1e3 * seconds / (n_ok * n_cams) if n_ok else None, "notes": notes, "output": str(out)})


def register(app: typer.Typer) -> None:
    app.command("detect")(detect)
