"""Classical tape detector + centroid dot detector on drawn images with exact hole centres.

The drawings (``test_detect_drawing.py``) composite flat ellipses by area coverage, so a hole's
area centroid is its centre: the errors here are the detector's own (noise, blur, JPEG, shading).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from spinemocap_detectors.classical import ClassicalTapeDetector
from spinemocap_detectors.colour import load_colour_lut, save_colour_lut
from spinemocap_detectors.dots import CentroidDotDetector
from test_detect_drawing import SKIN_RGB, draw_tape

from spinemocap.evaluation.detections import mask_iou, match_dots
from spinemocap.stages.detect import detect_frame

TAPE = ClassicalTapeDetector()
DOTS = CentroidDotDetector()


def _score(drawn, dots, radius_px: float = 2.0) -> tuple[float, int, np.ndarray]:
    """Recall over visible holes, false positives (unmatched or on hidden holes), errors of matches."""
    truth = drawn.centres_px[drawn.visible]
    rows, _, dist = match_dots(dots.centres_px, truth, radius_px=radius_px)
    return len(rows) / len(truth), len(dots) - len(rows), dist


@pytest.mark.parametrize(("colour", "median_px"), [("blue", 0.05), ("black", 0.05), ("pink", 0.05),
                                                   ("beige", 0.1)])  # beige: 1/5 of blue's contrast to skin
def test_every_hole_found_with_centres_to_a_few_hundredths(colour: str, median_px: float) -> None:
    for seed in range(2):
        drawn = draw_tape(colour=colour, seed=seed, angle_deg=8 + 20 * seed)
        mask = TAPE.detect(drawn.image)
        assert mask_iou(mask, drawn.mask) > 0.97
        recall, false_pos, err = _score(drawn, DOTS.detect(drawn.image, mask))
        assert recall == 1.0 and false_pos == 0
        assert np.median(err) < median_px and err.max() < 3 * median_px


def test_oblique_view_foreshortened_holes() -> None:
    drawn = draw_tape(colour="blue", squash=0.4, angle_deg=-12, seed=3)
    dots = DOTS.detect(drawn.image, TAPE.detect(drawn.image))
    recall, false_pos, err = _score(drawn, dots)
    assert recall == 1.0 and false_pos == 0
    assert np.median(err) < 0.08
    # equivalent diameter of a 10 mm hole squashed to 0.4: 12 px · √0.4
    assert np.median(dots.diameter_px) == pytest.approx(12.0 * np.sqrt(0.4), rel=0.1)


def test_noise_blur_and_jpeg() -> None:
    drawn = draw_tape(colour="black", seed=4, noise=4.0, blur_px=1.0, jpeg=80, shading=0.4)
    recall, false_pos, err = _score(drawn, DOTS.detect(drawn.image, TAPE.detect(drawn.image)))
    assert recall == 1.0 and false_pos == 0
    assert np.percentile(err, 95) < 0.2


def test_no_tape_no_mask_no_dots() -> None:
    rng = np.random.default_rng(0)
    skin = np.clip(np.array(SKIN_RGB)[None, None] + rng.normal(0, 3, (300, 400, 3)), 0, 255).astype(np.uint8)
    assert not TAPE.detect(skin).any()
    frame = detect_frame([skin, skin], TAPE, DOTS, keep_masks=True)
    assert [len(d) for d in frame.dots] == [0, 0]
    assert frame.masks[0] is not None and frame.masks[0].shape == (300, 400)


def _occlude(image: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    out = image.copy()
    cv2.circle(out, (round(centre[0] * 16), round(centre[1] * 16)), round(radius * 16),
               (int(SKIN_RGB[0] * 0.9), int(SKIN_RGB[1] * 0.9), int(SKIN_RGB[2] * 0.9)), -1, cv2.LINE_AA, 4)
    return out


def test_partly_hidden_hole_is_fitted_and_a_hidden_centre_is_placed_right_or_dropped() -> None:
    drawn = draw_tape(colour="blue", seed=5, noise=1.0, angle_deg=0.0)
    r_hole = 6.0  # 5 mm at 1.2 px/mm
    partly, hidden = drawn.centres_px[4], drawn.centres_px[10]
    # a disc whose edge crosses the first hole a third of the way in, and one covering the other's centre
    image = _occlude(drawn.image, partly + np.array([r_hole + 20.0 - 2 * r_hole / 3, 0.0]), 20.0)
    image = _occlude(image, hidden + np.array([-(20.0 - 2.0), 0.0]), 20.0)
    mask = TAPE.detect(image)
    dots = DOTS.detect(image, mask)
    near = np.linalg.norm(dots.centres_px - partly, axis=1)
    assert near.min() < 0.5  # fitted from the tape-bordered edge
    assert dots.score[near.argmin()] < 0.9  # marked as less certain than a whole hole
    # the hidden-centre hole: kept (the default) only at its true centre and scored below a whole
    # hole — never a biased fragment 1–2 px off; with keep_hidden=False it is dropped
    near_hidden = np.linalg.norm(dots.centres_px - hidden, axis=1)
    assert near_hidden.min() < 0.5 or near_hidden.min() > 2.0
    if near_hidden.min() < 0.5:
        assert dots.score[near_hidden.argmin()] < 0.9
    strict = CentroidDotDetector(keep_hidden=False).detect(image, mask)
    assert np.linalg.norm(strict.centres_px - hidden, axis=1).min() > 2.0
    assert np.linalg.norm(strict.centres_px - partly, axis=1).min() < 0.5


def test_specular_spot_on_the_tape_is_not_a_hole() -> None:
    drawn = draw_tape(colour="blue", seed=6, noise=1.0)
    image = drawn.image.copy()
    spot = (drawn.centres_px[0] + drawn.centres_px[2]) / 2  # between holes, on tape
    cv2.circle(image, (round(spot[0]), round(spot[1])), 3, (255, 255, 255), -1, cv2.LINE_AA)
    dots = DOTS.detect(image, TAPE.detect(image))
    assert np.linalg.norm(dots.centres_px - spot, axis=1).min() > 2.0
    assert len(dots) == len(drawn.centres_px)


def test_split_tape_gives_two_pieces_with_their_holes() -> None:
    drawn = draw_tape(colour="pink", seed=7, angle_deg=0.0)
    image = drawn.image.copy()
    y = int(drawn.centres_px[:, 1].mean())
    image[y - 8:y + 8] = np.array(SKIN_RGB, np.uint8)  # a skin-coloured band across the tape
    keep = np.abs(drawn.centres_px[:, 1] - y) > 8 + 7
    mask = TAPE.detect(image)
    n_pieces, _ = cv2.connectedComponents(mask.astype(np.uint8))
    assert n_pieces - 1 == 2
    dots = DOTS.detect(image, mask)
    rows, _, _ = match_dots(dots.centres_px, drawn.centres_px[keep], radius_px=1.0)
    assert len(rows) == keep.sum()


def test_learned_colour_model_round_trip(tmp_path) -> None:
    train = [draw_tape(colour="black", seed=s) for s in range(3)]
    learned = TAPE.fit([d.image for d in train], [d.mask for d in train])
    path = save_colour_lut(tmp_path / "tape.npz", learned.colour)  # type: ignore[arg-type]
    loaded = ClassicalTapeDetector(weights=path)
    assert np.array_equal(loaded.colour.table, learned.colour.table)  # type: ignore[union-attr]
    test = draw_tape(colour="black", seed=9, angle_deg=30.0, occluders=2)
    mask = loaded.detect(test.image)
    assert mask_iou(mask, test.mask) > 0.95
    recall, false_pos, _ = _score(test, DOTS.detect(test.image, mask))
    assert recall == 1.0 and false_pos == 0


def test_unsupervised_learning_matches_per_image_clustering() -> None:
    images = [draw_tape(colour="blue", seed=s).image for s in range(2)]
    learned = TAPE.learn(images)
    test = draw_tape(colour="blue", seed=11, angle_deg=-25.0)
    assert mask_iou(learned.detect(test.image), test.mask) > 0.97


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="uint8"):
        TAPE.detect(np.zeros((10, 10, 3), np.float32))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="mask shape"):
        DOTS.detect(np.zeros((10, 10, 3), np.uint8), np.zeros((5, 5), bool))
    with pytest.raises(ValueError, match="the tape was found in none"):
        TAPE.learn([np.full((50, 60, 3), 128, np.uint8)])


def test_colour_model_file_errors(tmp_path) -> None:
    from spinemocap.errors import InputError

    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not an archive")
    with pytest.raises(InputError, match=r"bad\.npz"):
        load_colour_lut(bad)
    with pytest.raises(InputError, match="cannot read"):
        load_colour_lut(tmp_path / "missing.npz")
