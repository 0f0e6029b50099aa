"""Training data for tape detectors (images with tape masks, from synthetic captures or COCO files)
and the progress/report values of training runs (torch-free).

Sources (``DATA`` arguments of ``spinemocap detector train``):

* a **synthetic capture** — a session folder with ``ground_truth/`` (:mod:`spinemocap.synth`):
  every camera image of every frame with its ground-truth tape mask (holes included);
* a **COCO file** — instance annotations (``images``, ``annotations`` with polygon or RLE
  ``segmentation``, optional ``categories``); the tape mask of an image is the union of its
  annotations of the category named ``tape`` (of all annotations when no category has that name).
  Image ``file_name`` s are relative to the JSON's folder (or its ``images/`` folder) and may not
  leave it;
* a folder holding ``annotations.json`` (a COCO file).

Samples are loaded once, resized so the long side is ``image_size`` pixels, and kept in memory
as uint8 (about 0.8 MB per 640 × 418 sample). Held-out samples for validation are whole frames
(every camera of a frame) — never a camera of a frame that is also trained on.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.api import InputError

MAX_COCO_BYTES = 200_000_000
MAX_IMAGE_PIXELS = 100_000_000


@dataclass(frozen=True, slots=True)
class TrainProgress:
    """A progress report: ``kind`` is ``step`` (within an epoch) or ``epoch`` (after validation)."""

    kind: str
    epoch: int
    epochs: int
    step: int
    steps: int
    loss: float
    val_iou: float | None = None
    elapsed_s: float = 0.0


@dataclass(frozen=True, slots=True)
class TrainReport:
    """What a training run did."""

    epochs_done: int
    stopped_by_time: bool
    history: list[dict[str, float]] = field(default_factory=list)
    best_val_iou: float | None = None
    elapsed_s: float = 0.0
    weights: Path | None = None


@dataclass(frozen=True, slots=True, eq=False)
class MaskSample:
    """One training image at working size: ``image (h, w, 3)`` RGB uint8, ``mask (h, w)`` bool.

    group : samples of one group (a frame of a capture) are held out together
    """

    name: str
    image: NDArray[np.uint8]
    mask: NDArray[np.bool_]
    group: str


def resize_long_side(image: NDArray[np.uint8], size: int) -> NDArray[np.uint8]:
    """``image`` scaled (area interpolation) so its long side is ``size`` pixels."""
    h, w = image.shape[:2]
    scale = size / max(h, w)
    if scale == 1.0:
        return image
    new = (max(1, round(w * scale)), max(1, round(h * scale)))
    return np.asarray(cv2.resize(image, new, interpolation=cv2.INTER_AREA), dtype=np.uint8)


def _sample(name: str, image: NDArray[np.uint8], mask: NDArray[np.bool_], group: str, size: int) -> MaskSample:
    small = resize_long_side(image, size)
    h, w = small.shape[:2]
    small_mask = cv2.resize(mask.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA) >= 0.5
    return MaskSample(name, small, np.asarray(small_mask), group)


def synthetic_samples(session: Path, *, image_size: int, max_frames: int | None = None,
                      progress: Callable[[int, int], None] | None = None) -> list[MaskSample]:
    """Every camera image of (up to ``max_frames`` evenly spaced) frames of a synthetic capture."""
    from spinemocap.api import load_ground_truth, open_session

    truth = load_ground_truth(session)
    samples: list[MaskSample] = []
    with open_session(session) as sess:
        frames = np.arange(sess.n_frames)
        if max_frames is not None and max_frames < len(frames):
            frames = np.unique(np.linspace(0, sess.n_frames - 1, max_frames).round().astype(int))
        for done, frame in enumerate(frames.tolist(), start=1):
            images = sess.read_frame(frame)
            for cam, image in zip(sess.camera_names, images, strict=True):
                mask = truth.tape_mask(cam, frame)
                samples.append(_sample(f"{session.name}/{cam}/{frame}", image, mask, f"{session}:{frame}",
                                       image_size))
            if progress is not None:
                progress(done, len(frames))
    return samples


def _inside(root: Path, relative: str) -> Path | None:
    if not relative or Path(relative).is_absolute() or ".." in Path(relative).parts:
        return None
    for base in (root, root / "images"):
        candidate = (base / relative).resolve()
        if candidate.is_file() and candidate.is_relative_to(base.resolve()):
            return candidate
    return None


def rle_counts(counts: str | Sequence[int]) -> NDArray[np.int64]:
    """COCO RLE run lengths: a list of ints, or the compressed string form (pycocotools' ``rleToString``)."""
    if not isinstance(counts, str):
        return np.asarray(counts, dtype=np.int64)
    values: list[int] = []
    i = 0
    data = counts.encode("ascii")
    while i < len(data):
        x, k, more = 0, 0, True
        while more:
            c = data[i] - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            i += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(values) > 2:
            x += values[-2]
        values.append(x)
    return np.asarray(values, dtype=np.int64)


def decode_segmentation(segmentation: object, height: int, width: int) -> NDArray[np.bool_]:
    """A COCO ``segmentation`` (polygons, or RLE with ``counts`` and ``size``) → ``(H, W)`` bool."""
    if isinstance(segmentation, list):
        mask = np.zeros((height, width), dtype=np.uint8)
        polygons = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in segmentation if len(p) >= 6]
        if polygons:
            cv2.fillPoly(mask, [np.round(p * 16).astype(np.int32) for p in polygons], 1, cv2.LINE_8, 4)
        return mask.astype(bool)
    if isinstance(segmentation, dict) and "counts" in segmentation:
        size = segmentation.get("size", [height, width])
        if list(size) != [height, width]:
            raise ValueError(f"RLE size {size} differs from the image's {[height, width]}")
        runs = rle_counts(segmentation["counts"])
        if runs.sum() != height * width or (runs < 0).any():
            raise ValueError("RLE run lengths do not cover the image")
        values = np.zeros(len(runs), dtype=bool)
        values[1::2] = True
        flat = np.repeat(values, runs)
        return flat.reshape(width, height).T  # COCO RLE is column-major
    raise ValueError("segmentation must be a list of polygons or an RLE dict")


def coco_samples(path: Path, *, image_size: int, category: str = "tape",
                 progress: Callable[[int, int], None] | None = None) -> list[MaskSample]:
    """The images of a COCO instance file with the union of their tape annotations as mask."""
    try:
        if path.stat().st_size > MAX_COCO_BYTES:
            raise InputError("COCO file is too large", path=path)
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read COCO annotations: {exc}", path=path) from None
    if not isinstance(data, dict) or not isinstance(data.get("images"), list) \
            or not isinstance(data.get("annotations"), list):
        raise InputError("COCO file needs 'images' and 'annotations' lists", path=path)
    cats = {c.get("id"): c.get("name") for c in data.get("categories", []) if isinstance(c, dict)}
    wanted = {cid for cid, name in cats.items() if name == category} or None
    by_image: dict[object, list[dict[str, object]]] = {}
    for ann in data["annotations"]:
        if isinstance(ann, dict) and (wanted is None or ann.get("category_id") in wanted):
            by_image.setdefault(ann.get("image_id"), []).append(ann)
    root = path.parent
    samples: list[MaskSample] = []
    for done, info in enumerate(data["images"], start=1):
        if not isinstance(info, dict):
            raise InputError(f"images[{done - 1}] is not an object", path=path)
        name = str(info.get("file_name", ""))
        file = _inside(root, name)
        if file is None:
            raise InputError(f"images[{done - 1}].file_name {name!r}: not a file inside {root}", path=path)
        raw = np.fromfile(file, dtype=np.uint8)
        bgr = cv2.imdecode(raw, cv2.IMREAD_COLOR) if raw.size else None
        if bgr is None:
            raise InputError("cannot decode image", path=file)
        h, w = bgr.shape[:2]
        if h * w > MAX_IMAGE_PIXELS:
            raise InputError(f"image of {w}×{h} pixels is too large", path=file)
        mask = np.zeros((h, w), dtype=bool)
        for ann in by_image.get(info.get("id"), []):
            try:
                mask |= decode_segmentation(ann.get("segmentation"), h, w)
            except (ValueError, TypeError) as exc:
                raise InputError(f"annotation {ann.get('id')!r} of {name!r}: {exc}", path=path) from None
        image = np.ascontiguousarray(bgr[:, :, ::-1], dtype=np.uint8)
        samples.append(_sample(name, image, mask, f"{path}:{name}", image_size))
        if progress is not None:
            progress(done, len(data["images"]))
    return samples


def load_samples(paths: Sequence[Path], *, image_size: int, max_frames: int | None = None,
                 progress: Callable[[str, int, int], None] | None = None) -> list[MaskSample]:
    """Samples from every source in ``paths`` (kinds recognised as the module docstring says)."""
    samples: list[MaskSample] = []
    for path in paths:
        path = Path(path)

        def report(done: int, total: int, where: str = str(path)) -> None:
            if progress is not None:
                progress(where, done, total)

        if path.is_dir() and (path / "ground_truth").is_dir():
            samples += synthetic_samples(path, image_size=image_size, max_frames=max_frames, progress=report)
        elif path.is_dir() and (path / "annotations.json").is_file():
            samples += coco_samples(path / "annotations.json", image_size=image_size, progress=report)
        elif path.is_file() and path.suffix.lower() == ".json":
            samples += coco_samples(path, image_size=image_size, progress=report)
        else:
            raise InputError("training data must be a synthetic capture (with ground_truth/), a COCO .json "
                             "file, or a folder with annotations.json", path=path)
    if not samples:
        raise InputError("no training images found in " + ", ".join(str(p) for p in paths))
    return samples


def split_groups(samples: Sequence[MaskSample], val_fraction: float, *,
                 seed: int = 0) -> tuple[list[MaskSample], list[MaskSample]]:
    """Training and validation samples; whole groups (frames) go to validation (at least one
    group when there are two or more and ``val_fraction > 0``)."""
    groups = sorted({s.group for s in samples})
    n_val = round(val_fraction * len(groups))
    if val_fraction > 0 and len(groups) >= 2:
        n_val = min(max(n_val, 1), len(groups) - 1)
    rng = np.random.default_rng(seed)
    held = {groups[i] for i in rng.permutation(len(groups))[:n_val]}
    return [s for s in samples if s.group not in held], [s for s in samples if s.group in held]
