"""Contract test of every available LP/MIP backend (plugins of kind ``solver``) on the same programs.

Known optima, an infeasible and an unbounded program, an empty program, a time limit that must be
reported as such, and edge-selection programs of simulated frames on which every backend must
reach the same objective (within the MIP gap).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from spinemocap.layout import kinesio_layout
from spinemocap.optim.lp import BinaryProgram, LpResult, LpStatus
from spinemocap.plugin.protocols import LpSolver
from spinemocap.plugin.registry import Registry
from spinemocap.stages.candidates import triangulate_candidates
from spinemocap.stages.edges import EdgeParams, _build, edge_cloud
from spinemocap.synth.observe import arc_rig, observe, tape_on_back

INF = np.inf


def _available() -> list[str]:
    return Registry.load(load_entry_points=False).solvers.names(available_only=True)


BACKENDS = _available()


@pytest.fixture(scope="module", params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> tuple[str, LpSolver]:
    record = Registry.load(load_entry_points=False).solvers.get(request.param)
    solver = record.factory()
    assert isinstance(solver, LpSolver)
    return request.param, solver


def _program(cost: list[float], rows: list[list[float]], lo: list[float], hi: list[float],
             col_lo: list[float], col_hi: list[float], integer: list[bool]) -> BinaryProgram:
    return BinaryProgram(np.array(cost, float), sp.csr_matrix(np.array(rows, float).reshape(len(lo), len(cost))),
                         np.array(lo, float), np.array(hi, float), np.array(col_lo, float),
                         np.array(col_hi, float), np.array(integer, bool))


KNAPSACK = _program([-5, -4, -3], [[2, 3, 1]], [-INF], [5], [0, 0, 0], [1, 1, 1], [True] * 3)
"""max 5a + 4b + 3c, 2a + 3b + c ≤ 5, binary: optimum −9 at (1, 1, 0)."""

MIXED = _program([1, 2, -1], [[1, 1, 0], [-1, 0, 1], [1, 0, 1]], [1, -INF, 2], [2.2, 0, 2],
                 [0, 0, 0], [3, 2.5, 1], [True, False, True])
"""Ranged row, equality row, a general integer and a continuous column: optimum 0 at (1, 0, 1)."""

CONTINUOUS = _program([-1, -1], [[1, 2], [3, 1]], [-INF, -INF], [4, 6], [0, 0], [INF, INF], [False, False])
"""A pure LP: optimum −2.8 at (1.6, 1.2)."""

INFEASIBLE = _program([1, 1], [[1, 1]], [3], [INF], [0, 0], [1, 1], [True, True])
UNBOUNDED = _program([-1, 0], [[1, -1]], [-INF], [0], [0, 0], [INF, INF], [False, True])


def _market_split(seed: int = 3, m: int = 4, n: int = 40) -> BinaryProgram:
    """A Cornuéjols–Dawande market-split instance: tiny, and notoriously slow to close."""
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 100, (m, n)).astype(float)
    rhs = np.floor(a.sum(axis=1) / 2)
    return BinaryProgram(np.zeros(n), sp.csr_matrix(a), rhs, rhs, np.zeros(n), np.ones(n), np.ones(n, bool))


def _check(result: LpResult, status: LpStatus, objective: float | None = None,
           x: list[float] | None = None) -> None:
    assert result.status == status, result.message
    if objective is not None:
        assert result.objective == pytest.approx(objective, abs=1e-6)
    if x is not None:
        assert result.x is not None
        np.testing.assert_allclose(result.x, x, atol=1e-6)
    assert result.solve_time_s >= 0


def test_highs_is_registered_and_available() -> None:
    solvers = Registry.load(load_entry_points=False).solvers
    assert {"highs", "gurobi", "pyomo"} <= set(solvers.names())
    assert "highs" in BACKENDS


def test_known_optima(backend: tuple[str, LpSolver]) -> None:
    _, solver = backend
    _check(solver.solve(KNAPSACK, time_limit_s=10, mip_gap=0), LpStatus.OPTIMAL, -9, [1, 1, 0])
    _check(solver.solve(MIXED, time_limit_s=10, mip_gap=0), LpStatus.OPTIMAL, 0, [1, 0, 1])
    _check(solver.solve(CONTINUOUS, time_limit_s=10, mip_gap=0), LpStatus.OPTIMAL, -2.8, [1.6, 1.2])


def test_infeasible_and_unbounded(backend: tuple[str, LpSolver]) -> None:
    _, solver = backend
    result = solver.solve(INFEASIBLE, time_limit_s=10, mip_gap=0)
    _check(result, LpStatus.INFEASIBLE)
    assert result.x is None and not result.has_solution
    assert solver.solve(UNBOUNDED, time_limit_s=10, mip_gap=0).status == LpStatus.UNBOUNDED


def test_empty_program(backend: tuple[str, LpSolver]) -> None:
    _, solver = backend
    empty = BinaryProgram(np.zeros(0), sp.csr_matrix((0, 0)), np.zeros(0), np.zeros(0), np.zeros(0),
                          np.zeros(0), np.zeros(0, bool))
    _check(solver.solve(empty, time_limit_s=1, mip_gap=0), LpStatus.OPTIMAL, 0.0)


def test_time_limit_is_reported_not_accepted(backend: tuple[str, LpSolver]) -> None:
    name, solver = backend
    result = solver.solve(_market_split(), time_limit_s=0.05, mip_gap=0)
    assert result.status == LpStatus.TIME_LIMIT, f"{name}: {result.status} {result.message}"
    if result.x is not None:  # an incumbent, if any, is feasible
        problem = _market_split()
        np.testing.assert_allclose(problem.matrix @ result.x, problem.row_lower, atol=1e-6)


def test_rejects_bad_limits(backend: tuple[str, LpSolver]) -> None:
    _, solver = backend
    with pytest.raises(ValueError):
        solver.solve(KNAPSACK, time_limit_s=0, mip_gap=0)
    with pytest.raises(ValueError):
        solver.solve(KNAPSACK, time_limit_s=1, mip_gap=-1)


def _frame_programs() -> list[BinaryProgram]:
    """Edge-selection programs of simulated frames (ghosts, spurious blobs, misses)."""
    rig = arc_rig()
    layout = kinesio_layout(9)
    params = EdgeParams()
    band, n_e, bounds, degree = params.resolved(layout)
    programs = []
    for seed in range(3):
        rng = np.random.default_rng(40 + seed)
        pose = tape_on_back(layout, twist_deg=rng.uniform(-15, 15), bend_radius_m=rng.uniform(0.5, 0.9))
        obs = observe(rig, pose, noise_px=0.3, miss_rate=0.1, n_spurious=6, rng=rng)
        points = triangulate_candidates(rig, obs.detections)
        edges, close = edge_cloud(points, band, exclusion_mm=band[0])
        programs.append(_build(points, edges, close, n_e, bounds, degree, params).program)
    return programs


FRAME_PROGRAMS = _frame_programs()


@pytest.mark.parametrize("index", range(len(FRAME_PROGRAMS)))
def test_real_frames_same_objective_as_highs(backend: tuple[str, LpSolver], index: int) -> None:
    name, solver = backend
    problem = FRAME_PROGRAMS[index]
    reference = Registry.load(load_entry_points=False).solvers.get("highs").factory().solve(
        problem, time_limit_s=30, mip_gap=1e-6)
    assert reference.status == LpStatus.OPTIMAL
    result = solver.solve(problem, time_limit_s=30, mip_gap=1e-6)
    if result.status == LpStatus.SIZE_LIMIT:
        pytest.skip(f"{name}: licence size limit ({problem.n_vars} vars, {problem.n_rows} rows)")
    assert result.status == LpStatus.OPTIMAL, result.message
    assert result.objective == pytest.approx(reference.objective, abs=1e-4 * abs(reference.objective) + 1e-6)
    assert result.x is not None
    x = result.x
    assert np.all(problem.matrix @ x >= problem.row_lower - 1e-6)
    assert np.all(problem.matrix @ x <= problem.row_upper + 1e-6)
    assert problem.cost @ x == pytest.approx(result.objective, abs=1e-6)


@pytest.mark.skipif("gurobi" not in BACKENDS, reason="gurobipy not installed or no licence starts")
def test_gurobi_size_limit_is_a_status_not_a_crash() -> None:
    solver = Registry.load(load_entry_points=False).solvers.get("gurobi").factory()
    n = 2500
    big = BinaryProgram(-np.ones(n), sp.csr_matrix(np.ones((1, n))), np.array([-INF]), np.array([10.0]),
                        np.zeros(n), np.ones(n), np.ones(n, bool))
    result = solver.solve(big, time_limit_s=5, mip_gap=0)
    assert result.status in (LpStatus.SIZE_LIMIT, LpStatus.OPTIMAL)  # OPTIMAL with a full licence
    if result.status == LpStatus.SIZE_LIMIT:
        assert result.x is None and "size" in result.message.lower()


def test_pyomo_unknown_solver_name_is_a_plugin_error() -> None:
    if "pyomo" not in BACKENDS:
        pytest.skip("pyomo not installed")
    from spinemocap.errors import PluginError

    with pytest.raises(PluginError, match="no_such_solver"):
        Registry.load(load_entry_points=False).solvers.get("pyomo").factory(solver_name="no_such_solver")


def test_highs_solves_whatever_thread_pool_size_the_process_started_with() -> None:
    """HiGHS sizes one thread pool per process at its first solve and refuses later solves that
    ask for another size; the backend then solves with the pool as it is."""
    from spinemocap_solvers.highs import HighsSolver

    for threads in (1, 2, 1):
        result = HighsSolver(threads=threads).solve(KNAPSACK, time_limit_s=10, mip_gap=0)
        _check(result, LpStatus.OPTIMAL, -9, [1, 1, 0])


def test_edge_selection_with_every_backend(backend: tuple[str, LpSolver]) -> None:
    from spinemocap.evaluation.edges import point_dot_ids, score_edges
    from spinemocap.stages.edges import select_edges

    rig, layout = arc_rig(), kinesio_layout(9)
    obs = observe(rig, tape_on_back(layout), noise_px=0.2, n_spurious=3, rng=np.random.default_rng(8))
    points = triangulate_candidates(rig, obs.detections)
    for relaxation_first in (True, False):
        sel = select_edges(points, layout, backend[1], EdgeParams(relaxation_first=relaxation_first))
        score = score_edges(sel, point_dot_ids(points, obs.truth_ids), layout)
        assert sel.diagnostics["lp_status"] == "optimal"
        assert score.precision == 1.0 and score.recall == 1.0
