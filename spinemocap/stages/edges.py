"""Edge cloud and edge selection by a binary linear program (docs/edge_selection.md).

The exact program is in :mod:`spinemocap.stages.edge_program` and ``docs/edge_selection.md``. Two
ways to settle the edge count are offered:

* ``edge_count="maximise"`` (default): one solve that rewards every selected edge, with the edge
  count bounded by ``n_e`` from above;
* ``edge_count="decreasing"``: the paper's loop — the count row is an equality ``Σ x = n`` for
  ``n = n_e, n_e − 1, …`` and the first feasible ``n`` wins.

Both give the same selection when the edge reward dominates the other objective terms
(``objective="lexicographic"``); the default objective (``"support"``) trades edges against the
support and cost of the points they use, which keeps ghost points out (docs/edge_selection.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from spinemocap.layout import TapeLayout
from spinemocap.optim.lp import BinaryProgram, LpResult, LpStatus
from spinemocap.plugin.protocols import LpSolver
from spinemocap.stages.edge_program import EdgeProgram, build_edge_program
from spinemocap.types import CandidatePoints, EdgeSelection

IntArray = NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class EdgeParams:
    """Parameters of the edge cloud and the edge-selection program.

    Attributes
    ----------
    band_mm : (float, float) or None
        Edge-cloud length band ``[th3, th4]`` in mm; None (default) uses the layout's
        ``edge_band_mm`` (its base band widened by its ``stretch``).
    exclusion_mm : float or None
        Two selected points must be at least this far apart (no two dots of the tape are closer);
        None (default) uses the lower end of the length band.
    n_e : int or None
        Upper bound on the number of selected edges; None (default) uses ``n_e_formula``.
    n_e_formula : "layout" or "paper"
        Where ``n_e`` comes from when not given: ``"layout"`` (default) the number of edges of the
        layout's LP graph (``layout.n_e``); ``"paper"`` the paper's formula
        ``⌊n_row/2⌋·2 + ⌈n_row/2⌉ + (n_row−1)·6`` (``layout.paper_n_e()``, written for its own tape:
        61 for 9 rows of ``kinesio-5cm``, whose LP graph has 65 edges).
    neighbour_bounds : (int, int) or None
        Selected neighbours required of each selected edge, ``(lo, hi)``; None (default) uses
        ``layout.lp_neighbour_bounds`` with the lower bound lowered by ``lower_bound_relax``.
    lower_bound_relax : int
        How far the layout's lower neighbour bound is relaxed (default 2; the layout's own bound
        leaves no slack at the tape ends).
    degree_bound : int or None
        Most selected edges at one point; None (default) uses the largest degree of the layout's
        LP graph (no part of a real tape exceeds it).
    edge_count : "maximise" or "decreasing"
        Single solve (default) or the paper's decreasing-``n_e`` loop of equality solves.
    objective : "support" or "lexicographic"
        ``"support"`` (default): edges, point support and point costs are traded against each
        other with the weights below. ``"lexicographic"``: the edge count first, the rest only as
        tie-breakers (their weights are scaled so that together they are worth less than one
        edge); under it ``edge_count="maximise"`` and ``"decreasing"`` agree exactly, and with
        ``support_weight = point_cost = 0`` it is the paper's program.
    edge_reward : float
        Reward per selected edge (default 1.0).
    cost_weight : float
        Weight of the paper's cost ``c_e = 1/|Ω_e|`` (default 0.01: a tie-breaker).
    support_weight : float
        Reward per selected point per unit of support ``views ** support_exponent`` (default 0.5).
    support_exponent : float
        Support of a point is ``views ** support_exponent`` (default 2: views²).
    point_cost : float
        Cost of every selected point (default 5). With the defaults a point seen by two cameras
        is worth 0.5·4 − 5 = −3, so it is selected only with at least four edges (each worth
        ``edge_reward``); three views: −0.5, one edge; four views: +3.
    full_support_views : int
        Views that make full support (default 4). A frame in which fewer cameras support any
        candidate (a 2- or 3-camera rig, or most cameras occluded) cannot offer more: its views are
        counted relative to that number, ``v · full_support_views / min(C_seen, full_support_views)``,
        so a point seen by every camera that sees anything is worth as much as a 4-view point of
        a larger rig (without it a 2-camera rig's empty selection is optimal).
    time_limit_s : float
        Time limit per solve (default 0.5 s); a timeout is reported as ``time_limit``.
    mip_gap : float
        Relative MIP gap (default 1e-3).
    max_edges : int
        A frame with more candidate edges than this is not solved (empty result, with the
        reason): bounds time on a flooded frame. Default 20000.
    relaxation_first : bool
        Solve the linear relaxation first and keep it when it is integral — then it is an optimal
        solution of the binary program (default True; on clean frames it usually is, and an LP is
        several times cheaper than the MIP). Otherwise the MIP is solved as usual.
    """

    band_mm: tuple[float, float] | None = None
    exclusion_mm: float | None = None
    n_e: int | None = None
    n_e_formula: Literal["layout", "paper"] = "layout"
    neighbour_bounds: tuple[int, int] | None = None
    lower_bound_relax: int = 2
    degree_bound: int | None = None
    edge_count: Literal["maximise", "decreasing"] = "maximise"
    objective: Literal["support", "lexicographic"] = "support"
    edge_reward: float = 1.0
    cost_weight: float = 0.01
    support_weight: float = 0.5
    support_exponent: float = 2.0
    point_cost: float = 5.0
    full_support_views: int = 4
    time_limit_s: float = 0.5
    mip_gap: float = 1e-3
    max_edges: int = 20_000
    relaxation_first: bool = True

    def __post_init__(self) -> None:
        if self.edge_count not in ("maximise", "decreasing"):
            raise ValueError(f"EdgeParams.edge_count must be 'maximise' or 'decreasing', got {self.edge_count!r}")
        if self.objective not in ("support", "lexicographic"):
            raise ValueError(f"EdgeParams.objective must be 'support' or 'lexicographic', got {self.objective!r}")
        if self.n_e_formula not in ("layout", "paper"):
            raise ValueError(f"EdgeParams.n_e_formula must be 'layout' or 'paper', got {self.n_e_formula!r}")
        if self.lower_bound_relax < 0:
            raise ValueError("EdgeParams.lower_bound_relax must be ≥ 0")
        if not self.time_limit_s > 0:
            raise ValueError("EdgeParams.time_limit_s must be positive")
        if not self.mip_gap >= 0:
            raise ValueError("EdgeParams.mip_gap must be ≥ 0")
        if self.band_mm is not None and not (0 <= self.band_mm[0] < self.band_mm[1]):
            raise ValueError(f"EdgeParams.band_mm must be (lo, hi) with 0 ≤ lo < hi, got {self.band_mm}")
        if self.neighbour_bounds is not None and not (0 <= self.neighbour_bounds[0] <= self.neighbour_bounds[1]):
            raise ValueError(f"EdgeParams.neighbour_bounds must be (lo, hi) with 0 ≤ lo ≤ hi, "
                             f"got {self.neighbour_bounds}")
        for name in ("edge_reward", "cost_weight", "support_weight", "point_cost"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"EdgeParams.{name} must be ≥ 0")
        if self.full_support_views < 1:
            raise ValueError("EdgeParams.full_support_views must be ≥ 1")

    def resolved(self, layout: TapeLayout) -> tuple[tuple[float, float], int, tuple[int, int], int]:
        """``(band_mm, n_e, neighbour_bounds, degree_bound)`` for ``layout``."""
        band = self.band_mm if self.band_mm is not None else layout.edge_band_mm
        if self.n_e is not None:
            n_e = self.n_e
        else:
            n_e = layout.paper_n_e() if self.n_e_formula == "paper" else layout.n_e
        if self.neighbour_bounds is not None:
            bounds = self.neighbour_bounds
        else:
            lo, hi = layout.lp_neighbour_bounds
            bounds = (max(lo - self.lower_bound_relax, 0), hi)
        if self.degree_bound is not None:
            degree = self.degree_bound
        else:
            degree = int(np.bincount(layout.lp_edges.ravel(), minlength=layout.n_dots).max())
        return (float(band[0]), float(band[1])), int(n_e), (int(bounds[0]), int(bounds[1])), int(degree)


def edge_cloud(points: CandidatePoints, band_mm: tuple[float, float], *,
               exclusion_mm: float = 0.0) -> tuple[IntArray, IntArray]:
    """The candidate edges and the point pairs that exclude each other.

    Returns
    -------
    edges : (E, 2) ndarray
        Point pairs ``i < j`` whose distance lies in ``band_mm`` and that share no blob (pairs
        sharing a blob of one camera can never both be selected, so they are left out).
    close : (K, 2) ndarray
        Point pairs closer than ``exclusion_mm`` (too close to be two dots).
    """
    empty = np.zeros((0, 2), dtype=np.int64)
    if len(points) < 2:
        return empty, empty
    lo_m, hi_m = band_mm[0] / 1000.0, band_mm[1] / 1000.0
    pairs = cKDTree(points.positions_m).query_pairs(max(hi_m, exclusion_mm / 1000.0),
                                                    output_type="ndarray").astype(np.int64)
    if len(pairs) == 0:
        return empty, empty
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    length = np.linalg.norm(points.positions_m[pairs[:, 0]] - points.positions_m[pairs[:, 1]], axis=1)
    bi, bj = points.blob_ids[pairs[:, 0]], points.blob_ids[pairs[:, 1]]
    shares_blob = np.any((bi >= 0) & (bi == bj), axis=1)
    edges = pairs[(length >= lo_m) & (length <= hi_m) & ~shares_blob]
    close = pairs[(length < exclusion_mm / 1000.0) & ~shares_blob]
    return edges, close


def select_edges(points: CandidatePoints, layout: TapeLayout, solver: LpSolver,
                 params: EdgeParams = EdgeParams(), *, fallback: LpSolver | None = None) -> EdgeSelection:
    """Choose the candidate edges that look like the tape.

    Parameters
    ----------
    points : CandidatePoints
        From :func:`~spinemocap.stages.candidates.triangulate_candidates`.
    layout : TapeLayout
        Gives the length band, ``n_e`` and the neighbour bounds (unless ``params`` overrides them).
    solver : LpSolver
        A backend, e.g. ``Registry.load().solvers.get("highs").factory()``.
    params : EdgeParams
    fallback : LpSolver, optional
        Used when ``solver`` answers ``size_limit`` or ``error`` (e.g. a size-limited Gurobi
        licence); the diagnostics say so.

    Returns
    -------
    EdgeSelection
        Candidate edges ``(E, 2)``, the ``selected (E,)`` mask and ``diagnostics``: the counts of
        the candidate stage (``n_blobs``, ``n_candidates``, ``n_merged_points``, …) plus
        ``n_points``, ``n_candidate_edges``, ``n_selected_edges``, ``n_selected_points``,
        ``lp_status``, ``lp_message``, ``n_e`` (the bound), ``n_e_used`` (the edge count the
        program settled on: in the decreasing loop the first feasible ``n``), ``lp_solves``,
        ``lp_vars``, ``lp_rows``, ``lp_objective``, ``lp_gap``, ``neighbour_bounds``, ``degree_bound``,
        ``solve_time_s`` (all solver calls), ``time_s`` (this stage) and ``reason`` (why nothing
        was solved, else ``""``).
    """
    start = time.perf_counter()
    band, n_e, bounds, degree = params.resolved(layout)
    diag: dict[str, object] = dict(points.diagnostics)
    diag.update({
        "n_points": len(points), "n_candidate_edges": 0, "n_selected_edges": 0, "n_selected_points": 0,
        "lp_status": "not_run", "lp_message": "", "n_e": n_e, "n_e_used": 0, "lp_solves": 0,
        "lp_vars": 0, "lp_rows": 0, "lp_objective": float("nan"), "lp_gap": float("nan"),
        "neighbour_bounds": list(bounds), "degree_bound": degree, "solve_time_s": 0.0, "reason": str(points.diagnostics.get("reason", "")),
        "lp_fallback": False,
    })

    def finish(edges: IntArray, selected: NDArray[np.bool_], reason: str | None = None,
               status: LpStatus | None = None) -> EdgeSelection:
        if reason is not None:
            diag["reason"] = reason
        diag["n_selected_edges"] = int(selected.sum())
        diag["n_selected_points"] = len(np.unique(edges[selected].ravel()))
        diag["time_s"] = time.perf_counter() - start
        return EdgeSelection(points, edges, selected, diag, lp_status=status)

    exclusion = params.exclusion_mm if params.exclusion_mm is not None else band[0]
    edges, close = edge_cloud(points, band, exclusion_mm=exclusion)
    diag["n_candidate_edges"] = len(edges)
    diag["n_close_pairs"] = len(close)
    none = np.zeros(len(edges), dtype=bool)
    if len(edges) == 0:
        return finish(edges, none, str(diag["reason"]) or "no candidate edge in the layout's length band")
    if len(edges) > params.max_edges:
        return finish(edges, none, f"{len(edges)} candidate edges: more than max_edges ({params.max_edges})")

    built = _build(points, edges, close, n_e, bounds, degree, params)
    diag["lp_vars"] = built.program.n_vars
    diag["lp_rows"] = built.program.n_rows
    result, n_used, solves = _solve(built, n_e, solver, params)
    diag["lp_solves"] = solves.count
    if fallback is not None and result.status in (LpStatus.SIZE_LIMIT, LpStatus.ERROR):
        diag["lp_fallback"] = True
        diag["lp_primary_status"] = result.status.value
        diag["lp_primary_message"] = result.message
        result, n_used, more = _solve(built, n_e, fallback, params, solves.time_s)
        solves = _Solves(solves.count + more.count, more.time_s)
        diag["lp_solves"] = solves.count
    diag["solve_time_s"] = solves.time_s
    diag["lp_status"] = result.status.value
    diag["lp_message"] = result.message
    diag["lp_objective"] = result.objective
    diag["lp_gap"] = result.mip_gap
    if result.x is None:
        return finish(edges, none, f"no solution: LP status {result.status.value}", result.status)
    selected = result.x[: len(edges)] > 0.5
    diag["n_e_used"] = int(n_used if params.edge_count == "decreasing" else selected.sum())
    return finish(edges, selected, status=result.status)


def support_views(points: CandidatePoints, full_support_views: int) -> NDArray[np.float64]:
    """Views per point counted against what the frame offers (see ``EdgeParams.full_support_views``), (P,)."""
    n_views = points.n_views.astype(float)
    cameras_seen = int(np.count_nonzero(np.any(points.blob_ids >= 0, axis=0)))
    reference = min(cameras_seen, full_support_views)
    if 0 < reference < full_support_views:
        return n_views * (full_support_views / reference)
    return n_views


def _build(points: CandidatePoints, edges: IntArray, close: IntArray, n_e: int, bounds: tuple[int, int],
           degree: int, params: EdgeParams) -> EdgeProgram:
    edge_reward, cost_weight, support_weight = params.edge_reward, params.cost_weight, params.support_weight
    point_cost = params.point_cost
    n_views = support_views(points, params.full_support_views)
    if params.objective == "lexicographic":
        # Scale the tie-breakers so that all of them together are worth less than one edge.
        max_support = float(np.sum(n_views.astype(float) ** params.support_exponent))
        total = cost_weight * len(edges) + support_weight * max_support + point_cost * len(points)
        if total > 0:
            scale = 0.5 * params.edge_reward / total
            cost_weight, support_weight, point_cost = cost_weight * scale, support_weight * scale, point_cost * scale
    return build_edge_program(edges, points.blob_ids, n_views, close, neighbour_bounds=bounds,
                              degree_bound=degree, n_e=n_e,
                              edge_reward=edge_reward, cost_weight=cost_weight,
                              support_weight=support_weight, support_exponent=params.support_exponent,
                              point_cost=point_cost)


@dataclass(frozen=True, slots=True)
class _Solves:
    count: int
    time_s: float


def _integral_relaxation(program: BinaryProgram, solver: LpSolver, time_limit_s: float) -> LpResult | None:
    """The relaxation's optimum if it is integral (then it is optimal for ``program``), else None."""
    relaxed = BinaryProgram(program.cost, program.matrix, program.row_lower, program.row_upper,
                            program.col_lower, program.col_upper, np.zeros(program.n_vars, dtype=bool))
    result = solver.solve(relaxed, time_limit_s=time_limit_s, mip_gap=0.0)
    if result.status != LpStatus.OPTIMAL or result.x is None:
        return None
    x = result.x.copy()
    ints = program.integrality
    if np.any(np.abs(x[ints] - np.round(x[ints])) > 1e-6):
        return None
    x[ints] = np.round(x[ints])
    ax = program.matrix @ x
    if np.any(ax < program.row_lower - 1e-6) or np.any(ax > program.row_upper + 1e-6):
        return None
    return LpResult(LpStatus.OPTIMAL, x, float(program.cost @ x), result.solve_time_s, mip_gap=0.0,
                    message="linear relaxation is integral: " + result.message)


def _solve_one(program: BinaryProgram, solver: LpSolver, params: EdgeParams) -> tuple[LpResult, float]:
    """Solve ``program`` (relaxation first if asked); returns the result and the solver time."""
    spent = 0.0
    if params.relaxation_first:
        start = time.perf_counter()
        found = _integral_relaxation(program, solver, params.time_limit_s)
        spent = time.perf_counter() - start
        if found is not None:
            return found, spent
    result = solver.solve(program, time_limit_s=params.time_limit_s, mip_gap=params.mip_gap)
    return result, spent + result.solve_time_s


def _solve(built: EdgeProgram, n_e: int, solver: LpSolver, params: EdgeParams,
           time_s: float = 0.0) -> tuple[LpResult, int, _Solves]:
    """One solve (count ≤ n_e) or the decreasing loop (count = n for n = min(n_e, E) … 1)."""
    if params.edge_count == "maximise":
        result, spent = _solve_one(built.program, solver, params)
        return result, n_e, _Solves(1, time_s + spent)
    count = 0
    result = LpResult(LpStatus.INFEASIBLE, None, float("nan"), 0.0, message="no edge count is feasible")
    for n in range(min(n_e, built.n_edges), 0, -1):
        # With the count fixed the per-edge reward is a constant: drop it so that the loop's
        # objective is exactly the single solve's tie-breaking part.
        program = built.with_count(n, n, edge_reward=0.0)
        result, spent = _solve_one(program, solver, params)
        count += 1
        time_s += spent
        if result.status in (LpStatus.SIZE_LIMIT, LpStatus.ERROR):
            return result, n, _Solves(count, time_s)
        if result.x is not None:
            return result, n, _Solves(count, time_s)
    return result, 0, _Solves(count, time_s)
