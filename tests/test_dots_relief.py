"""The dot detector on a back with relief: holes on the far wall of a spinal furrow, seen obliquely
beside less oblique ones (small render, ground-truth tape masks; docs/detection.md#the-centroid-dot-detector)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from spinemocap_detectors.dots import CentroidDotDetector

from spinemocap.evaluation.detections import match_dots
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.synth import CaptureInfo

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def furrow(render_capture: Callable[..., CaptureInfo]) -> Path:
    return render_capture(preset="small", n_frames=2, furrow_mm=9.0, seed=0).session_dir


def test_foreshortened_holes_beside_less_oblique_ones_are_kept(furrow: Path) -> None:
    # measured (2 frames × 4 cameras that see the tape): the oblique cameras find 0.82–0.91 of
    # their visible holes, 0.45–0.60 when the size test compared areas only (a hole seen at 75°
    # has a quarter of its face-on neighbours' area); mean 0.93 (0.77 before); median error 0.07 px
    truth = load_ground_truth(furrow)
    detector = CentroidDotDetector()
    recall, errors = [], []
    with open_session(furrow) as session:
        for f in range(session.n_frames):
            for c, image in enumerate(session.read_frame(f)):
                visible = np.flatnonzero(truth.visible[f, :, c])
                if len(visible) < 10:
                    continue
                dots = detector.detect(image, truth.tape_mask(c, f))
                rows, _, dist = match_dots(dots.centres_px, truth.projected_px[f, visible, c], radius_px=2.0)
                recall.append(len(rows) / len(visible))
                errors.append(dist)
    assert len(recall) >= 6
    assert min(recall) >= 0.75, recall
    assert float(np.mean(recall)) >= 0.9, recall
    assert float(np.median(np.concatenate(errors))) <= 0.15


def test_only_a_blob_squeezed_like_a_neighbour_pleads_foreshortening() -> None:
    from spinemocap_detectors.dots import _moment_axes, _squeezed_alike

    # second moments of ellipses: long axis along x (cxx > cyy), or along y, or round
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [0.0, 10.0], [10.0, 10.0]])
    along_x, along_y, round_ = (4.0, 1.5, 0.0), (1.5, 4.0, 0.0), (4.0, 4.0, 0.0)
    cxx, cyy, cxy = (np.array(v) for v in zip(along_x, along_x, round_, round_, along_y, strict=True))
    major, minor, angle = _moment_axes(cxx, cyy, cxy)
    reference = np.ones(5, dtype=bool)
    ok = _squeezed_alike(centres, np.sqrt(minor / major), angle, np.array([0, 4]), reference)
    # blob 0 has a neighbour (1) squeezed along x like itself; blob 4, squeezed along y, has none
    assert ok.tolist() == [True, False]
