"""Conditions that used to fail (issue 15): a two-camera rig whose epipolar lines run along the
tape's rows, and striped tape. Rendered captures, tracked or detected as a user would."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from spinemocap_detectors.dots import CentroidDotDetector

from spinemocap.api import evaluate, track
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.stages.candidates import dominated
from spinemocap.synth import make_capture

pytestmark = pytest.mark.render


def test_two_view_points_are_not_ranked_by_their_residual_when_asked() -> None:
    # points 0 and 1 share blob 0 of camera 0; point 1 fits 0.1 px better
    blob_ids = np.array([[0, 0], [0, 1], [1, 2]])
    error = np.array([0.2, 0.1, 0.3])
    assert dominated(blob_ids, error).tolist() == [False, False, False]  # blob (1, 0) is point 0's alone
    shared = np.array([[0, 0], [0, 1], [1, 0]])  # point 0's blobs are both used by better points
    assert dominated(shared, np.array([0.2, 0.1, 0.05])).tolist() == [True, False, False]
    assert not dominated(shared, np.array([0.2, 0.1, 0.05]), by_error=False).any()
    three = np.array([[0, 0, 0], [0, 0, -1]])  # more views always wins
    assert dominated(three, np.array([0.5, 0.0]), by_error=False).tolist() == [False, True]


def test_two_side_by_side_cameras_track_every_dot_with_its_label(tmp_path: Path) -> None:
    from spinemocap.evaluation.conditions import _capture_kwargs, select_conditions

    session = tmp_path / "two"
    (condition,) = select_conditions(quick=False, only=("cameras-2",))  # the benchmark's row
    make_capture(session, n_frames=5, seed=0, **_capture_kwargs(condition.settings()))
    result = track(session, tmp_path / "two.npz")
    report = evaluate(result, session)
    # before issue 15's fix: 5.9 mm, labels 0.92 (row-shifted ghosts kept for real dots)
    assert len(result.failed_frames) == 0
    assert report.completeness == 1.0 and report.label_accuracy == 1.0
    assert report.overall.mean_mm < 1.0  # measured 0.69 mm on 5 frames of the conditions benchmark


def test_striped_tape_holes_are_found_and_the_stripes_are_not(tmp_path: Path) -> None:
    session = tmp_path / "stripes"
    # white stripes on blue tape, on Fitzpatrick III skin (as the conditions benchmark's row; white
    # stripes on the lightest skins are nearly the skin's colour, and still fail)
    make_capture(session, n_frames=1, seed=0, tape_pattern="stripes", skin_tone="fitzpatrick-3",
                 image_format="jpg")
    gt = load_ground_truth(session)
    with open_session(session) as s:
        images = s.read_frame(0)
    detector = CentroidDotDetector()
    found = spurious = seen = 0
    for c, image in enumerate(images):
        visible = gt.visible[0, :, c]
        if visible.sum() < 10:
            continue
        dots = detector.detect(image, gt.tape_mask(c, 0))
        truth = gt.projected_px[0, visible, c]
        dist = np.linalg.norm(dots.centres_px[:, None] - truth[None], axis=2)
        seen += len(truth)
        found += int((dist.min(axis=0) < 1.0).sum()) if len(dots) else 0
        spurious += int((dist.min(axis=1) >= 3.0).sum()) if len(dots) else 0
    # before: the white stripes were taken for holes (0–1 of 22 found per camera, ~20 spurious)
    assert seen >= 60
    assert found >= 0.8 * seen, (found, seen)
    assert spurious == 0
