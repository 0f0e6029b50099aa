"""The ``maskrcnn`` tape detector: a trained torchvision Mask R-CNN from a local weights file."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import torch
from numpy.typing import NDArray

from spinemocap.api import PluginError
from spinemocap_detectors.classical import check_image
from spinemocap_detectors.maskrcnn.model import (
    ModelConfig,
    load_model,
    pick_device,
    shipped_weights,
)
from spinemocap_detectors.maskrcnn.train import TrainOptions, predict_masks
from spinemocap_detectors.training_data import TrainProgress, TrainReport, resize_long_side


class MaskRcnnTapeDetector:
    """Tape masks from a Mask R-CNN (union of the instances scoring ≥ ``score_threshold``).

    Parameters
    ----------
    weights : weights file written by ``spinemocap detector train`` (``torch.load(weights_only=True)``);
        ``shipped`` (default): the weights inside the package (:func:`~.model.shipped_weights`,
        never downloaded); None builds an untrained model, for :meth:`train`
    device : ``auto`` (CUDA if available), ``cpu`` or ``cuda``
    score_threshold, mask_threshold : instance score and mask probability thresholds
    threads : torch CPU threads (None: torch's default)
    backbone, image_size : architecture of an untrained model (ignored with ``weights``)
    allow_download : let :meth:`train` start from torchvision's pretrained weights (downloads them);
        off by default: nothing is ever downloaded unless asked for
    refine : how the network's mask is refined at full resolution by colour (its 28 × 28 instance
        masks are a few pixels off there and cannot follow occluders on the tape):
        ``colour`` (default) re-decides every pixel of the mask and of a band around it as tape or
        not (:func:`refine_mask_colour`: removes occluders lying on the tape), ``edges`` only the
        band around the edge (:func:`refine_mask_edges`), ``none`` keeps the network's mask
    refine_edges : the former switch: True means ``refine="edges"``, False ``refine="none"``
        (None: ``refine`` decides)
    """

    def __init__(self, *, weights: str | Path | None = "shipped", device: str = "auto", score_threshold: float = 0.5,
                 mask_threshold: float = 0.5, threads: int | None = None, backbone: str = "mobilenet_v3",
                 image_size: int = 640, allow_download: bool = False,
                 refine: Literal["colour", "edges", "none"] = "colour", refine_edges: bool | None = None) -> None:
        if threads is not None:
            torch.set_num_threads(int(threads))
        self.device = pick_device(device)
        self.device_name = device
        self.threads = threads
        self.score_threshold = float(score_threshold)
        self.mask_threshold = float(mask_threshold)
        self.allow_download = bool(allow_download)
        if refine_edges is not None:
            refine = "edges" if refine_edges else "none"
        if refine not in ("colour", "edges", "none"):
            raise ValueError(f"refine must be colour, edges or none, got {refine!r}")
        self.refine = refine
        self.training: dict[str, Any] = {}
        self.model: torch.nn.Module | None
        # the architecture that train() builds from scratch (without init_weights)
        self.scratch_config = ModelConfig(backbone=backbone, image_size=image_size)  # type: ignore[arg-type]
        if weights == "shipped":
            weights = shipped_weights()
        if weights is not None:
            model, self.config, self.training = load_model(weights)
            self.model = model.to(self.device).eval()
        else:
            self.config = self.scratch_config
            self.model = None

    def detect(self, image: NDArray[np.uint8]) -> NDArray[np.bool_]:
        """``image (H, W, 3)`` RGB uint8 → tape mask ``(H, W)`` bool."""
        if self.model is None:
            raise PluginError("the maskrcnn tape detector needs a weights file (--weights FILE); "
                              "train one with 'spinemocap detector train'")
        image = check_image(image)
        h, w = image.shape[:2]
        small = resize_long_side(image, self.config.image_size)
        soft = predict_masks(self.model, [small], self.device, score_threshold=self.score_threshold, soft=True)[0]
        full = cv2.resize(soft.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        mask = np.asarray(full >= self.mask_threshold)
        if self.refine != "none" and mask.any():
            band = max(2, int(np.ceil(max(h, w) / self.config.image_size)))
            refined = refine_mask_colour if self.refine == "colour" else refine_mask_edges
            mask = refined(image, mask, band_px=band)
        return mask

    def train(self, data: Sequence[Path], out: Path, *, epochs: int = 20, batch_size: int = 2, lr: float = 1e-3,
              time_limit_s: float | None = None, val_fraction: float = 0.2, seed: int = 0,
              max_frames: int | None = None, resume: bool = False, init_weights: str | Path | None = None,
              progress: Callable[[TrainProgress], None] | None = None,
              load_progress: Callable[[str, int, int], None] | None = None) -> TrainReport:
        """Train on ``data`` (synthetic captures or COCO files, see :mod:`~spinemocap_detectors.training_data`)
        and write the weights file ``out`` (and ``out.checkpoint``).

        ``init_weights`` : start from this weights file's model (its configuration replaces this
        detector's), e.g. to go on training on new data; ``shipped``: from the weights inside the
        package (fine-tuning them on the user's images); None trains the detector's ``backbone`` /
        ``image_size`` from scratch. ``resume`` continues an interrupted run on the same data."""
        from spinemocap_detectors.maskrcnn.train import train_maskrcnn
        from spinemocap_detectors.training_data import load_samples, split_groups

        if init_weights is not None and str(init_weights) == "shipped":
            init_weights = shipped_weights()
        if init_weights is not None:
            _, self.config, _ = load_model(init_weights)
        else:
            self.config = self.scratch_config

        samples = load_samples(data, image_size=self.config.image_size, max_frames=max_frames,
                               progress=load_progress)
        train, val = split_groups(samples, val_fraction, seed=seed)
        options = TrainOptions(epochs=epochs, batch_size=batch_size, lr=lr, time_limit_s=time_limit_s, seed=seed,
                               device=self.device_name, threads=self.threads, pretrained=self.allow_download,
                               init_weights=None if init_weights is None else str(init_weights))
        report = train_maskrcnn(train, val, Path(out), config=self.config, options=options, resume=resume,
                                progress=progress)
        model, self.config, self.training = load_model(out)
        self.model = model.to(self.device).eval()
        return report


def refine_mask_edges(image: NDArray[np.uint8], mask: NDArray[np.bool_], *, band_px: int) -> NDArray[np.bool_]:
    """Re-decide the pixels within ``band_px`` of the mask's edge by colour.

    ``T`` = median colour of the mask eroded by the band (tape, with its holes: fewer than half of
    the pixels), ``S`` = median colour of a 3 px ring outside the band; a band pixel is tape where
    ``α = (x − S)·(T − S)/|T − S|² ≥ ½``. Holes that this opens at the edge are closed again
    (closing with a disc of ``2 band_px + 1``, enclosed holes filled).
    """
    from spinemocap_detectors._morphology import disc, fill_holes

    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    pad = 2 * band_px + 6
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(mask.shape[1], x + w + pad), min(mask.shape[0], y + h + pad)
    roi = image[y0:y1, x0:x1]
    solid = np.ascontiguousarray(mask[y0:y1, x0:x1]).view(np.uint8)
    k = disc(2 * band_px + 1)
    inner = np.asarray(cv2.erode(solid, k, borderType=cv2.BORDER_CONSTANT, borderValue=0), dtype=np.uint8)
    grown = np.asarray(cv2.dilate(solid, k), dtype=np.uint8)
    ring = np.asarray(cv2.dilate(grown, disc(7)), dtype=np.uint8) & (1 - grown)
    if not inner.any() or not ring.any():
        return mask
    t_rgb = np.median(roi[inner > 0][::3], axis=0).astype(np.float32)
    s_rgb = np.median(roi[ring > 0][::3], axis=0).astype(np.float32)
    axis = t_rgb - s_rgb
    norm2 = float(axis @ axis)
    if norm2 < 1.0:
        return mask
    band = (grown > 0) & (inner == 0)
    alpha = (roi[band].astype(np.float32) - s_rgb) @ axis / norm2
    new = inner.copy()
    new[band] = alpha >= 0.5
    new = np.asarray(cv2.morphologyEx(new, cv2.MORPH_CLOSE, k, borderType=cv2.BORDER_CONSTANT, borderValue=0))
    new = fill_holes(new.astype(np.uint8), max_area_px=0.05 * max(int(new.sum()), 1))
    out = mask.copy()
    out[y0:y1, x0:x1] = new > 0
    return out


def _colour_features(rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
    """``(..., 3)`` RGB → chromaticity ``255 r/Σ, 255 g/Σ`` and ``20 ln Σ`` (``Σ = r + g + b + 30``):
    shading on a ball or on skin changes mostly the last, tape against skin mostly the first two."""
    x = rgb.astype(np.float32)
    total = x.sum(axis=-1, keepdims=True) + np.float32(30.0)
    return np.concatenate([255.0 * x[..., :2] / total, 20.0 * np.log(total)], axis=-1)


def _log_gaussian(x: NDArray[np.float32], samples: NDArray[np.float32]) -> NDArray[np.float64]:
    """Log-density (up to a constant) at ``x (..., 3)`` of a Gaussian fitted to ``samples (N, 3)``."""
    mean = samples.mean(axis=0)
    cov = np.cov(samples.T.astype(np.float64)) + 4.0 * np.eye(3)
    d = x - mean
    return -0.5 * np.einsum("...i,ij,...j->...", d, np.linalg.inv(cov), d) - 0.5 * np.log(np.linalg.det(cov))


def refine_mask_colour(image: NDArray[np.uint8], mask: NDArray[np.bool_], *, band_px: int,
                       fill_perforations: float = 2.5) -> NDArray[np.bool_]:
    """Re-decide every pixel of ``mask (H, W)`` and of a ``band_px`` band around it by colour.

    Colours are :func:`_colour_features`. The pixels of the mask and of a 3 px ring outside the
    band are split in two by 2-means (5 rounds, started from the ring's median and from the median
    of the quarter of the mask's pixels farthest from it); the tape is the class whose share of
    the mask exceeds its share of the ring (by ≥ 0.1, else ``mask`` is returned unchanged, as when
    the two centres are closer than 2). A Gaussian is fitted to each class and every pixel of the
    mask and band goes to the likelier one. Enclosed non-tape regions up to ``fill_perforations``
    × the median enclosed-region area (the perforations, which the ground truth counts as tape)
    are filled; larger ones are occluders lying on the tape and stay out; a 3 px closing ends it.
    """
    from spinemocap_detectors._morphology import disc, fill_holes, hole_labels

    x, y, w, h = cv2.boundingRect(mask.view(np.uint8))
    pad = 2 * band_px + 6
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(mask.shape[1], x + w + pad), min(mask.shape[0], y + h + pad)
    feats = _colour_features(image[y0:y1, x0:x1])
    solid = np.ascontiguousarray(mask[y0:y1, x0:x1]).view(np.uint8)
    grown = np.asarray(cv2.dilate(solid, disc(2 * band_px + 1)), dtype=np.uint8)
    ring = np.asarray(cv2.dilate(grown, disc(7)), dtype=np.uint8) & (1 - grown)
    inside = feats[solid > 0][::2]
    outside = feats[ring > 0][::2]
    if len(inside) < 8 or len(outside) < 8:
        return mask
    # 2-means over the mask's and the ring's pixels; the tape is the class more common inside than around
    both = np.concatenate([inside, outside])
    around = np.median(outside, axis=0)
    far = np.linalg.norm(inside - around, axis=1)
    centres = np.stack([around, np.median(inside[far >= np.percentile(far, 75)], axis=0)])
    label = np.zeros(len(both), dtype=np.int64)
    for _ in range(5):
        label = np.linalg.norm(both[:, None] - centres[None], axis=2).argmin(axis=1)
        if np.bincount(label, minlength=2).min() < 8:
            return mask
        centres = np.stack([both[label == k].mean(axis=0) for k in range(2)])
    share = np.bincount(label[:len(inside)], minlength=2) / len(inside) - np.bincount(
        label[len(inside):], minlength=2) / len(outside)
    tape_k = int(np.argmax(share))
    if share[tape_k] < 0.1 or float(np.linalg.norm(centres[0] - centres[1])) < 2.0:
        return mask
    candidates = feats[grown > 0]
    tape_px = _log_gaussian(candidates, both[label == tape_k]) > _log_gaussian(candidates, both[label != tape_k])
    tape = np.zeros_like(solid)
    tape[grown > 0] = tape_px
    _, areas = hole_labels(tape, min_area_px=4)
    if len(areas):
        tape = fill_holes(tape, max_area_px=fill_perforations * float(np.median(areas)))
    tape = np.asarray(cv2.morphologyEx(tape, cv2.MORPH_CLOSE, disc(3), borderType=cv2.BORDER_CONSTANT,
                                       borderValue=0), dtype=np.uint8)
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = tape > 0
    return out
