"""Two-camera rigs: every real point is a 2-view point, and the edge program must still select the tape."""

from __future__ import annotations

from pathlib import Path

import pytest

from spinemocap.api import evaluate, track
from spinemocap.synth import CaptureInfo

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def capture(capture_small_seed3: CaptureInfo) -> Path:
    return capture_small_seed3.session_dir


def test_two_cameras_that_see_every_dot_track_every_frame(capture: Path, tmp_path: Path) -> None:
    result = track(capture, tmp_path / "two.track.npz", cameras=["cam2", "cam3"])
    assert len(result.failed_frames) == 0
    report = evaluate(result, capture)
    assert report.completeness == 1.0 and report.label_accuracy == 1.0
    assert report.overall.mean_mm < 0.5  # measured 0.26 mm


def test_support_counts_views_against_the_cameras_that_see_anything() -> None:
    import numpy as np

    from spinemocap.stages.edges import support_views
    from spinemocap.types import CandidatePoints

    def points(blob_ids: list[list[int]]) -> CandidatePoints:
        n = len(blob_ids)
        return CandidatePoints(np.zeros((n, 3)), np.array(blob_ids), np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros(n))

    two_of_six = points([[0, 1, -1, -1, -1, -1], [2, 3, -1, -1, -1, -1]])
    np.testing.assert_array_equal(support_views(two_of_six, 4), [4.0, 4.0])
    many = points([[0, 1, 2, 3, -1, -1], [0, 1, -1, -1, -1, -1]])
    np.testing.assert_array_equal(support_views(many, 4), [4.0, 2.0])  # 4 cameras offer full support
