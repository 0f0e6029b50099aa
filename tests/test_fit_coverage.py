"""Coverage weights of partly seen holes and the normals they are judged with (docs/model_fitting.md#partly-seen-holes)."""

from __future__ import annotations

import numpy as np

from spinemocap.stages.fit.coverage import coverage_weights, tolerated_coverage
from spinemocap.stages.fit.measured import MeasuredDots, trusted_normals


def test_a_blob_weighs_by_the_bias_its_missing_part_can_cause() -> None:
    coverage = np.array([[1.2, 1.0, 0.8, 0.5, np.nan]])
    w = coverage_weights(coverage, np.full(coverage.shape, 2.5), noise_px=0.25)
    # b = r (1 − κ)/κ: 0, 0, 0.625 px, 2.5 px; unknown coverage keeps its weight
    np.testing.assert_allclose(w, [[1.0, 1.0, 0.0625 / (0.0625 + 0.625**2), 0.0625 / (0.0625 + 6.25), 1.0]])


def test_a_frame_whose_diameters_scatter_tolerates_more() -> None:
    rng = np.random.default_rng(0)
    steady = np.exp(rng.normal(0.0, 0.02, (4, 20)))
    noisy = np.exp(rng.normal(0.0, 0.3, (4, 20)))
    assert np.median(tolerated_coverage(steady) / steady) < 1.1
    assert np.median(tolerated_coverage(noisy) / noisy) > 1.5
    few = np.array([[0.7, np.nan, 0.9]])
    np.testing.assert_array_equal(tolerated_coverage(few), few)  # too few blobs to know the scatter


def test_normals_are_trusted_only_where_the_measured_neighbours_agree() -> None:
    # a 3 × 3 grid of measured dots in the plane z = 0, edges to the 4-neighbours
    xy = np.array([(x, y) for y in range(3) for x in range(3)], dtype=float) * 10.0
    positions = np.c_[xy, np.zeros(9)]
    edges = np.array([(i, i + 1) for i in range(9) if i % 3 < 2] + [(i, i + 3) for i in range(6)])
    measured = MeasuredDots(np.ones(9, bool), positions, np.zeros(9), np.full(9, 4), 0.25)
    up = np.tile([0.0, 0.0, 1.0], (9, 1))
    tilted = np.tile([np.sin(np.deg2rad(8)), 0.0, np.cos(np.deg2rad(8))], (9, 1))
    np.testing.assert_array_equal(trusted_normals(measured, edges, up), up)
    assert np.isnan(trusted_normals(measured, edges, tilted)).all()
    alone = MeasuredDots(np.eye(9, dtype=bool)[0], positions, np.zeros(9), np.full(9, 4), 0.25)
    assert np.isnan(trusted_normals(alone, edges, up)).all()  # no measured neighbours: no plane
