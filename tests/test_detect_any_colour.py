"""Tape of any colour, holes of either polarity: the perforation lattice decides, not a colour.

Black tape whose holes show light skin (bright holes in dark tape), white tape on very dark skin
(dark holes in light tape), and tape that touches a background of its own colour — a black tape
at the body's silhouette against a dark backdrop, a white one against a white wall — where the
tape and the background are one colour component and only the lattice says which part is tape.
Before the lattice cut (``lattice_region``) the drawn same-colour cases gave no mask at all
(per-image and learned: "the tape was found in none of the images").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import test_detect_drawing as drawing
from spinemocap_detectors.classical import ClassicalTapeDetector
from spinemocap_detectors.colour import load_colour_lut, save_colour_lut
from spinemocap_detectors.dots import CentroidDotDetector
from test_detect_drawing import draw_tape

from spinemocap.evaluation.detections import evaluate_frames, mask_iou, match_dots
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.stages.detect import detect_frame

TAPE = ClassicalTapeDetector()
DOTS = CentroidDotDetector()
WHITE_RGB = (242, 242, 242)
DARK_SKIN_RGB = (64, 41, 31)


def _against_own_colour(colour: str, skin_rgb: tuple[int, int, int], seed: int) -> tuple[np.ndarray, drawing.Drawn]:
    """A drawn tape whose left edge lies on a background of exactly the tape's colour."""
    old_skin, old_colours = drawing.SKIN_RGB, dict(drawing.TAPE_COLOURS)
    drawing.SKIN_RGB = skin_rgb
    drawing.TAPE_COLOURS["white"] = WHITE_RGB
    try:
        drawn = draw_tape(colour=colour, seed=seed, angle_deg=8 + 20 * seed)
    finally:
        drawing.SKIN_RGB = old_skin
        drawing.TAPE_COLOURS.clear()
        drawing.TAPE_COLOURS.update(old_colours)
    image = drawn.image.copy()
    left = int(np.flatnonzero(drawn.mask.any(axis=0)).min()) + 10
    backdrop = np.zeros(image.shape[:2], dtype=bool)
    backdrop[:, :left] = True
    backdrop &= ~drawn.mask
    tape_rgb = np.array(WHITE_RGB if colour == "white" else drawing.TAPE_COLOURS[colour], float)
    noise = np.random.default_rng(seed).normal(0.0, 2.0, (int(backdrop.sum()), 3))
    image[backdrop] = np.clip(np.round(tape_rgb + noise), 0, 255).astype(np.uint8)
    return image, drawn


def _recall(drawn: drawing.Drawn, image: np.ndarray, mask: np.ndarray) -> tuple[float, int, np.ndarray]:
    dots = DOTS.detect(image, mask)
    truth = drawn.centres_px[drawn.visible]
    rows, _, dist = match_dots(dots.centres_px, truth, radius_px=2.0)
    return len(rows) / len(truth), len(dots) - len(rows), dist


@pytest.mark.parametrize(("colour", "skin"), [("black", drawing.SKIN_RGB), ("white", drawing.SKIN_RGB),
                                              ("white", DARK_SKIN_RGB)])
def test_tape_touching_a_background_of_its_colour_is_cut_out_by_its_lattice(colour: str, skin) -> None:
    images = [_against_own_colour(colour, skin, seed) for seed in range(3)]
    for image, drawn in images:  # per-image clustering
        mask = TAPE.detect(image)
        assert mask_iou(mask, drawn.mask) > 0.85  # the margin beside the backdrop is estimated (0.88–0.90)
        recall, false_pos, err = _recall(drawn, image, mask)
        assert recall == 1.0 and false_pos == 0 and np.median(err) < 0.05
    learned = TAPE.learn([image for image, _ in images])  # was: ValueError, found in none of the images
    assert learned.colour is not None and learned.colour.lattice  # learned against the skin, lattice-judged
    for image, drawn in images:
        recall, false_pos, _ = _recall(drawn, image, learned.detect(image))
        assert recall == 1.0 and false_pos == 0


def test_lattice_flag_of_a_colour_model_round_trips(tmp_path: Path) -> None:
    images = [_against_own_colour("black", drawing.SKIN_RGB, seed)[0] for seed in range(2)]
    learned = TAPE.learn(images)
    assert learned.colour is not None and learned.colour.lattice
    path = save_colour_lut(tmp_path / "black.npz", learned.colour)
    loaded = load_colour_lut(path)
    assert loaded.lattice and np.array_equal(loaded.table, learned.colour.table)


def _evaluate(session: Path, tape: ClassicalTapeDetector):
    truth = load_ground_truth(session)
    frames, masks = [], []
    with open_session(session) as sess:
        for f in range(sess.n_frames):
            frames.append(detect_frame(sess.read_frame(f), tape, DOTS, keep_masks=True))
            masks.append([truth.tape_mask(c, f) for c in range(len(sess.camera_names))])
    candidates = truth.in_image & truth.unoccluded & ~truth.facing
    return evaluate_frames(frames, truth.projected_px, truth.visible, candidates=candidates, truth_masks=masks)


CONDITIONS = {"black-on-light": ("black", "light"), "white-on-dark": ((0.95, 0.95, 0.95), (0.25, 0.16, 0.12))}


@pytest.fixture(scope="module", params=list(CONDITIONS))
def coloured_capture(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from spinemocap.synth import make_capture

    tape, skin = CONDITIONS[request.param]
    root = tmp_path_factory.mktemp("colour") / request.param
    make_capture(root, preset="small", n_frames=4, seed=3, tape_colour=tape, skin_tone=skin)
    return root


@pytest.mark.render
def test_rendered_black_and_white_tape_detected(coloured_capture: Path) -> None:
    with open_session(coloured_capture) as sess:
        sample = [image for f in (0, 3) for image in sess.read_frame(f)]
    for tape in (TAPE, TAPE.learn(sample)):
        report = _evaluate(coloured_capture, tape)
        assert report.n_visible > 300
        # measured (612×400): recall 1.0, precision 1.0, median 0.02 px, p95 0.13–0.16 px
        assert report.recall >= 0.99 and report.precision == 1.0
        assert report.median_error_px < 0.05 and report.p95_error_px < 0.25


@pytest.mark.render
@pytest.mark.slow
def test_rendered_black_and_white_tape_tracked(coloured_capture: Path, tmp_path: Path) -> None:
    from spinemocap.config import resolve_config
    from spinemocap.evaluation.tracks import evaluate_track
    from spinemocap.tracking import run_track

    track = run_track(coloured_capture, tmp_path / "t.track.npz", resolve_config({"mrf": "fast"}), restart=True)
    ev = evaluate_track(track, coloured_capture)
    assert ev.completeness == 1.0 and ev.label_accuracy > 0.99
    assert ev.overall.mean_mm < 0.5
