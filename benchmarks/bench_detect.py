"""2D detection benchmark on rendered synthetic captures (``paper`` preset, 2448×1600).

Prints, per capture and detector configuration: dot recall / precision against the visible
ground-truth holes (match radius 2 px; hits on oblique holes and on holes whose centre pixel an
occluder hides are neither required nor false — :func:`ignorable`; the strict precision is
printed too), centre error against the projected hole centre (median,
p95), tape-mask IoU, and time per image on one core (``cv2.setNumThreads(1)``; CPU time of
this process and wall time). Then the centroid bias (:func:`spinemocap.stages.detect.hole_centroid_offset_px`)
predicted from the ground-truth geometry against the measured offsets, and — with
``--maskrcnn WEIGHTS`` — Mask R-CNN mask IoU and inference time.

Usage::

    python benchmarks/bench_detect.py --work /tmp/bench_detect [--frames 6] [--maskrcnn tape.pt]
    python benchmarks/bench_detect.py --work /tmp/bench_detect --frames 2 --matrix   # tape colour × skin

Captures are rendered into ``--work`` once and reused.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np
from spinemocap_detectors.classical import ClassicalTapeDetector
from spinemocap_detectors.dots import CentroidDotDetector

from spinemocap.evaluation.detections import Detection2DReport, evaluate_frames
from spinemocap.geometry import tangent_basis
from spinemocap.io.ground_truth import GroundTruth, load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.stages.detect import detect_frame, hole_centroid_offset_px

CAPTURES = {
    "clean": dict(occluders="none", seed=3),
    "moderate+blur+jpeg": dict(occluders="moderate", motion_blur=True, image_format="jpg", jpeg_quality=85, seed=4),
    "heavy+blur+jpeg": dict(occluders="heavy", motion_blur=True, image_format="jpg", jpeg_quality=85, seed=5),
    "train-colour": dict(occluders="none", seed=9),
}


TAPE_RGB = {"blue": "blue", "black": "black", "white": (0.95, 0.95, 0.95), "beige": "beige", "pink": "pink"}
SKIN_RGB = {"light": "light", "dark": (0.25, 0.16, 0.12)}
"""The tape-colour × skin-tone matrix (``--matrix``): white tape and very dark skin as RGB albedos."""


def ensure_matrix_capture(work: Path, tape: str, skin: str, frames: int) -> Path:
    from spinemocap.synth import make_capture

    path = work / "matrix" / f"{tape}_{skin}"
    if not (path / "ground_truth" / "ground_truth.json").is_file():
        make_capture(path, preset="paper", n_frames=frames, seed=3, tape_colour=TAPE_RGB[tape],  # type: ignore[arg-type]
                     skin_tone=SKIN_RGB[skin], overwrite=True)  # type: ignore[arg-type]
    return path


def matrix_rows(work: Path, frames: int) -> list[str]:
    """Tape colour × skin tone on clean renders: per-image clustering and the learned colour."""
    dots = CentroidDotDetector()
    lines = ["| tape | skin | tape colour model | visible holes | recall % | precision % | median px | p95 px | "
             "mask IoU | CPU ms/image |", "|---|---|---|---|---|---|---|---|---|---|"]
    for tape in TAPE_RGB:
        for skin in SKIN_RGB:
            session = ensure_matrix_capture(work, tape, skin, frames)
            truth = load_ground_truth(session)
            with open_session(session) as sess:
                sample = [im for i in sorted({0, sess.n_frames // 2, sess.n_frames - 1}) for im in sess.read_frame(i)]
            configs: dict[str, ClassicalTapeDetector] = {"per-image clustering": ClassicalTapeDetector()}
            try:
                configs["learned (unsupervised)"] = ClassicalTapeDetector().learn(sample)
            except ValueError as exc:
                lines.append(f"| {tape} | {skin} | learning failed: {exc} | | | | | | | |")
            for config, detector in configs.items():
                r, cpu_ms, _, _ = run(session, detector, dots, truth)
                lines.append(f"| {tape} | {skin} | {config} | {r.n_visible} | {100 * r.recall:.2f} | "
                             f"{100 * r.precision:.2f} | {r.median_error_px:.3f} | {r.p95_error_px:.3f} | "
                             f"{r.mean_iou:.4f} | {cpu_ms:.1f} |")
    return lines


def ensure_capture(work: Path, name: str, frames: int) -> Path:
    from spinemocap.synth import make_capture

    path = work / name.replace("+", "_")
    if not (path / "ground_truth" / "ground_truth.json").is_file():
        t0 = time.perf_counter()
        make_capture(path, preset="paper", n_frames=frames, overwrite=True, **CAPTURES[name])  # type: ignore[arg-type]
        print(f"rendered {name}: {frames} frames in {time.perf_counter() - t0:.0f} s")
    return path


def run(session: Path, tape, dots, truth: GroundTruth) -> tuple[Detection2DReport, float, float, list]:
    frames, masks = [], []
    cpu = wall = 0.0
    n_images = 0
    with open_session(session) as sess:
        for f in range(sess.n_frames):
            images = sess.read_frame(f)
            c0, w0 = time.process_time(), time.perf_counter()
            frames.append(detect_frame(images, tape, dots, keep_masks=True))
            cpu += time.process_time() - c0
            wall += time.perf_counter() - w0
            n_images += len(images)
            masks.append([truth.tape_mask(c, f) for c in range(len(images))])
    report = evaluate_frames(frames, truth.projected_px, truth.visible, candidates=ignorable(truth), truth_masks=masks)
    return report, 1e3 * cpu / n_images, 1e3 * wall / n_images, frames


def ignorable(truth: GroundTruth, *, strict: bool = False) -> np.ndarray:
    """Holes (T, D, C) a detection may hit without being a false positive or a required hole.

    Oblique holes (centre seen, facing beyond the ground truth's angle), and — unless ``strict`` —
    holes facing the camera whose centre pixel an occluder hides: a hole whose outline is mostly
    seen is measured at its true centre by the arc fit (a ball lying in the middle of a hole);
    recall does not ask for them, precision should not punish them.
    """
    oblique = truth.in_image & truth.unoccluded & ~truth.facing
    return oblique if strict else oblique | (truth.in_image & truth.facing & ~truth.unoccluded)


def strict_row(name: str, frames: list, truth: GroundTruth) -> str:
    """Precision when hits on holes with a hidden centre count as false positives."""
    r = evaluate_frames(frames, truth.projected_px, truth.visible, candidates=ignorable(truth, strict=True))
    loose = evaluate_frames(frames, truth.projected_px, truth.visible, candidates=ignorable(truth))
    hidden = loose.n_ignored - r.n_ignored
    return (f"| {name} | {r.n_true_positive} | {hidden} | {loose.n_false_positive} | {100 * loose.precision:.2f} | "
            f"{100 * r.precision:.2f} |")


def threshold_rows(name: str, frames: list, truth: GroundTruth, thresholds: tuple[float, ...]) -> list[str]:
    """Recall and precision when detections scoring below each threshold are dropped."""
    from spinemocap.types import Dots2D, FrameDetections

    lines = []
    for threshold in thresholds:
        kept = [FrameDetections(tuple(Dots2D(d.centres_px[d.score >= threshold], d.diameter_px[d.score >= threshold],
                                             d.score[d.score >= threshold]) for d in fd.dots), fd.masks)
                for fd in frames]
        r = evaluate_frames(kept, truth.projected_px, truth.visible, candidates=ignorable(truth))
        strict = evaluate_frames(kept, truth.projected_px, truth.visible, candidates=ignorable(truth, strict=True))
        lines.append(f"| {name} | {threshold:.2f} | {100 * r.recall:.2f} | {100 * r.precision:.2f} | "
                     f"{100 * strict.precision:.2f} | {r.median_error_px:.3f} | {r.p95_error_px:.3f} |")
    return lines


def visible_fraction(truth: GroundTruth, rig, frame: int, camera: int, radius_m: float) -> np.ndarray:
    """Share of each hole's disc (D,) that the ground-truth tape mask shows (occluders excluded)."""
    mask = truth.tape_mask(camera, frame)
    e1, e2 = tangent_basis(truth.normals[frame])
    rho = 0.9 * radius_m * np.sqrt((np.arange(6) + 0.5) / 6)
    phi = 2 * np.pi * (np.arange(24) + 0.5) / 24
    u, v = (rho[:, None] * np.cos(phi)).ravel(), (rho[:, None] * np.sin(phi)).ravel()
    points = truth.dots_m[frame][:, None] + u[None, :, None] * e1[:, None] + v[None, :, None] * e2[:, None]
    px = np.round(rig[camera].project(points)).astype(int)  # (D, K, 2)
    h, w = mask.shape
    inside = (px[..., 0] >= 0) & (px[..., 0] < w) & (px[..., 1] >= 0) & (px[..., 1] < h)
    seen = np.zeros(inside.shape, dtype=bool)
    seen[inside] = mask[px[..., 1][inside], px[..., 0][inside]]
    return seen.mean(axis=1)


def recall_by_visibility(name: str, session: Path, frames: list, truth: GroundTruth) -> list[str]:
    """Recall of visible holes split by how much of the hole the occluders leave."""
    from spinemocap.evaluation.detections import match_dots
    from spinemocap.io.calibration import read_calibration

    rig = read_calibration(session / "calibration.toml")
    bins = ((0.95, 1.01, "≥ 95 % of the hole seen"), (0.6, 0.95, "60–95 %"), (0.0, 0.6, "< 60 %"))
    found = {b[2]: [0, 0] for b in bins}
    for t, frame in enumerate(frames):
        for c in range(len(rig)):
            vis = np.flatnonzero(truth.visible[t, :, c])
            if not len(vis):
                continue
            share = visible_fraction(truth, rig, t, c, 0.005)[vis]
            _, cols, _ = match_dots(frame.dots[c].centres_px, truth.projected_px[t, vis, c], radius_px=2.0)
            hit = np.zeros(len(vis), dtype=bool)
            hit[cols] = True
            for lo, hi, label in bins:
                sel = (share >= lo) & (share < hi)
                found[label][0] += int(hit[sel].sum())
                found[label][1] += int(sel.sum())
    return [f"| {name} | {label} | {n} | {100 * k / max(n, 1):.1f} |" for label, (k, n) in found.items()]


def row(name: str, config: str, r: Detection2DReport, cpu_ms: float, wall_ms: float) -> str:
    return (f"| {name} | {config} | {r.n_visible} | {100 * r.recall:.2f} | {100 * r.precision:.2f} | "
            f"{r.median_error_px:.3f} | {r.p95_error_px:.3f} | {r.mean_iou:.4f} | {cpu_ms:.1f} | {wall_ms:.1f} |")


def shape_operators(truth: GroundTruth, frame: int) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Per dot, the shape operator (2, 2) fitted to its neighbours' normal offsets (within 40 mm)."""
    x, n = truth.dots_m[frame], truth.normals[frame]
    e1, e2 = tangent_basis(n)
    shapes = np.zeros((len(x), 2, 2))
    for i in range(len(x)):
        d = x - x[i]
        near = (np.linalg.norm(d, axis=1) < 0.04) & (np.arange(len(x)) != i)
        u, v, h = d[near] @ e1[i], d[near] @ e2[i], d[near] @ n[i]
        design = np.stack([u * u, 2 * u * v, v * v], axis=1)
        coef, *_ = np.linalg.lstsq(design, -2 * h, rcond=None)
        shapes[i] = [[coef[0], coef[1]], [coef[1], coef[2]]]
    return shapes, (e1, e2)


def bias_table(session: Path, truth: GroundTruth, frames: list, radius_m: float) -> list[str]:
    """Predicted centroid offsets (flat / curved) and measured offsets of the matched detections."""
    from spinemocap.evaluation.detections import match_dots
    from spinemocap.io.calibration import read_calibration

    rig = read_calibration(session / "calibration.toml")
    flat, curved, measured = [], [], []
    for t, frame in enumerate(frames):
        shapes, basis = shape_operators(truth, t)
        for c, cam in enumerate(rig):
            vis = np.flatnonzero(truth.visible[t, :, c])
            if not len(vis):
                continue
            rows, cols, _ = match_dots(frame.dots[c].centres_px, truth.projected_px[t, vis, c], radius_px=2.0)
            idx = vis[cols]
            centres, normals = truth.dots_m[t, idx], truth.normals[t, idx]
            b = (basis[0][idx], basis[1][idx])
            flat.append(hole_centroid_offset_px(cam, centres, normals, radius_m, basis=b))
            curved.append(hole_centroid_offset_px(cam, centres, normals, radius_m, shape_per_m=shapes[idx], basis=b))
            measured.append(frame.dots[c].centres_px[rows] - truth.projected_px[t, idx, c])
    f, k, m = (np.concatenate(a) for a in (flat, curved, measured))
    lines = ["| quantity (px) | mean norm | p95 norm | max norm |", "|---|---|---|---|"]
    for name, values in (("predicted bias, flat hole (perspective only)", f),
                         ("predicted bias, curved hole (perspective + curvature)", k),
                         ("measured offset (detection − projected centre)", m),
                         ("measured − predicted (curved): corrected error", m - k)):
        norm = np.linalg.norm(values, axis=1)
        lines.append(f"| {name} | {norm.mean():.4f} | {np.percentile(norm, 95):.4f} | {norm.max():.4f} |")
    corr = np.corrcoef(k.ravel(), m.ravel())[0, 1]
    lines.append(f"\ncorrelation of predicted (curved) and measured offset components: {corr:.2f}")
    return lines


def maskrcnn_rows(weights: Path, sessions: dict[str, Path]) -> list[str]:
    import torch
    from spinemocap_detectors.maskrcnn.detector import MaskRcnnTapeDetector

    from spinemocap.evaluation.detections import mask_iou

    detectors = {refine: MaskRcnnTapeDetector(weights=weights, device="cpu", threads=1, refine=refine)
                 for refine in ("none", "edges", "colour")}
    info = detectors["none"].training
    lines = [f"weights: {weights} (epochs {info.get('epochs')}, validation IoU at working size "
             f"{info.get('val_iou')})", "",
             "| capture | images with tape | mean IoU, network alone (refine=none) | refine=edges | "
             "refine=colour (default) | CPU ms/image (1 thread): none / edges / colour |",
             "|---|---|---|---|---|---|"]
    for name, session in sessions.items():
        truth = load_ground_truth(session)
        ious: dict[str, list[float]] = {refine: [] for refine in detectors}
        seconds = dict.fromkeys(detectors, 0.0)
        n = 0
        with open_session(session) as sess:
            for f in range(sess.n_frames):
                for c, image in enumerate(sess.read_frame(f)):
                    if not truth.visible[f, :, c].any():
                        continue
                    gt = truth.tape_mask(c, f)
                    for refine, detector in detectors.items():
                        t0 = time.perf_counter()
                        ious[refine].append(mask_iou(detector.detect(image), gt))
                        seconds[refine] += time.perf_counter() - t0
                    n += 1
        times = " / ".join(f"{1e3 * seconds[r] / max(n, 1):.0f}" for r in detectors)
        lines.append(f"| {name} | {n} | {np.mean(ious['none']):.4f} | {np.mean(ious['edges']):.4f} | "
                     f"{np.mean(ious['colour']):.4f} | {times} |")
    if torch.cuda.is_available():
        lines.append("(a CUDA GPU is present: rerun with device='cuda' for GPU times)")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/bench_detect"))
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--maskrcnn", type=Path, default=None, help="Mask R-CNN weights to evaluate")
    parser.add_argument("--skip", nargs="*", default=[], help="captures to skip")
    parser.add_argument("--maskrcnn-only", action="store_true", help="only the Mask R-CNN table")
    parser.add_argument("--matrix", action="store_true", help="only the tape-colour × skin-tone table")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    args.work.mkdir(parents=True, exist_ok=True)
    if args.matrix:
        print("\n".join(matrix_rows(args.work, args.frames)))
        return
    sessions = {name: ensure_capture(args.work, name, args.frames) for name in CAPTURES if name not in args.skip}
    train = sessions.pop("train-colour", None)
    if args.maskrcnn_only:
        if args.maskrcnn is not None:
            print("\n".join(maskrcnn_rows(args.maskrcnn, sessions)))
        return
    dots = CentroidDotDetector()
    supervised = None
    if train is not None:
        truth = load_ground_truth(train)
        with open_session(train) as sess:
            images = [im for f in range(min(2, sess.n_frames)) for im in sess.read_frame(f)]
        masks = [truth.tape_mask(c, f) for f in range(min(2, truth.n_frames)) for c in range(len(truth.camera_names))]
        supervised = ClassicalTapeDetector().fit(images, masks)
    print("| capture | tape colour model | visible holes | recall % | precision % | median px | p95 px | "
          "mask IoU | CPU ms/image | wall ms/image |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    clean_frames = None
    curves: list[str] = []
    by_share: list[str] = []
    strict_rows: list[str] = []
    for name, session in sessions.items():
        truth = load_ground_truth(session)
        configs: dict[str, ClassicalTapeDetector] = {"per-image clustering": ClassicalTapeDetector()}
        with open_session(session) as sess:
            sample = [im for i in (0, sess.n_frames // 2, sess.n_frames - 1) for im in sess.read_frame(i)]
        try:
            configs["learned from 3 frames (unsupervised)"] = ClassicalTapeDetector().learn(sample)
        except ValueError as exc:
            print(f"| {name} | unsupervised learning failed: {exc} | | | | | | | | |")
        if supervised is not None:
            configs["learned from another capture's masks"] = supervised
        for config, tape in configs.items():
            report, cpu_ms, wall_ms, frames = run(session, tape, dots, truth)
            print(row(name, config, report, cpu_ms, wall_ms))
            if name == "clean" and config.startswith("learned from 3"):
                clean_frames = frames
            if config.startswith("learned from another"):
                if name != "clean":  # the detector that rejects fits of holes whose centre is hidden
                    rejected, cpu_k, wall_k, rejected_frames = run(session, tape, CentroidDotDetector(keep_hidden=False),
                                                                   truth)
                    print(row(name, config + ", hidden centres rejected", rejected, cpu_k, wall_k))
                    strict_rows.append(strict_row(name + " (hidden centres rejected)", rejected_frames, truth))
                *_, low_frames = run(session, tape, CentroidDotDetector(min_score=0.3), truth)
                curves += threshold_rows(name, low_frames, truth, (0.3, 0.5, 0.65, 0.8))
                by_share += recall_by_visibility(name, session, frames, truth)
                strict_rows.append(strict_row(name, frames, truth))
    if curves:
        print("\n| capture | min_score | recall % | precision % | precision % (strict) | median px | p95 px |")
        print("|---|---|---|---|---|---|---|")
        print("\n".join(curves))
    if by_share:
        print("\n| capture | visible holes (centre seen), by share of the hole seen | holes | recall % |")
        print("|---|---|---|---|")
        print("\n".join(by_share))
    if strict_rows:
        print("\n| capture | true positives | hits on holes with a hidden centre | false positives | "
              "precision % | precision % (strict: those hits count as false) |")
        print("|---|---|---|---|---|---|")
        print("\n".join(strict_rows))
    if clean_frames is not None:
        print()
        truth = load_ground_truth(sessions["clean"])
        for line in bias_table(sessions["clean"], truth, clean_frames, radius_m=0.005):
            print(line)
    if args.maskrcnn is not None:
        print()
        for line in maskrcnn_rows(args.maskrcnn, sessions):
            print(line)


if __name__ == "__main__":
    main()
