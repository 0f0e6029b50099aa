"""Evaluation on real recordings: manual 2D annotations of the holes, triangulated (docs/evaluation.md).

The studio ground truth of the paper is exactly this: every N-th frame, a person clicks the centre
of every visible hole in every camera; the clicks are triangulated and the tracked dots are compared
with the result. Two annotation formats are read:

* a CSV with the header ``camera,frame,label,u,v`` (distorted pixels, OpenCV's convention: pixel
  centres at integers), one row per click;
* COCO keypoints JSON as CVAT and Label Studio export it: ``categories[0].keypoints`` are the tape
  labels, each image's ``file_name`` is ``<camera>/<frame>.<ext>`` (what ``spinemocap annotate
  export`` writes), each annotation's ``keypoints`` are ``u, v, visibility`` triples (0 = not
  labelled). COCO pixel coordinates put the image corner at 0, so 0.5 px is subtracted.

:func:`triangulate_annotations` gives each labelled dot seen in at least two cameras a 3D position,
its reprojection error and its first-order 3D uncertainty (pixel noise estimated from the
residuals, propagated through the projection Jacobians); :func:`evaluate_against_annotations`
compares a track with them in the same :class:`~spinemocap.evaluation.tracks.Evaluation` as the
synthetic ground truth.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np
from numpy.typing import NDArray

from spinemocap._arrays import set_frozen
from spinemocap.errors import InputError
from spinemocap.evaluation.tracks import Evaluation, evaluate_positions
from spinemocap.geometry import Rig
from spinemocap.geometry.projector import Projector
from spinemocap.io._files import read_text_limited
from spinemocap.io.track import Track

FloatArray = NDArray[np.float64]
MAX_ANNOTATION_BYTES = 200_000_000
CSV_COLUMNS = ("camera", "frame", "label", "u", "v")


@dataclass(frozen=True, slots=True, eq=False)
class Annotations2D:
    """Clicked hole centres: one row per (camera, frame, label).

    cameras, labels : (N,) str; frames : (N,) int; uv_px : (N, 2) distorted pixels
    """

    cameras: tuple[str, ...]
    frames: NDArray[np.int64]
    labels: tuple[str, ...]
    uv_px: FloatArray

    def __post_init__(self) -> None:
        n = len(self.cameras)
        set_frozen(self, "frames", np.asarray(self.frames, dtype=np.int64), dtype=np.int64, shape=(n,))
        set_frozen(self, "uv_px", np.asarray(self.uv_px, dtype=float).reshape(-1, 2), shape=(n, 2))
        if len(self.labels) != n:
            raise ValueError("one label per annotation")

    def __len__(self) -> int:
        return len(self.cameras)


@dataclass(frozen=True, slots=True, eq=False)
class AnnotatedPoints:
    """Triangulated annotations of the frames ``frames`` and the layout's dots.

    positions_m : (T, D, 3) NaN where fewer than two cameras were annotated
    views : (T, D) annotated cameras per dot
    reproj_px : (T, D) RMS reprojection error of the triangulated point
    sigma_mm : (T, D) first-order 3D uncertainty (RMS over the axes) from the pixel noise
    pixel_sigma_px : the pixel noise estimated from all residuals
    """

    frames: NDArray[np.int64]
    positions_m: FloatArray
    views: NDArray[np.int64]
    reproj_px: FloatArray
    sigma_mm: FloatArray
    pixel_sigma_px: float


def read_annotations(path: str | Path) -> Annotations2D:
    """Read a CSV (``camera,frame,label,u,v``) or COCO-keypoint JSON annotation file."""
    path = Path(path)
    if not path.is_file():
        raise InputError("annotation file not found", path=path)
    text = read_text_limited(path, max_bytes=MAX_ANNOTATION_BYTES, error=InputError, kind="annotation")
    if path.suffix.lower() == ".json":
        return _read_coco(text, path)
    return _read_csv(text, path)


def _number(value: str, what: str, path: Path, row: int) -> float:
    try:
        number = float(value)
    except ValueError:
        raise InputError(f"row {row}: {what} {value!r} is not a number", path=path) from None
    if not math.isfinite(number):
        raise InputError(f"row {row}: {what} must be finite", path=path)
    return number


def _read_csv(text: str, path: Path) -> Annotations2D:
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    if header is None or tuple(h.strip().lower() for h in header) != CSV_COLUMNS:
        raise InputError(f"the first row must be the header {','.join(CSV_COLUMNS)}", path=path)
    cameras, frames, labels, uv = [], [], [], []
    for row_no, row in enumerate(reader, start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != len(CSV_COLUMNS):
            raise InputError(f"row {row_no}: expected {len(CSV_COLUMNS)} columns, got {len(row)}", path=path)
        frame = _number(row[1], "frame", path, row_no)
        if frame < 0 or frame != int(frame):
            raise InputError(f"row {row_no}: frame must be a whole number ≥ 0, got {row[1]!r}", path=path)
        cameras.append(row[0].strip())
        frames.append(int(frame))
        labels.append(row[2].strip())
        uv.append((_number(row[3], "u", path, row_no), _number(row[4], "v", path, row_no)))
    return Annotations2D(tuple(cameras), np.array(frames, dtype=np.int64), tuple(labels),
                         np.array(uv, dtype=float).reshape(-1, 2))


def image_name(camera: str, frame: int, suffix: str = ".png") -> str:
    """The annotation image name of a camera's frame: ``<camera>/<frame:06d><suffix>``."""
    return f"{camera}/{frame:06d}{suffix}"


def _camera_frame(file_name: str, path: Path) -> tuple[str, int]:
    parts = PurePosixPath(file_name.replace("\\", "/")).parts
    if len(parts) < 2 or not PurePosixPath(parts[-1]).stem.isdigit():
        raise InputError(f"image {file_name!r}: expected <camera>/<frame>.<ext> (as `spinemocap annotate export` "
                         "names them)", path=path)
    return parts[-2], int(PurePosixPath(parts[-1]).stem)


def _read_coco(text: str, path: Path) -> Annotations2D:
    try:
        doc = json.loads(text)
        categories = doc["categories"]
        names = [str(k) for k in categories[0]["keypoints"]]
        images = {img["id"]: _camera_frame(str(img["file_name"]), path) for img in doc["images"]}
        annotations = doc["annotations"]
    except (json.JSONDecodeError, KeyError, IndexError, TypeError) as exc:
        raise InputError(f"not a COCO keypoint file ({type(exc).__name__}: {exc})", path=path) from None
    cameras, frames, labels, uv = [], [], [], []
    for k, ann in enumerate(annotations):
        try:
            camera, frame = images[ann["image_id"]]
            values = [float(v) for v in ann["keypoints"]]
        except (KeyError, TypeError, ValueError):
            raise InputError(f"annotation {k}: needs an image_id of a listed image and numeric keypoints",
                             path=path) from None
        if len(values) != 3 * len(names):
            raise InputError(f"annotation {k}: {len(values)} keypoint values, expected 3 × {len(names)}", path=path)
        for j, label in enumerate(names):
            u, v, flag = values[3 * j: 3 * j + 3]
            if flag <= 0:
                continue
            if not (math.isfinite(u) and math.isfinite(v)):
                raise InputError(f"annotation {k}, {label}: coordinates must be finite", path=path)
            cameras.append(camera)
            frames.append(frame)
            labels.append(label)
            uv.append((u - 0.5, v - 0.5))
    return Annotations2D(tuple(cameras), np.array(frames, dtype=np.int64), tuple(labels),
                         np.array(uv, dtype=float).reshape(-1, 2))


def annotations_from_ground_truth(session: str | Path, *, every: int = 50, noise_px: float = 0.5,
                                  seed: int = 0) -> Annotations2D:
    """Clicks a careful annotator would make on a rendered capture: every ``every``-th frame, each
    visible hole's true centre in every camera plus Gaussian noise of ``noise_px`` per axis (seeded).

    The studio protocol of the paper on synthetic data, so that :func:`evaluate_against_annotations`
    can be compared with the exact ground truth (``spinemocap benchmark paper``; a test).
    """
    from spinemocap.io.ground_truth import load_ground_truth

    if every < 1 or not noise_px >= 0:
        raise ValueError(f"every must be ≥ 1 and noise_px ≥ 0, got {every}, {noise_px}")
    gt = load_ground_truth(session)
    rng = np.random.default_rng(seed)
    cameras: list[str] = []
    frames: list[int] = []
    labels: list[str] = []
    uv: list[FloatArray] = []
    for f in range(0, gt.n_frames, every):
        for d, label in enumerate(gt.labels):
            for c, cam in enumerate(gt.camera_names):
                if gt.visible[f, d, c]:
                    cameras.append(cam)
                    frames.append(f)
                    labels.append(label)
                    uv.append(gt.projected_px[f, d, c] + rng.normal(0.0, noise_px, 2))
    return Annotations2D(tuple(cameras), np.array(frames, dtype=np.int64), tuple(labels),
                         np.array(uv, dtype=float).reshape(-1, 2))


def triangulate_annotations(annotations: Annotations2D, rig: Rig, labels: tuple[str, ...],
                            *, source: str | Path = "<annotations>") -> AnnotatedPoints:
    """Triangulate the clicks of every annotated frame for the layout's ``labels`` with ``rig``."""
    unknown_cams = sorted(set(annotations.cameras) - set(rig.names))
    if unknown_cams:
        raise InputError(f"cameras not in the calibration: {', '.join(unknown_cams)}; cameras: "
                         f"{', '.join(rig.names)}", path=source)
    unknown_labels = sorted(set(annotations.labels) - set(labels))
    if unknown_labels:
        raise InputError(f"labels not in the tape layout: {', '.join(unknown_labels[:5])}", path=source)
    frames = np.unique(annotations.frames)
    n_c, n_t, n_d = len(rig), len(frames), len(labels)
    pixels = np.full((n_c, n_t, n_d, 2), np.nan)
    cam_index = {name: i for i, name in enumerate(rig.names)}
    label_index = {name: i for i, name in enumerate(labels)}
    row = np.searchsorted(frames, annotations.frames)
    for k in range(len(annotations)):
        c, t, d = cam_index[annotations.cameras[k]], row[k], label_index[annotations.labels[k]]
        if np.isfinite(pixels[c, t, d, 0]):
            raise InputError(f"frame {frames[t]}, camera {annotations.cameras[k]}, dot {labels[d]} is annotated "
                             "twice", path=source)
        pixels[c, t, d] = annotations.uv_px[k]
    flat = pixels.reshape(n_c, n_t * n_d, 2)
    points = rig.triangulate(flat)  # (T·D, 3)
    seen = np.all(np.isfinite(flat), axis=-1)  # (C, T·D)
    views = seen.sum(axis=0)
    residual = np.where(seen, rig.reprojection_error_px(points, flat), 0.0)  # (C, T·D)
    ok = views >= 2
    reproj = np.full(n_t * n_d, np.nan)
    reproj[ok] = np.sqrt(np.sum(residual[:, ok] ** 2, axis=0) / views[ok])
    # pixel noise: residuals have 2·views − 3 degrees of freedom per point
    dof = float(np.sum(2 * views[ok] - 3))
    ss = float(np.sum(residual[:, ok] ** 2))
    pixel_sigma = math.sqrt(ss / dof) if dof > 0 else float("nan")
    sigma = np.full(n_t * n_d, np.nan)
    if ok.any() and math.isfinite(pixel_sigma):
        _, jac = Projector.of(rig).project_jacobian(np.nan_to_num(points[ok]) * 1000.0)  # (C, P, 2, 3) px/mm
        jac = jac * seen[:, ok, None, None]
        normal = np.einsum("cpij,cpik->pjk", jac, jac)  # (P, 3, 3) JᵀJ
        with np.errstate(invalid="ignore"):
            cov = pixel_sigma**2 * np.linalg.pinv(normal)
        sigma[ok] = np.sqrt(np.trace(cov, axis1=1, axis2=2) / 3.0)
    return AnnotatedPoints(frames, points.reshape(n_t, n_d, 3), views.reshape(n_t, n_d),
                           reproj.reshape(n_t, n_d), sigma.reshape(n_t, n_d), pixel_sigma)


def evaluate_against_annotations(track: Track, annotations: Annotations2D, *,
                                 source: str | Path = "<annotations>") -> tuple[Evaluation, AnnotatedPoints]:
    """Errors of the track's dots against the triangulated annotations (frames both have).

    Dots annotated in fewer than two cameras of a frame have no ground truth there (``known``);
    the Evaluation's ``views`` are the annotated cameras.
    """
    labels = tuple(track.meta.labels)
    points = triangulate_annotations(annotations, track.rig, labels, source=source)
    frames = np.intersect1d(points.frames, track.frames)
    if len(frames) == 0:
        raise InputError("no annotated frame is in the track (annotated "
                         f"{points.frames.min()}…{points.frames.max()}, tracked "
                         f"{track.frames.min()}…{track.frames.max()})", path=source)
    rows_a = np.searchsorted(points.frames, frames)
    rows_t = np.searchsorted(track.frames, frames)
    ev = evaluate_positions(frames, track.positions_m[rows_t], track.status[rows_t], points.positions_m[rows_a],
                            points.views[rows_a])
    return ev, points


def format_annotation_summary(points: AnnotatedPoints) -> list[str]:
    """The annotations' own uncertainty, for the report beside the errors."""
    ok = points.views >= 2
    n = int(ok.sum())
    if n == 0:
        return ["annotations: no dot annotated in two or more cameras"]
    return [f"annotations: {len(points.frames)} frames, {n} dots triangulated from ≥ 2 cameras; "
            f"reprojection RMS {float(np.sqrt(np.nanmean(points.reproj_px[ok] ** 2))):.3f} px, "
            f"pixel noise {points.pixel_sigma_px:.3f} px, "
            f"3D uncertainty mean {float(np.nanmean(points.sigma_mm[ok])):.3f} mm"]
