"""Mutual triangulation and merging (docs/edge_selection.md#1-mutual-triangulation-and-merging) against simulated ground truth."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spinemocap.errors import InputError
from spinemocap.evaluation.edges import point_dot_ids
from spinemocap.layout import kinesio_layout
from spinemocap.stages.candidates import (
    CandidateParams,
    _mutual_best,
    dominated,
    triangulate_candidates,
)
from spinemocap.synth.observe import SimulatedObservation, arc_rig, observe, tape_on_back
from spinemocap.types import Dots2D, FrameDetections

RIG = arc_rig()
LAYOUT = kinesio_layout(9)
POSE = tape_on_back(LAYOUT, twist_deg=8.0, bend_radius_m=0.7)


def _observe(**kw: Any) -> SimulatedObservation:
    kw.setdefault("rng", np.random.default_rng(5))
    return observe(RIG, POSE, **kw)


def test_clean_frame_gives_one_accurate_point_per_dot() -> None:
    obs = _observe(noise_px=0.2)
    points = triangulate_candidates(RIG, obs.detections)
    dots = point_dot_ids(points, obs.truth_ids)
    seen_by_two = np.flatnonzero(obs.visible.sum(axis=0) >= 2)
    real = dots >= 0
    assert sorted(dots[real].tolist()) == sorted(seen_by_two.tolist())  # no duplicate, none lost
    assert np.sum(~real) <= 3  # a few wrong pairings survive pruning; the program rejects them
    err_mm = 1000 * np.linalg.norm(points.positions_m[real] - POSE.positions_m[dots[real]], axis=1)
    assert err_mm.max() < 1.0  # 0.2 px noise at 2.5 m with f = 3000 px: a few tenths of a mm
    # Nearly every view is merged; a grazing camera that sees two dots almost on top of each other
    # keeps its blob for the dot it fits best, so the other loses that view.
    visible = obs.visible.sum(axis=0)[dots[real]]
    assert np.all(points.n_views[real] >= visible - 1)
    assert points.n_views[real].sum() >= 0.9 * visible.sum()
    assert np.all(points.reproj_px < CandidateParams().th1_px)
    # normals face the cameras, like the tape's outward normal
    assert np.all(np.sum(points.normals[real] * POSE.normals[dots[real]], axis=1) > np.cos(np.deg2rad(45)))
    np.testing.assert_allclose(np.linalg.norm(points.normals, axis=1), 1.0)
    d = points.diagnostics
    assert d["n_blobs"] == sum(len(x) for x in obs.detections.dots)
    assert int(d["n_candidates"]) >= int(d["n_merged_points"]) >= len(points)  # type: ignore[call-overload]
    assert d["reason"] == ""


def test_merging_without_pruning_still_merges_every_real_dot_completely() -> None:
    obs = _observe(noise_px=0.3, miss_rate=0.1)
    params = CandidateParams(prune_dominated=False, prune_unseen=False, resolve_shared_blobs=False)
    points = triangulate_candidates(RIG, obs.detections, params)
    dots = point_dot_ids(points, obs.truth_ids)
    detected_in = np.zeros((len(RIG), LAYOUT.n_dots), dtype=int)
    for c, ids in enumerate(obs.truth_ids):
        detected_in[c, ids[ids >= 0]] = 1
    for d in np.flatnonzero(detected_in.sum(axis=0) >= 2):
        mine = np.flatnonzero(dots == d)
        # a point with all detected views exists (possibly with one more, borrowed blob)
        assert points.n_views[mine].max() >= detected_in[:, d].sum()
    assert np.sum(dots < 0) > 0  # this rig makes ghosts: epipolar lines run along the rows


def test_pruning_removes_ghosts_but_no_real_dot() -> None:
    obs = _observe(noise_px=0.3, miss_rate=0.05, n_spurious=5)
    loose = triangulate_candidates(RIG, obs.detections, CandidateParams(prune_dominated=False,
                                                                         prune_unseen=False))
    pruned = triangulate_candidates(RIG, obs.detections)
    loose_dots, pruned_dots = point_dot_ids(loose, obs.truth_ids), point_dot_ids(pruned, obs.truth_ids)
    assert set(pruned_dots[pruned_dots >= 0]) == set(loose_dots[loose_dots >= 0])
    assert np.sum(pruned_dots < 0) < 0.5 * np.sum(loose_dots < 0)
    assert int(pruned.diagnostics["n_dominated"]) > 0  # type: ignore[call-overload]


def test_distorted_rig() -> None:
    rig = arc_rig(distortion=np.array([-0.12, 0.05, 0.001, -0.0005, 0.0]))
    obs = observe(rig, POSE, noise_px=0.2, rng=np.random.default_rng(2))
    points = triangulate_candidates(rig, obs.detections)
    dots = point_dot_ids(points, obs.truth_ids)
    real = dots >= 0
    assert len(set(dots[real])) == np.sum(obs.visible.sum(axis=0) >= 2)
    assert 1000 * np.linalg.norm(points.positions_m[real] - POSE.positions_m[dots[real]], axis=1).max() < 1.0


def test_empty_frames_are_diagnosed() -> None:
    n = len(RIG)
    none = FrameDetections(tuple(Dots2D.empty() for _ in range(n)), (None,) * n)
    result = triangulate_candidates(RIG, none)
    assert len(result) == 0 and result.blob_ids.shape == (0, n)
    assert "fewer than two cameras" in str(result.diagnostics["reason"])
    obs = _observe()
    one = FrameDetections((obs.detections.dots[2], *tuple(Dots2D.empty() for _ in range(n - 1))), (None,) * n)
    result = triangulate_candidates(RIG, one)
    assert len(result) == 0 and "fewer than two cameras" in str(result.diagnostics["reason"])


def test_flooded_frame_is_empty_and_bounded() -> None:
    obs = _observe(n_spurious=3000, spurious_near_tape=False)
    start = time.perf_counter()
    result = triangulate_candidates(RIG, obs.detections)
    assert time.perf_counter() - start < 5.0
    assert len(result) == 0
    assert "left out" in str(result.diagnostics["reason"])
    assert len(result.diagnostics["excluded_cameras"]) >= 4  # type: ignore[arg-type]


def test_many_spurious_blobs_bounded() -> None:
    obs = _observe(n_spurious=600, spurious_near_tape=False)
    start = time.perf_counter()
    result = triangulate_candidates(RIG, obs.detections)
    assert time.perf_counter() - start < 10.0
    assert int(result.diagnostics["n_blobs"]) > 3000  # type: ignore[call-overload]


def test_camera_count_mismatch_and_nan_blobs() -> None:
    obs = _observe()
    with pytest.raises(InputError, match="cameras"):
        triangulate_candidates(RIG, FrameDetections(obs.detections.dots[:3], (None,) * 3))
    dots = list(obs.detections.dots)
    bad = dots[1]
    centres = np.vstack([bad.centres_px, [[np.nan, np.nan]]])
    dots[1] = Dots2D(centres, np.append(bad.diameter_px, 10), np.append(bad.score, 1))
    result = triangulate_candidates(RIG, FrameDetections(tuple(dots), (None,) * len(RIG)))
    assert np.all(result.blob_ids[:, 1] < len(bad))


def test_masks_limit_the_views_a_point_must_explain() -> None:
    obs = _observe(noise_px=0.2)
    masks = tuple(np.zeros(cam.size_px[::-1], dtype=bool) for cam in RIG)  # nothing expected anywhere
    with_masks = FrameDetections(obs.detections.dots, masks)
    a = triangulate_candidates(RIG, obs.detections)
    b = triangulate_candidates(RIG, with_masks)
    assert b.diagnostics["n_unseen"] == 0
    assert len(b) >= len(a)


def test_parameter_validation() -> None:
    with pytest.raises(ValueError):
        CandidateParams(th1_px=0)
    with pytest.raises(ValueError):
        CandidateParams(max_blobs_per_camera=0)


def test_dominated_and_mutual_best() -> None:
    blob_ids = np.array([
        [0, 0, 0, -1],   # 3 views
        [0, 1, -1, -1],  # shares cam 0 blob 0 with the 3-view point; cam 1 blob 1 is its own
        [0, 0, -1, -1],  # every blob also in point 0, which has more views: dominated
        [-1, 0, 0, -1],  # idem
    ])
    err = np.array([0.5, 0.1, 0.1, 0.1])
    np.testing.assert_array_equal(dominated(blob_ids, err), [False, False, True, True])
    same_views = np.array([[0, 0, -1], [0, 0, -1]])
    np.testing.assert_array_equal(dominated(same_views, np.array([0.3, 0.2])), [True, False])
    pairs = np.array([[0, 1], [1, 2], [2, 3], [0, 3]])
    chosen = _mutual_best(pairs, np.array([0.5, 0.1, 0.7, 0.2]), 4)
    np.testing.assert_array_equal(chosen, [False, True, False, True])


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_blob_order_does_not_change_the_dots_found(seed: int) -> None:
    """Shuffling each camera's blobs finds the same dots, as accurately. (Merging breaks exact
    ties between pairs with the same union by their order, so the partition of a contaminated
    group, and the ghosts, may differ.)"""
    obs = _observe(noise_px=0.3, miss_rate=0.1, n_spurious=3)
    rng = np.random.default_rng(seed)
    shuffled, truth = [], []
    for dots, ids in zip(obs.detections.dots, obs.truth_ids, strict=True):
        order = rng.permutation(len(dots))
        shuffled.append(Dots2D(dots.centres_px[order], dots.diameter_px[order], dots.score[order]))
        truth.append(ids[order])
    a = triangulate_candidates(RIG, obs.detections)
    b = triangulate_candidates(RIG, FrameDetections(tuple(shuffled), (None,) * len(RIG)))
    assert abs(len(a) - len(b)) <= 2
    found = []
    for points, truth_of in ((a, list(obs.truth_ids)), (b, truth)):
        label = point_dot_ids(points, truth_of)
        real = label >= 0
        found.append(set(label[real].tolist()))
        assert 1000 * np.linalg.norm(points.positions_m[real] - POSE.positions_m[label[real]], axis=1).max() < 2.0
    assert found[0] == found[1]


def test_averaging_merge_keeps_every_real_dot_at_the_mean_of_its_pairs() -> None:
    """``merge="average"`` (the paper's ``(p1 + p2)/2``): every dot seen twice still becomes one
    accurate point, under the same ``th1`` test, and positions differ from re-triangulation."""
    obs = _observe(noise_px=0.3)
    average = triangulate_candidates(RIG, obs.detections, CandidateParams(merge="average"))
    retri = triangulate_candidates(RIG, obs.detections)
    dots_a, dots_r = point_dot_ids(average, obs.truth_ids), point_dot_ids(retri, obs.truth_ids)
    assert sorted(dots_a[dots_a >= 0].tolist()) == sorted(dots_r[dots_r >= 0].tolist())
    real = dots_a >= 0
    err_mm = 1000 * np.linalg.norm(average.positions_m[real] - POSE.positions_m[dots_a[real]], axis=1)
    assert err_mm.max() < 1.5
    assert np.all(average.reproj_px < CandidateParams().th1_px)
    common = sorted(set(dots_a[real].tolist()) & set(dots_r[dots_r >= 0].tolist()))
    pa = {d: average.positions_m[np.flatnonzero(dots_a == d)[0]] for d in common}
    pr = {d: retri.positions_m[np.flatnonzero(dots_r == d)[0]] for d in common}
    assert max(np.linalg.norm(pa[d] - pr[d]) for d in common) > 1e-6  # a different estimator
    with pytest.raises(ValueError, match="merge"):
        CandidateParams(merge="median")  # type: ignore[arg-type]
