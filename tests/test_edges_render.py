"""Candidates and edge selection on rendered synthetic captures, from the built-in detectors' blobs."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from spinemocap.evaluation.detections import match_dots
from spinemocap.evaluation.edges import point_dot_ids, score_edges
from spinemocap.io.calibration import read_calibration
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.layout_file import resolve_layout
from spinemocap.io.session import open_session
from spinemocap.plugin.registry import Registry
from spinemocap.stages.candidates import triangulate_candidates
from spinemocap.stages.detect import detect_frame
from spinemocap.stages.edges import select_edges
from spinemocap.synth import CaptureInfo

pytestmark = pytest.mark.render


@pytest.fixture(scope="module", params=[9, 25], ids=["22-dots", "62-dots"])
def capture(request: pytest.FixtureRequest, render_capture: Callable[..., CaptureInfo]) -> Path:
    rows = request.param
    return render_capture(preset="small", n_frames=2, occluders="none", motion="hip-circles", seed=1,
                          rows=None if rows == 9 else rows, tape_start_m=0.17 if rows == 9 else 0.05).session_dir


def test_detected_blobs_give_the_tape(capture: Path) -> None:
    gt = load_ground_truth(capture)
    rig = read_calibration(capture / "calibration.toml")
    layout = resolve_layout(str(gt.directory / gt.meta.layout_file))
    registry = Registry.load(load_entry_points=False)
    tape = registry.tape_detectors.get("classical").factory()
    dots = registry.dot_detectors.get("centroid").factory()
    solver = registry.solvers.get("highs").factory()
    with open_session(capture) as session:
        for frame in range(gt.n_frames):
            detections = detect_frame(session.read_frame(frame), tape, dots, keep_masks=True)
            truth = []
            for c in range(len(rig)):
                projected = np.where(gt.visible[frame, :, c, None], gt.projected_px[frame, :, c], np.nan)
                ids = np.full(len(detections.dots[c]), -1, dtype=np.int64)
                found, dot, _ = match_dots(detections.dots[c].centres_px, projected, radius_px=3.0)
                ids[found] = dot
                truth.append(ids)
            points = triangulate_candidates(rig, detections)
            selection = select_edges(points, layout, solver)
            score = score_edges(selection, point_dot_ids(points, truth), layout)
            assert selection.diagnostics["lp_status"] == "optimal"
            assert score.precision >= 0.99 and score.recall >= 0.95, (frame, score)
