"""Edge selection from the previous frame, without the LP (docs/tracking.md#speed).

In temporal mode the labelled dots of the previous frame, moved by their last motion (constant
velocity over the last two fits), predict where this frame's dots are. When they *explain the
candidate points* — every predicted dot finds exactly one candidate within ``gate`` of the
layout's shortest dot spacing, at least ``min_matched`` of the dots the previous fit estimated
do, and no other well-supported candidate (``min_views`` cameras) lies on the tape between them —
the selection is the candidate edges between matched points whose dots are neighbours in the
layout's LP graph: the edges the LP would choose on such a frame. Otherwise (or every
``recheck_frames``) the LP runs as usual. The fit that follows starts from the previous fit
(warm start) either way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from spinemocap.layout import TapeLayout
from spinemocap.stages.edges import EdgeParams, edge_cloud
from spinemocap.types import CandidatePoints, EdgeSelection


@dataclass(frozen=True, slots=True)
class SkipParams:
    """When the previous frame's dots are trusted to select this frame's edges."""

    gate: float = 0.25
    min_matched: float = 0.9
    min_views: int = 3
    recheck_frames: int = 10

    def __post_init__(self) -> None:
        if not 0 < self.gate < 0.5:
            raise ValueError("SkipParams.gate must be in (0, 0.5) of the dot spacing")
        if not 0 < self.min_matched <= 1:
            raise ValueError("SkipParams.min_matched must be in (0, 1]")
        if self.recheck_frames < 1:
            raise ValueError("SkipParams.recheck_frames must be ≥ 1")


def predict_positions(previous_m: NDArray[np.float64], before_m: NDArray[np.float64] | None) -> NDArray[np.float64]:
    """Constant-velocity prediction ``2 p₁ − p₀`` per dot, ``p₁`` where the velocity is unknown, (D, 3)."""
    previous = np.asarray(previous_m, dtype=float)
    if before_m is None:
        return previous.copy()
    moved = 2.0 * previous - np.asarray(before_m, dtype=float)
    return np.where(np.isfinite(moved), moved, previous)


def select_from_previous(points: CandidatePoints, layout: TapeLayout, predicted_m: NDArray[np.float64],
                         params: EdgeParams, skip: SkipParams = SkipParams()) -> EdgeSelection | None:
    """The edge selection the previous frame's dots give, or None when they do not explain the points.

    ``predicted_m (D, 3)``: where each dot of the layout is expected (NaN: not estimated).
    The diagnostics have the keys :func:`~spinemocap.stages.edges.select_edges` writes, with
    ``lp_status = "skipped"`` and ``lp_solves = 0``.
    """
    start = time.perf_counter()
    predicted = np.asarray(predicted_m, dtype=float)
    known = np.flatnonzero(np.all(np.isfinite(predicted), axis=1))
    if len(known) < 3 or len(points) < 3:
        return None
    spacing_m = float(layout.edge_lengths_mm.min()) / 1000.0
    gate_m = skip.gate * spacing_m
    tree = cKDTree(points.positions_m)
    # the two nearest candidates of each predicted dot: the nearest within the gate, the second outside it
    dist, index = tree.query(predicted[known], k=2)
    hit = dist[:, 0] <= gate_m
    if np.any(hit & (dist[:, 1] <= gate_m)):
        return None  # two candidates near one dot: ambiguous
    if hit.sum() < skip.min_matched * len(known):
        return None
    dots, pts = known[hit], index[hit, 0]
    if len(np.unique(pts)) != len(pts):
        return None  # one point claimed by two dots
    # well-supported candidates on the tape that no dot explains: a dot moved more than predicted
    free = np.ones(len(points), dtype=bool)
    free[pts] = False
    strong = free & (points.n_views >= skip.min_views)
    if strong.any():
        near = cKDTree(predicted[known]).query(points.positions_m[strong], k=1)[0]
        if np.any(near < 0.75 * spacing_m):
            return None
    band, n_e, bounds, degree = params.resolved(layout)
    exclusion = params.exclusion_mm if params.exclusion_mm is not None else band[0]
    edges, close = edge_cloud(points, band, exclusion_mm=exclusion)
    label = np.full(len(points), -1, dtype=np.int64)
    label[pts] = dots
    n_dots = layout.n_dots
    lp = layout.lp_edges
    neighbour = np.zeros((n_dots, n_dots), dtype=bool)
    neighbour[lp[:, 0], lp[:, 1]] = neighbour[lp[:, 1], lp[:, 0]] = True
    a, b = label[edges[:, 0]], label[edges[:, 1]]
    selected = (a >= 0) & (b >= 0) & neighbour[np.maximum(a, 0), np.maximum(b, 0)]
    if not selected.any():
        return None
    diag: dict[str, object] = dict(points.diagnostics)
    chosen = np.unique(edges[selected].ravel())
    diag.update({
        "n_points": len(points), "n_candidate_edges": len(edges), "n_close_pairs": len(close),
        "n_selected_edges": int(selected.sum()), "n_selected_points": len(chosen), "lp_status": "skipped",
        "lp_message": f"previous frame's dots explain the points ({len(dots)} of {len(known)} matched)",
        "n_e": n_e, "n_e_used": int(selected.sum()), "lp_solves": 0, "lp_vars": 0, "lp_rows": 0,
        "lp_objective": float("nan"), "lp_gap": float("nan"), "neighbour_bounds": list(bounds),
        "degree_bound": degree, "solve_time_s": 0.0, "reason": "", "lp_fallback": False,
        "time_s": time.perf_counter() - start,
    })
    return EdgeSelection(points, edges, selected, diag, lp_status=None)
