"""Training the tape Mask R-CNN: epochs over in-memory samples, validation IoU, resumable checkpoints.

Each epoch visits the training samples in a seeded random order, in batches, with augmentation
(horizontal flip; per-channel gains 0.8–1.2, a brightness offset and a contrast change, so tape and
skin colours vary; a Gaussian blur on a quarter and sensor noise on 30 % of the images). The loss is torchvision's Mask R-CNN loss (RPN objectness + box, classifier, box, mask).
Optimiser AdamW (lr, weight decay 1e-4), linear warm-up over the first 100 steps, then cosine
decay to 5 % over ``epochs``. Images without tape train as negatives (no target boxes).

After every epoch the validation IoU is computed: the union of the instance masks scoring at
least 0.5, thresholded at 0.5, against the ground-truth mask of each held-out image that has
tape (at the working size), averaged. The checkpoint ``<out>.checkpoint`` (model, optimiser,
schedule, epoch, history) is written atomically after every epoch and when the time limit
stops a run; ``resume=True`` continues from it, with the same training data only (the checkpoint
records a fingerprint of the sample names; the schedule, the epoch count and the best validation
IoU would mean nothing with other data). To go on training on other data — new renders, the
user's annotated images — start from a weights file instead (``init_weights``): its model, a new
optimiser and a new schedule over ``epochs``. The weights file ``out`` holds the model of the
epoch with the best validation IoU (the last epoch when there is no validation set).
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from spinemocap.api import InputError, atomic_path
from spinemocap_detectors.maskrcnn.model import (
    ModelConfig,
    build_model,
    load_payload,
    pick_device,
    save_weights,
)
from spinemocap_detectors.training_data import MaskSample, TrainProgress, TrainReport

CHECKPOINT_FORMAT = "spinemocap-maskrcnn"


@dataclass(frozen=True, slots=True)
class TrainOptions:
    """How to train (see the module docstring)."""

    epochs: int = 20
    batch_size: int = 2
    lr: float = 1e-3
    time_limit_s: float | None = None
    seed: int = 0
    device: str = "auto"
    threads: int | None = None
    pretrained: bool = False
    """Start from torchvision's ImageNet (MobileNet) or COCO (ResNet-50) weights: downloads."""
    init_weights: str | None = None
    """Start from the model of this weights file (same configuration), new optimiser and schedule."""
    merge_gap_px: int = 8
    """Tape pieces closer than this (px at working size) train as one instance (see ``_target``)."""

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0:
            raise ValueError("epochs and batch_size must be ≥ 1 and lr > 0")


def checkpoint_path(out: Path) -> Path:
    return out.with_name(out.name + ".checkpoint")


def data_fingerprint(train: Sequence[MaskSample], val: Sequence[MaskSample]) -> str:
    """SHA-1 of the training and validation sample names and sizes (what ``resume`` must see again)."""
    digest = hashlib.sha1()
    for part, samples in (("train", train), ("val", val)):
        for s in samples:
            digest.update(f"{part}:{s.name}:{s.image.shape}\n".encode())
    return digest.hexdigest()


def _augment(image: np.ndarray, mask: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Flip, per-channel gains, brightness, contrast; sometimes a Gaussian blur (σ 0.5–1.5 px) and
    sensor-like noise (σ up to 8 grey levels). Returns the image in 0..1 and the mask."""
    import cv2

    img = image.astype(np.float32)
    if rng.random() < 0.5:
        img, mask = img[:, ::-1], mask[:, ::-1]
    if rng.random() < 0.25:
        img = np.asarray(cv2.GaussianBlur(np.ascontiguousarray(img), (0, 0), float(rng.uniform(0.5, 1.5))),
                         dtype=np.float32)
    mean = np.float32(img.mean())
    img = (img - mean) * np.float32(rng.uniform(0.75, 1.25)) + mean
    img = img * rng.uniform(0.8, 1.2, size=3).astype(np.float32) + np.float32(rng.uniform(-20, 20))
    if rng.random() < 0.3:
        img = img + rng.normal(0.0, rng.uniform(2.0, 8.0), size=img.shape).astype(np.float32)
    return np.clip(img, 0, 255) / 255.0, np.ascontiguousarray(mask)


def _target(mask: np.ndarray, merge_gap_px: int = 0) -> dict[str, torch.Tensor]:
    """One instance per piece of tape: the connected components of the mask, where pieces closer than
    ``merge_gap_px`` (small occluders between them) are one instance; its mask is its visible pixels."""
    import cv2

    from spinemocap_detectors._morphology import disc

    binary = mask.astype(np.uint8)
    grouping = binary if merge_gap_px <= 0 else cv2.dilate(binary, disc(merge_gap_px | 1))
    n, labels, _, _ = cv2.connectedComponentsWithStats(grouping, connectivity=8)
    labels = np.where(binary > 0, labels, 0)
    keep = [i for i in range(1, n) if np.count_nonzero(labels == i) >= 4]
    if not keep:
        return {"boxes": torch.zeros((0, 4)), "labels": torch.zeros(0, dtype=torch.int64),
                "masks": torch.zeros((0, *mask.shape), dtype=torch.uint8)}
    masks = np.stack([labels == i for i in keep]).astype(np.uint8)
    boxes = []
    for m in masks:
        x, y, w, h = cv2.boundingRect(m)
        boxes.append([x, y, x + w, y + h])
    return {"boxes": torch.tensor(boxes, dtype=torch.float32), "labels": torch.ones(len(keep), dtype=torch.int64),
            "masks": torch.from_numpy(masks)}


def predict_masks(model: torch.nn.Module, images: Sequence[np.ndarray], device: torch.device, *,
                  score_threshold: float = 0.5, mask_threshold: float = 0.5,
                  soft: bool = False) -> list[np.ndarray]:
    """Tape masks (union of instances) of uint8 RGB images at the size given; ``soft`` returns probabilities."""
    model.eval()
    out: list[np.ndarray] = []
    with torch.inference_mode():
        batch = [torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1).float().div(255).to(device)
                 for im in images]
        for image, result in zip(images, model(batch), strict=True):
            keep = result["scores"] >= score_threshold
            probs = result["masks"][keep, 0]
            union = probs.max(dim=0).values if len(probs) else torch.zeros(image.shape[:2], device=device)
            union_np = union.cpu().numpy()
            out.append(union_np if soft else union_np >= mask_threshold)
    return out


def validation_iou(model: torch.nn.Module, samples: Sequence[MaskSample], device: torch.device,
                   batch_size: int = 4) -> float | None:
    """Mean IoU over the samples that show tape (None when none do)."""
    with_tape = [s for s in samples if s.mask.any()]
    if not with_tape:
        return None
    ious = []
    for i in range(0, len(with_tape), batch_size):
        chunk = with_tape[i:i + batch_size]
        for sample, pred in zip(chunk, predict_masks(model, [s.image for s in chunk], device), strict=True):
            union = np.count_nonzero(pred | sample.mask)
            ious.append(np.count_nonzero(pred & sample.mask) / union if union else 1.0)
    return float(np.mean(ious))


def train_maskrcnn(train: Sequence[MaskSample], val: Sequence[MaskSample], out: Path, *,
                   config: ModelConfig, options: TrainOptions, resume: bool = False,
                   progress: Callable[[TrainProgress], None] | None = None) -> TrainReport:
    """Train (or resume training) and write the weights file ``out``; see the module docstring."""
    if not train:
        raise InputError("no training samples")
    if options.threads is not None:
        torch.set_num_threads(options.threads)
    device = pick_device(options.device)
    torch.manual_seed(options.seed)
    model = build_model(config, pretrained=options.pretrained and options.init_weights is None).to(device)
    params = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.AdamW(params, lr=options.lr, weight_decay=1e-4)
    steps_per_epoch = math.ceil(len(train) / options.batch_size)
    total = options.epochs * steps_per_epoch
    warmup = min(100, max(1, total // 10))

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        t = (step - warmup) / max(1, total - warmup)
        return 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(t, 1.0)))

    schedule = torch.optim.lr_scheduler.LambdaLR(optimiser, factor)
    history: list[dict[str, float]] = []
    start_epoch, best = 0, -1.0
    ckpt = checkpoint_path(out)
    fingerprint = data_fingerprint(train, val)
    if resume and ckpt.is_file():
        state = load_payload(ckpt, what="checkpoint")
        if ModelConfig.from_dict(state["config"]) != config:
            raise InputError("the checkpoint was made with another model configuration", path=ckpt)
        if state.get("data", fingerprint) != fingerprint:
            raise InputError("the checkpoint was made with other training data (or another validation "
                             "split); to train on new data start from its weights file instead "
                             "(--init-weights)", path=ckpt)
        model.load_state_dict(state["state_dict"])
        optimiser.load_state_dict(state["optimiser"])
        schedule.load_state_dict(state["schedule"])
        start_epoch, history = int(state["epoch"]), list(state["history"])
        best = float(state["best"])
    elif options.init_weights is not None:
        init = load_payload(options.init_weights)
        if ModelConfig.from_dict(init["config"]) != config:
            raise InputError("the initial weights were made with another model configuration",
                             path=options.init_weights)
        model.load_state_dict(init["state_dict"])
    t0 = time.perf_counter()
    stopped = False
    epoch = start_epoch
    for epoch in range(start_epoch, options.epochs):
        rng = np.random.default_rng([options.seed, epoch])
        order = rng.permutation(len(train))
        model.train()
        losses = []
        for step in range(steps_per_epoch):
            batch = [train[i] for i in order[step * options.batch_size:(step + 1) * options.batch_size]]
            images, targets = [], []
            for sample in batch:
                image, mask = _augment(sample.image, sample.mask, rng)
                images.append(torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).to(device))
                targets.append({k: v.to(device) for k, v in _target(mask, options.merge_gap_px).items()})
            loss_parts = model(images, targets)
            loss = torch.stack(list(loss_parts.values())).sum()
            optimiser.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 10.0)
            optimiser.step()
            schedule.step()
            losses.append(float(loss.detach()))
            elapsed = time.perf_counter() - t0
            if progress is not None:
                progress(TrainProgress("step", epoch + 1, options.epochs, step + 1, steps_per_epoch, losses[-1],
                                       elapsed_s=elapsed))
            if options.time_limit_s is not None and elapsed > options.time_limit_s:
                stopped = True
                break
        if stopped and step + 1 < steps_per_epoch:
            _write_checkpoint(ckpt, model, optimiser, schedule, config, epoch, history, best, fingerprint)
            break
        iou = validation_iou(model, val, device) if val else None
        history.append({"epoch": epoch + 1, "loss": float(np.mean(losses)),
                        "val_iou": float("nan") if iou is None else iou, "elapsed_s": time.perf_counter() - t0})
        if iou is None or iou > best:
            best = best if iou is None else iou
            save_weights(out, model, config, {"epochs": epoch + 1, "val_iou": iou, "history": history,
                                              "init_weights": options.init_weights})
        _write_checkpoint(ckpt, model, optimiser, schedule, config, epoch + 1, history, best, fingerprint)
        if progress is not None:
            progress(TrainProgress("epoch", epoch + 1, options.epochs, steps_per_epoch, steps_per_epoch,
                                   history[-1]["loss"], iou, time.perf_counter() - t0))
        if stopped:
            break
    if not out.exists():  # stopped inside the first epoch: keep what there is
        save_weights(out, model, config, {"epochs": 0, "val_iou": None, "history": history})
    return TrainReport(epochs_done=len(history), stopped_by_time=stopped, history=history,
                       best_val_iou=best if best >= 0 else None, elapsed_s=time.perf_counter() - t0, weights=out)


def _write_checkpoint(path: Path, model: torch.nn.Module, optimiser: torch.optim.Optimizer,
                      schedule: Any, config: ModelConfig, epoch: int, history: list[dict[str, float]],
                      best: float, data: str) -> None:
    payload = {"format": CHECKPOINT_FORMAT, "version": 1, "config": config.to_dict(),
               "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
               "optimiser": optimiser.state_dict(), "schedule": schedule.state_dict(), "epoch": epoch,
               "history": history, "best": best, "data": data}
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
