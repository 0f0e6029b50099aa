"""Evaluation against ground truth and the temporal gap filling, on known numbers."""

from __future__ import annotations

import numpy as np
import pytest

from spinemocap.evaluation.tracks import evaluate_positions
from spinemocap.layout import kinesio_layout
from spinemocap.stages.temporal import fill_gaps
from spinemocap.synth.observe import tape_on_back
from spinemocap.types import DotStatus


def truth(n_frames: int = 5) -> np.ndarray:
    layout = kinesio_layout()
    return np.stack([tape_on_back(layout, twist_deg=2.0 * t).positions_m for t in range(n_frames)])


def test_errors_views_and_completeness() -> None:
    gt = truth()
    est = gt.copy()
    est[:, :, 0] += 0.001  # 1 mm everywhere
    est[2, 5, 2] += 0.003  # one dot at sqrt(1 + 9) mm
    status = np.full(gt.shape[:2], DotStatus.MEASURED, np.int8)
    status[4, 7] = DotStatus.MISSING
    views = np.full(gt.shape[:2], 4)
    views[0, :3] = 1
    ev = evaluate_positions(np.arange(5), est, status, gt, views)
    assert ev.completeness == pytest.approx(1 - 1 / gt[..., 0].size)
    assert ev.overall.median_mm == pytest.approx(1.0)
    assert ev.overall.max_mm == pytest.approx(np.sqrt(10.0))
    assert ev.by_views()["1"].n == 3 and ev.by_views()["1"].mean_mm == pytest.approx(1.0)
    assert ev.label_accuracy == 1.0


def test_row_shift_is_a_label_error() -> None:
    gt = truth(2)
    layout = kinesio_layout()
    est = gt.copy()
    # Frame 1: the whole tape shifted by two rows (5 dots) along the tape: every label wrong
    # where a neighbour exists at the shifted place.
    est[1, :-5] = gt[1, 5:]
    status = np.full(gt.shape[:2], DotStatus.MEASURED, np.int8)
    ev = evaluate_positions(np.arange(2), est, status, gt, np.full(gt.shape[:2], 4))
    assert ev.frames_with_label_errors == 1
    assert ev.label_accuracy == pytest.approx((layout.n_dots + 5) / (2 * layout.n_dots))


def test_fill_gaps_marks_and_interpolates() -> None:
    t = np.arange(30.0)
    positions = np.stack([np.sin(t / 6), np.cos(t / 6), t / 30], axis=1)[:, None, :].repeat(2, axis=1)
    status = np.full((30, 2), DotStatus.MEASURED, np.int8)
    truth_values = positions.copy()
    positions[10:14, 0] = np.nan
    status[10:14, 0] = DotStatus.MISSING
    positions[5:20, 1] = np.nan  # 15 frames: longer than the limit
    status[5:20, 1] = DotStatus.MISSING
    filled, new_status = fill_gaps(positions, status, max_gap_frames=5)
    assert np.all(new_status[10:14, 0] == DotStatus.GAP_FILLED)
    assert np.abs(filled[10:14, 0] - truth_values[10:14, 0]).max() < 2e-3  # smooth motion: cubic is close
    assert np.all(new_status[5:20, 1] == DotStatus.MISSING) and np.all(np.isnan(filled[5:20, 1]))
    unchanged, _ = fill_gaps(positions, status, max_gap_frames=0)
    assert np.all(np.isnan(unchanged[10, 0]))
