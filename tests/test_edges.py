"""Edge cloud and edge selection (docs/edge_selection.md) against simulated ground truth."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from spinemocap.evaluation.edges import point_dot_ids, score_edges
from spinemocap.layout import TapeLayout, kinesio_layout
from spinemocap.optim.lp import BinaryProgram, LpResult, LpStatus
from spinemocap.plugin.protocols import LpSolver
from spinemocap.plugin.registry import Registry
from spinemocap.stages.candidates import triangulate_candidates
from spinemocap.stages.edges import EdgeParams, edge_cloud, select_edges
from spinemocap.synth.observe import arc_rig, observe, tape_on_back
from spinemocap.types import CandidatePoints, Dots2D, EdgeSelection, FrameDetections

RIG = arc_rig()
LAYOUT = kinesio_layout(9)
HIGHS: LpSolver = Registry.load(load_entry_points=False).solvers.get("highs").factory()


def _frame(layout: TapeLayout = LAYOUT, seed: int = 0, *, occluded_dots: list[int] | None = None,
           **kw: Any) -> tuple[CandidatePoints, np.ndarray]:
    rng = np.random.default_rng(seed)
    pose = tape_on_back(layout, twist_deg=rng.uniform(-15, 15), bend_radius_m=rng.uniform(0.5, 0.9),
                        lateral_deg=rng.uniform(-8, 8))
    occluded = np.zeros((len(RIG), layout.n_dots), dtype=bool)
    if occluded_dots:
        occluded[:, occluded_dots] = True
    kw.setdefault("noise_px", 0.3)
    obs = observe(RIG, pose, rng=rng, occluded=occluded, **kw)
    points = triangulate_candidates(RIG, obs.detections)
    return points, point_dot_ids(points, obs.truth_ids)


def _check_feasible(sel: EdgeSelection, params: EdgeParams, layout: TapeLayout = LAYOUT) -> None:
    """The selection obeys every constraint of the program."""
    band, n_e, (lo, hi), degree = params.resolved(layout)
    chosen = sel.selected_edges
    assert len(chosen) <= n_e
    deg = np.bincount(chosen.ravel(), minlength=len(sel.points))
    assert deg.max(initial=0) <= degree
    neighbours = deg[chosen[:, 0]] + deg[chosen[:, 1]] - 2
    assert np.all(neighbours >= lo) and np.all(neighbours <= hi)
    used = sel.selected_points
    ids = sel.points.blob_ids[used]
    for c in range(ids.shape[1]):  # no blob in two selected points
        blobs = ids[ids[:, c] >= 0, c]
        assert len(blobs) == len(np.unique(blobs))
    pos = sel.points.positions_m[used]
    if len(pos) > 1:
        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(len(pos))
        assert d.min() >= band[0] / 1000 - 1e-9
    lengths_mm = 1000 * np.linalg.norm(sel.points.positions_m[chosen[:, 0]] - sel.points.positions_m[chosen[:, 1]],
                                       axis=1)
    assert np.all((lengths_mm >= band[0] - 1e-6) & (lengths_mm <= band[1] + 1e-6))


def test_full_tape_selects_exactly_the_layout_graph() -> None:
    points, dots = _frame(noise_px=0.2)
    sel = select_edges(points, LAYOUT, HIGHS)
    score = score_edges(sel, dots, LAYOUT)
    assert score.precision == 1.0 and score.recall == 1.0
    assert score.n_selected == LAYOUT.n_e == 65
    _check_feasible(sel, EdgeParams())
    d = sel.diagnostics
    assert d["lp_status"] == "optimal" and d["n_e"] == 65 and d["n_e_used"] == 65
    assert d["n_selected_edges"] == int(sel.selected.sum()) and d["n_selected_points"] == 22
    for key in ("n_blobs", "n_candidates", "n_merged_points", "n_candidate_edges", "solve_time_s",
                "lp_vars", "lp_rows", "time_s"):
        assert key in d


def test_misses_and_spurious_blobs() -> None:
    params = EdgeParams()
    precision, recall = [], []
    for seed in range(6):
        points, dots = _frame(seed=seed, miss_rate=0.05, n_spurious=5)
        sel = select_edges(points, LAYOUT, HIGHS, params)
        _check_feasible(sel, params)
        score = score_edges(sel, dots, LAYOUT)
        precision.append(score.precision)
        recall.append(score.recall)
    # a ghost may stand in for a dot that too few cameras saw: one such frame in six here
    assert np.mean(precision) >= 0.97 and min(precision) >= 0.85, precision
    assert np.mean(recall) >= 0.97 and min(recall) >= 0.9, recall


def test_62_dot_tape() -> None:
    layout = kinesio_layout(25)
    points, dots = _frame(layout, seed=3, miss_rate=0.05)
    sel = select_edges(points, layout, HIGHS)
    score = score_edges(sel, dots, layout)
    assert score.precision >= 0.99 and score.recall >= 0.95, score
    _check_feasible(sel, EdgeParams(), layout)


@pytest.mark.parametrize("seed", range(3))
def test_single_solve_and_decreasing_loop_agree(seed: int) -> None:
    points, _ = _frame(seed=10 + seed, miss_rate=0.1, n_spurious=3)
    single = EdgeParams(objective="lexicographic", mip_gap=0.0, time_limit_s=20)
    loop = EdgeParams(objective="lexicographic", edge_count="decreasing", mip_gap=0.0, time_limit_s=20)
    a = select_edges(points, LAYOUT, HIGHS, single)
    b = select_edges(points, LAYOUT, HIGHS, loop)
    assert a.diagnostics["lp_status"] == b.diagnostics["lp_status"] == "optimal"
    assert a.diagnostics["n_e_used"] == b.diagnostics["n_e_used"] == int(a.selected.sum())
    assert int(b.diagnostics["lp_solves"]) >= 1  # type: ignore[call-overload]
    # the loop's objective is the single solve's minus the constant n · edge_reward
    n = int(a.selected.sum())
    assert float(b.diagnostics["lp_objective"]) - n * single.edge_reward == pytest.approx(  # type: ignore[arg-type]
        float(a.diagnostics["lp_objective"]), abs=1e-5)  # type: ignore[arg-type]
    np.testing.assert_array_equal(a.selected, b.selected)


def test_relaxed_lower_bound_keeps_the_tape_end_when_a_dot_is_missing() -> None:
    """The paper's range 6..12 is the layout's own min/max: no slack at the ends (study claim)."""
    assert LAYOUT.lp_neighbour_bounds == (6, 12)
    end_dot = LAYOUT.index("R02C")
    points, dots = _frame(seed=2, occluded_dots=[end_dot], noise_px=0.2)
    paper = select_edges(points, LAYOUT, HIGHS, EdgeParams(lower_bound_relax=0))
    relaxed = select_edges(points, LAYOUT, HIGHS)
    s_paper, s_relaxed = score_edges(paper, dots, LAYOUT), score_edges(relaxed, dots, LAYOUT)
    assert s_relaxed.recall == 1.0 and s_relaxed.precision == 1.0
    assert s_paper.recall < 0.95  # edges around R01 fall below 6 neighbours and are dropped


def test_fragments_beyond_a_fully_missing_row_are_kept() -> None:
    row5 = [i for i, r in enumerate(LAYOUT.rows) if r == 5]
    points, dots = _frame(seed=4, occluded_dots=row5, noise_px=0.2)
    sel = select_edges(points, LAYOUT, HIGHS)
    score = score_edges(sel, dots, LAYOUT)
    assert score.precision == 1.0 and score.recall == 1.0
    rows_used = set(LAYOUT.rows[dots[sel.selected_points]].tolist())
    assert rows_used == {1, 2, 3, 4, 6, 7, 8, 9}


def test_edge_cloud_band_and_exclusions() -> None:
    points, _ = _frame(noise_px=0.2, n_spurious=5)
    band = LAYOUT.edge_band_mm
    edges, close = edge_cloud(points, band, exclusion_mm=band[0])
    p = points.positions_m
    length = 1000 * np.linalg.norm(p[edges[:, 0]] - p[edges[:, 1]], axis=1)
    assert np.all((length >= band[0]) & (length <= band[1]))
    assert np.all(edges[:, 0] < edges[:, 1])
    assert np.all(1000 * np.linalg.norm(p[close[:, 0]] - p[close[:, 1]], axis=1) < band[0])
    shared = np.any((points.blob_ids[edges[:, 0]] >= 0) & (points.blob_ids[edges[:, 0]] == points.blob_ids[edges[:, 1]]),
                    axis=1)
    assert not shared.any()
    # brute force: every pair in the band that shares no blob is an edge
    i, j = np.triu_indices(len(points), 1)
    d = 1000 * np.linalg.norm(p[i] - p[j], axis=1)
    share = np.any((points.blob_ids[i] >= 0) & (points.blob_ids[i] == points.blob_ids[j]), axis=1)
    want = {(a, b) for a, b, dd, s in zip(i, j, d, share, strict=True) if band[0] <= dd <= band[1] and not s}
    assert want == set(map(tuple, edges.tolist()))


def test_empty_and_flooded_frames_are_diagnosed_in_bounded_time() -> None:
    n = len(RIG)
    empty = triangulate_candidates(RIG, FrameDetections(tuple(Dots2D.empty() for _ in range(n)), (None,) * n))
    sel = select_edges(empty, LAYOUT, HIGHS)
    assert len(sel.edges) == 0 and sel.diagnostics["lp_status"] == "not_run"
    assert "fewer than two cameras" in str(sel.diagnostics["reason"])
    rng = np.random.default_rng(1)
    pose = tape_on_back(LAYOUT)
    obs = observe(RIG, pose, n_spurious=2500, spurious_near_tape=False, rng=rng)
    start = time.perf_counter()
    sel = select_edges(triangulate_candidates(RIG, obs.detections), LAYOUT, HIGHS)
    assert time.perf_counter() - start < 10
    assert not sel.selected.any() and sel.diagnostics["reason"]
    obs = observe(RIG, pose, n_spurious=300, spurious_near_tape=True, rng=rng)
    start = time.perf_counter()
    sel = select_edges(triangulate_candidates(RIG, obs.detections), LAYOUT, HIGHS, EdgeParams(time_limit_s=1.0))
    assert time.perf_counter() - start < 30
    assert sel.diagnostics["lp_status"] in ("optimal", "time_limit", "not_run")


class _Answer:
    """A stand-in solver that answers every program with one fixed status."""

    def __init__(self, status: LpStatus, inner: LpSolver | None = None) -> None:
        self.status, self.inner, self.calls = status, inner, 0

    def solve(self, problem: BinaryProgram, *, time_limit_s: float, mip_gap: float) -> LpResult:
        self.calls += 1
        if self.inner is not None:
            found = self.inner.solve(problem, time_limit_s=time_limit_s, mip_gap=mip_gap)
            return LpResult(self.status, found.x, found.objective, found.solve_time_s, message="stopped")
        return LpResult(self.status, None, float("nan"), 0.0, message="licence size limit")


def test_size_limit_falls_back_and_says_so() -> None:
    points, dots = _frame(noise_px=0.2)
    refused = select_edges(points, LAYOUT, _Answer(LpStatus.SIZE_LIMIT))
    assert refused.diagnostics["lp_status"] == "size_limit" and not refused.selected.any()
    fell_back = select_edges(points, LAYOUT, _Answer(LpStatus.SIZE_LIMIT), fallback=HIGHS)
    assert fell_back.diagnostics["lp_fallback"] is True
    assert fell_back.diagnostics["lp_primary_status"] == "size_limit"
    assert fell_back.diagnostics["lp_status"] == "optimal"
    assert score_edges(fell_back, dots, LAYOUT).recall == 1.0


def test_timeout_is_reported_not_accepted_as_optimal() -> None:
    points, _ = _frame(noise_px=0.2)
    sel = select_edges(points, LAYOUT, _Answer(LpStatus.TIME_LIMIT, HIGHS))
    assert sel.diagnostics["lp_status"] == "time_limit"
    assert sel.selected.any()  # the incumbent is used, flagged


def test_n_e_override_and_parameter_validation() -> None:
    points, _ = _frame(noise_px=0.2)
    sel = select_edges(points, LAYOUT, HIGHS, EdgeParams(n_e=40))
    assert int(sel.selected.sum()) <= 40
    with pytest.raises(ValueError):
        EdgeParams(edge_count="sometimes")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        EdgeParams(neighbour_bounds=(5, 2))
    with pytest.raises(ValueError):
        EdgeParams(time_limit_s=0)
    assert EdgeParams().resolved(LAYOUT) == (LAYOUT.edge_band_mm, 65, (4, 12), 7)


def test_integral_relaxation_shortcut_gives_the_same_selection() -> None:
    for seed in range(3):
        points, _ = _frame(seed=20 + seed, miss_rate=0.05, n_spurious=3)
        a = select_edges(points, LAYOUT, HIGHS, EdgeParams(mip_gap=0.0))
        b = select_edges(points, LAYOUT, HIGHS, EdgeParams(mip_gap=0.0, relaxation_first=False))
        assert float(a.diagnostics["lp_objective"]) == pytest.approx(  # type: ignore[arg-type]
            float(b.diagnostics["lp_objective"]), abs=1e-6)  # type: ignore[arg-type]
    clean, _ = _frame(noise_px=0.2)
    sel = select_edges(clean, LAYOUT, HIGHS)
    assert "relaxation is integral" in str(sel.diagnostics["lp_message"])
