"""The classical tape detector without a colour model (per-image clustering, unsupervised learning)
under occlusion: skin-coloured balls must not be taken for the tape.

Before the lattice evidence, the gaps between (or the shading on) thousands of skin-coloured
balls looked like the perforations of a skin-coloured cluster: per-image clustering and
``learn()`` picked skin (mask IoU ≈ 0.01) and ``spinemocap track`` without ``--weights`` tracked
nothing (completeness 0) on a moderately occluded session.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
from spinemocap_detectors._perforations import find_perforations, lattice_evidence
from spinemocap_detectors.classical import ClassicalTapeDetector
from test_detect_drawing import SKIN_RGB, draw_tape

from spinemocap.config import resolve_config
from spinemocap.evaluation.detections import mask_iou
from spinemocap.evaluation.tracks import evaluate_track
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.synth import CaptureInfo
from spinemocap.tracking import run_track

TAPE = ClassicalTapeDetector()


def _balls(size_px: tuple[int, int] = (640, 480), n: int = 900, seed: int = 0) -> np.ndarray:
    """Shaded skin-coloured discs of random sizes over a dark background (no tape)."""
    rng = np.random.default_rng(seed)
    w, h = size_px
    image = np.full((h, w, 3), 25.0)
    for cx, cy, r in zip(rng.uniform(0, w, n), rng.uniform(0, h, n), rng.uniform(4, 16, n), strict=True):
        x0, x1, y0, y1 = max(0, int(cx - r)), min(w, int(cx + r) + 1), max(0, int(cy - r)), min(h, int(cy + r) + 1)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        inside = np.hypot(xx - cx, yy - cy) < r
        shade = np.clip(1.1 - 0.5 * np.hypot(xx - cx + 0.3 * r, yy - cy + 0.3 * r) / r, 0.4, 1.1)
        patch = image[y0:y1, x0:x1]
        patch[inside] = np.array(SKIN_RGB, float)[None] * shade[inside][:, None]
    return np.clip(image + rng.normal(0, 2, image.shape), 0, 255).astype(np.uint8)


def test_lattice_evidence_counts_the_perforations_of_a_drawn_tape() -> None:
    drawn = draw_tape(colour="blue", seed=1)
    binary = (np.linalg.norm(drawn.image.astype(float) - (40, 90, 200), axis=2) < 60).astype(np.uint8)
    perf = find_perforations(binary, drawn.image, min_hole_px=5, max_hole_px=2000, contrast=15)
    index = int(np.argmax(perf.count))
    evidence = lattice_evidence(perf, index, drawn.image, lattice_ratio=3.0, colour_tolerance=0.4)
    assert evidence.holes == len(drawn.centres_px) == 22
    assert 0.12 < evidence.density < 0.25  # 22 holes of 10 mm on a 50 × 204 mm strip: 0.17
    assert evidence.surround < 0.2  # the holes show the skin around the tape


@pytest.mark.slow
def test_skin_coloured_balls_alone_are_not_tape() -> None:
    for seed in range(3):
        image = _balls(seed=seed)
        assert TAPE.auto_evidence(image)[0] is None
        assert not TAPE.detect(image).any()
    with pytest.raises(ValueError, match="none of the images"):
        TAPE.learn([_balls(seed=s) for s in range(2)])


def test_drawn_tape_among_balls_is_found_per_image() -> None:
    drawn = draw_tape(colour="pink", seed=2, angle_deg=15.0)
    balls = _balls(seed=5, n=500)
    far = np.hypot(*(np.mgrid[0:480, 0:640][::-1] - np.array([320, 240])[:, None, None])) > 170
    image = np.where(far[..., None], balls, drawn.image)  # balls around the taped skin, none on it
    mask = TAPE.detect(image)
    assert mask_iou(mask, drawn.mask) > 0.95


@pytest.fixture(scope="module")
def occluded(render_capture: Callable[..., CaptureInfo]) -> Path:
    return render_capture(preset="small", n_frames=3, occluders="moderate", seed=11).session_dir


def _mean_iou(session: Path, tape: ClassicalTapeDetector) -> float:
    truth = load_ground_truth(session)
    ious = []
    with open_session(session) as sess:
        for f in range(sess.n_frames):
            for c, image in enumerate(sess.read_frame(f)):
                if truth.visible[f, :, c].any():
                    ious.append(mask_iou(tape.detect(image), truth.tape_mask(c, f)))
    return float(np.mean(ious))


@pytest.mark.render
@pytest.mark.slow
def test_moderate_occlusion_per_image_and_learned(occluded: Path) -> None:
    cv2.setNumThreads(1)
    assert _mean_iou(occluded, TAPE) > 0.85  # was 0.01: skin picked
    with open_session(occluded) as sess:
        images = [image for f in range(sess.n_frames) for image in sess.read_frame(f)]
    learned = TAPE.learn(images)
    assert learned.colour is not None and learned._coverage(images) < 0.02  # the tape, not the skin
    assert _mean_iou(occluded, learned) > 0.88


@pytest.mark.render
@pytest.mark.slow
def test_track_learns_the_colour_of_an_occluded_session(occluded: Path, tmp_path: Path) -> None:
    config = resolve_config({"mrf": "fast"})  # default: learn the tape colour from the session itself
    track = run_track(occluded, tmp_path / "moderate.track.npz", config, restart=True)
    ev = evaluate_track(track, occluded)
    assert ev.completeness > 0.99  # was 0: no tape found in any frame
    assert ev.label_accuracy > 0.99
    assert ev.overall.median_mm < 0.5
