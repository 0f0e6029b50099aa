"""Train the shipped tape Mask R-CNN (``spinemocap_detectors/maskrcnn/weights/``) and measure it.

Reproducible recipe (docs/detection.md#shipped-mask-r-cnn-weights), three steps::

    python benchmarks/train_maskrcnn.py render --work /work/mrcnn-data      # train + held-out renders
    nice -n 15 python benchmarks/train_maskrcnn.py train --work /work/mrcnn-data --minutes 60
    python benchmarks/train_maskrcnn.py ship --weights /work/mrcnn-data/maskrcnn.pt      # float16 into the package
    python benchmarks/train_maskrcnn.py table --work /work/mrcnn-data                    # IoU table

``render`` writes ``train/cNN`` captures whose conditions cycle through every tape colour and
pattern (blue, black, white, beige, pink, red, green, blue/white stripes, camo), with the skin
tone (Fitzpatrick I–VI), background, lighting, blur, JPEG quality, noise, motion, body and
occluders drawn at random per capture (seeded), frames 0.2 s apart; and ``test/<condition>``:
the conditions benchmark's reference and its tape/skin/background rows, rendered with other
seeds (held out). ``train`` trains the model configuration :data:`SHIPPED_CONFIG` from scratch
(no download) with the training loop of :mod:`spinemocap_detectors.maskrcnn.train`. ``table``
prints the mask IoU per held-out condition at full resolution with ``refine`` none / edges / colour.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

TAPES: tuple[dict[str, object], ...] = (
    {"tape_colour": "blue"}, {"tape_colour": "black"}, {"tape_colour": "white"}, {"tape_colour": "beige"},
    {"tape_colour": "pink"}, {"tape_colour": "red"}, {"tape_colour": "green"},
    {"tape_colour": "blue", "tape_pattern": "stripes"}, {"tape_colour": "blue", "tape_pattern": "camo"},
)
TEST_CONDITIONS = ("reference", "tape-black", "tape-white", "tape-beige", "tape-pink", "tape-red", "tape-green",
                   "tape-stripes", "tape-glossy", "skin-fitzpatrick-1", "skin-fitzpatrick-6", "background-bright",
                   "background-cluttered", "light-single", "exposure-8ms", "occluders-moderate")


def train_settings(index: int) -> dict[str, object]:
    """The make_capture settings of training capture ``index`` (tape by cycle, the rest drawn)."""
    from spinemocap.evaluation.conditions import REFERENCE

    rng = np.random.default_rng([7, index])
    pick = lambda values: values[int(rng.integers(len(values)))]  # noqa: E731
    settings = {**REFERENCE, **TAPES[index % len(TAPES)]}
    settings.update(
        skin_tone=f"fitzpatrick-{1 + (index // len(TAPES) + index) % 6}",
        background=pick(["dark", "dark", "bright", "cluttered"]),
        lighting=pick(["studio", "studio", "single", "many"]),
        shadows=bool(rng.random() < 0.25),
        motion=pick(["hip-circles", "forward-bend", "extension", "lateral-bend", "serve", "golf-swing",
                     "walking", "jogging"]),
        motion_blur=bool(rng.random() < 0.4), exposure_ms=pick([1.0, 1.0, 4.0]), noise_scale=pick([1.0, 1.0, 2.0, 4.0]),
        jpeg_quality=int(pick([50, 75, 92, 92])), tape_finish_name=pick(["matte", "matte", "glossy"]),
        body_build=pick(["average", "average", "slim", "broad", "obese"]),
        furrow_mm=pick([None, None, 9.0]), occluders=pick(["none"] * 5 + ["moderate"]),
        rows=pick([None, None, None, 25]), rate_hz=5.0, start_s=float(rng.uniform(0.0, 1.0)),
        tape_stretch=0.05, skin_slide_mm=3.0, calibration_error_px=0.0,
    )
    if settings["rows"] is not None:
        settings["tape_start_m"] = 0.04
    return settings


def tune_settings(index: int) -> dict[str, object]:
    """Fine-tuning capture ``index``: beige tape (the weakest after the first run) on skin I–VI."""
    settings = train_settings(100 + index)
    settings.update(tape_colour="beige", tape_pattern="plain", skin_tone=f"fitzpatrick-{1 + index % 6}")
    return settings


def render(work: Path, n_train: int, frames: int, test_frames: int, n_tune: int = 0) -> None:
    from spinemocap.evaluation.conditions import CONDITIONS, _capture_kwargs
    from spinemocap.synth import make_capture

    t0 = time.perf_counter()
    for kind, folder, prefix, count, settings_of, seed in (("tune", "tune", "t", n_tune, tune_settings, 3000),
                                                           ("train", "train", "c", n_train, train_settings, 1000)):
        for i in range(count):
            out = work / folder / f"{prefix}{i:02d}"
            settings = settings_of(i)
            if not (out / "ground_truth" / "ground_truth.json").is_file():
                make_capture(out, n_frames=frames, seed=seed + i, overwrite=True, **_capture_kwargs(settings))
                (out / "settings.json").write_text(json.dumps(settings, indent=1), encoding="utf-8")
            print(f"{kind} {i + 1}/{count} {time.perf_counter() - t0:.0f} s", flush=True)
    by_name = {c.name: c for c in CONDITIONS}
    for name in TEST_CONDITIONS:
        out = work / "test" / name
        settings = {**by_name[name].settings(), "rate_hz": 5.0}
        if not (out / "ground_truth" / "ground_truth.json").is_file():
            make_capture(out, n_frames=test_frames, seed=5000, overwrite=True, **_capture_kwargs(settings))
        print(f"test {name} {time.perf_counter() - t0:.0f} s", flush=True)


def shipped_config():
    from spinemocap_detectors.maskrcnn.model import ModelConfig

    return ModelConfig(backbone="mobilenet_v3", image_size=384, norm="group", fpn_channels=64, box_head_size=128,
                       mask_layers=4, anchor_sizes=(16, 32, 64, 128, 24, 48, 96, 192),
                       aspect_ratios=(0.25, 0.5, 1.0, 2.0, 4.0, 8.0))


def train(work: Path, out: Path, minutes: float, epochs: int, lr: float, batch_size: int, resume: bool,
          captures: int, tune: int = 0, init_weights: Path | None = None, tune_repeat: int = 1) -> None:
    import torch
    from spinemocap_detectors.maskrcnn.model import ModelConfig
    from spinemocap_detectors.maskrcnn.train import TrainOptions, train_maskrcnn
    from spinemocap_detectors.training_data import load_samples, split_groups

    config = shipped_config()
    sessions = [work / "train" / f"c{i:02d}" for i in range(captures)]
    sessions += [work / "tune" / f"t{i:02d}" for i in range(tune)]
    t0 = time.perf_counter()
    samples = load_samples(sessions, image_size=config.image_size)
    train_set, val = split_groups(samples, 0.05, seed=0)
    tuning = {str(session) for session in sessions[captures:]}
    # the fine-tuning captures' training images ``tune_repeat`` times per epoch (the split is the same)
    train_set += [s for s in train_set if s.group.rsplit(":", 1)[0] in tuning] * (tune_repeat - 1)
    print(f"{len(train_set)} training, {len(val)} validation images, loaded in {time.perf_counter() - t0:.0f} s",
          flush=True)
    options = TrainOptions(epochs=epochs, batch_size=batch_size, lr=lr, time_limit_s=60.0 * minutes, seed=0,
                           device="cpu", threads=1, init_weights=None if init_weights is None else str(init_weights))
    if init_weights is not None:
        from spinemocap_detectors.maskrcnn.model import load_payload

        assert ModelConfig.from_dict(load_payload(init_weights)["config"]) == config

    def progress(p) -> None:
        if p.kind == "epoch" or p.step % 50 == 0:
            iou = "" if p.val_iou is None else f" val IoU {p.val_iou:.4f}"
            print(f"{p.kind} {p.epoch}/{p.epochs} step {p.step}/{p.steps} loss {p.loss:.3f}{iou} "
                  f"{p.elapsed_s:.0f} s", flush=True)

    torch.set_num_threads(1)
    report = train_maskrcnn(train_set, val, out, config=config, options=options, resume=resume, progress=progress)
    print(json.dumps({"epochs": report.epochs_done, "best_val_iou": report.best_val_iou,
                      "elapsed_s": report.elapsed_s, "history": report.history}, indent=1))


def ship(weights: Path) -> None:
    """Store ``weights`` (float16) as the package's shipped weights file."""
    from spinemocap_detectors.maskrcnn.model import (
        load_model,
        parameter_count,
        save_weights,
        shipped_weights,
    )

    model, config, training = load_model(weights)
    training = {**training, "recipe": "benchmarks/train_maskrcnn.py render + train (docs/detection.md)",
                "storage": "float16"}
    out = save_weights(shipped_weights(), model, config, training, half=True)
    print(f"{parameter_count(model)} parameters, {out.stat().st_size / 1e6:.1f} MB: {out}")


def table(work: Path, weights: Path | None, max_images: int) -> None:
    from spinemocap_detectors.maskrcnn.detector import MaskRcnnTapeDetector

    from spinemocap.api import load_ground_truth, open_session

    detectors = {r: MaskRcnnTapeDetector(weights=weights or "shipped", device="cpu", threads=1, refine=r)
                 for r in ("none", "edges", "colour")}
    print("| held-out condition | images | IoU refine=none | edges | colour |")
    print("|---|---|---|---|---|")
    rows = []
    for name in TEST_CONDITIONS:
        session = work / "test" / name
        truth = load_ground_truth(session)
        ious: dict[str, list[float]] = {r: [] for r in detectors}
        with open_session(session) as sess:
            for frame in range(sess.n_frames):
                for cam, image in zip(sess.camera_names, sess.read_frame(frame), strict=True):
                    gt = truth.tape_mask(cam, frame)
                    if gt.sum() < 200:  # the tape hardly visible from this camera
                        continue
                    for r, det in detectors.items():
                        pred = det.detect(image)
                        ious[r].append(float((pred & gt).sum() / max(1, (pred | gt).sum())))
        n = len(ious["none"][:max_images])
        means = {r: float(np.mean(v)) for r, v in ious.items()}
        rows.append(means)
        print(f"| {name} | {n} | {means['none']:.3f} | {means['edges']:.3f} | {means['colour']:.3f} |", flush=True)
    print(f"| **mean** | | {np.mean([m['none'] for m in rows]):.3f} | {np.mean([m['edges'] for m in rows]):.3f} "
          f"| {np.mean([m['colour'] for m in rows]):.3f} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render")
    r.add_argument("--work", type=Path, required=True)
    r.add_argument("--captures", type=int, default=27)
    r.add_argument("--frames", type=int, default=5)
    r.add_argument("--test-frames", type=int, default=3)
    r.add_argument("--tune", type=int, default=0, help="fine-tuning captures (beige tape) to render")
    t = sub.add_parser("train")
    t.add_argument("--work", type=Path, required=True)
    t.add_argument("--out", type=Path, default=None)
    t.add_argument("--minutes", type=float, default=60.0)
    t.add_argument("--epochs", type=int, default=6)
    t.add_argument("--lr", type=float, default=1.5e-3)
    t.add_argument("--batch-size", type=int, default=4)
    t.add_argument("--resume", action="store_true")
    t.add_argument("--captures", type=int, default=27, help="train on train/c00 … (this many)")
    t.add_argument("--tune", type=int, default=0, help="and on tune/t00 … (this many)")
    t.add_argument("--tune-repeat", type=int, default=1, help="each epoch sees the tune captures this many times")
    t.add_argument("--init-weights", type=Path, default=None, help="start from this weights file")
    s = sub.add_parser("ship")
    s.add_argument("--weights", type=Path, required=True)
    b = sub.add_parser("table")
    b.add_argument("--work", type=Path, required=True)
    b.add_argument("--weights", type=Path, default=None, help="default: the shipped weights")
    b.add_argument("--max-images", type=int, default=10_000)
    args = parser.parse_args(argv)
    if args.cmd == "render":
        render(args.work, args.captures, args.frames, args.test_frames, args.tune)
    elif args.cmd == "train":
        train(args.work, args.out or args.work / "maskrcnn.pt", args.minutes, args.epochs, args.lr,
              args.batch_size, args.resume, args.captures, args.tune, args.init_weights, args.tune_repeat)
    elif args.cmd == "ship":
        ship(args.weights)
    else:
        table(args.work, args.weights, args.max_images)
    return 0


if __name__ == "__main__":
    sys.exit(main())
