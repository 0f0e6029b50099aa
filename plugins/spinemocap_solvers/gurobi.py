"""Gurobi through ``gurobipy`` (optional).

The PyPI wheel of ``gurobipy`` carries a size-limited licence (at most 2000 variables and 2000
linear constraints). A program over that size is answered with :attr:`LpStatus.SIZE_LIMIT` and
Gurobi's message, never an exception; the caller may fall back to another backend.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import numpy as np

from spinemocap.api import BinaryProgram, LpResult, LpStatus, PluginError
from spinemocap_solvers.common import split_rows, trivial_result, validate_limits

SIZE_LIMIT_ERRNO = 10010  # GRB.Error.SIZE_LIMIT_EXCEEDED


@functools.lru_cache(maxsize=1)
def availability() -> str | None:
    """Why Gurobi cannot run here (no licence that starts), or None. Imports gurobipy once."""
    try:
        import gurobipy as gp
    except ImportError as exc:  # installed but broken
        return f"gurobipy does not import: {exc}"
    try:
        env = gp.Env(empty=True)
        env.setParam("OutputFlag", 0)
        env.start()
        env.dispose()
    except gp.GurobiError as exc:
        return f"no Gurobi licence starts: {exc}"
    return None


class GurobiSolver:
    """Solve :class:`~spinemocap.optim.lp.BinaryProgram` with Gurobi.

    Parameters
    ----------
    threads : int
        Gurobi ``Threads`` (default 1).
    params : dict
        Other Gurobi parameters by name (e.g. ``{"Seed": 1}``).
    """

    def __init__(self, *, threads: int = 1, params: dict[str, Any] | None = None) -> None:
        reason = availability()
        if reason is not None:
            raise PluginError(f"solver 'gurobi' is unavailable: {reason}")
        import gurobipy as gp

        self._gp = gp
        self.threads = int(threads)
        self.params = dict(params or {})
        self._env = gp.Env(empty=True)
        self._env.setParam("OutputFlag", 0)
        self._env.start()

    def solve(self, problem: BinaryProgram, *, time_limit_s: float, mip_gap: float) -> LpResult:
        """Solve ``problem``; a licence size limit gives :attr:`LpStatus.SIZE_LIMIT`."""
        validate_limits(time_limit_s, mip_gap)
        start = time.perf_counter()
        trivial = trivial_result(problem)
        if trivial is not None:
            return trivial
        gp = self._gp
        grb = gp.GRB
        model = gp.Model(env=self._env)
        try:
            model.Params.TimeLimit = float(time_limit_s)
            model.Params.MIPGap = float(mip_gap)
            model.Params.Threads = self.threads
            for key, value in self.params.items():
                model.setParam(key, value)
            vtype = np.where(problem.integrality, grb.INTEGER, grb.CONTINUOUS)
            lb = np.where(np.isfinite(problem.col_lower), problem.col_lower, -grb.INFINITY)
            ub = np.where(np.isfinite(problem.col_upper), problem.col_upper, grb.INFINITY)
            x = model.addMVar(problem.n_vars, lb=lb, ub=ub, vtype=vtype)
            rows, sense, rhs = split_rows(problem)
            if len(rows):
                model.addMConstr(problem.matrix[rows], x, sense, rhs)
            model.setObjective(problem.cost @ x, grb.MINIMIZE)
            model.optimize()
            if model.Status == grb.INF_OR_UNBD:  # presolve could not tell: ask again, without it
                model.Params.DualReductions = 0
                model.optimize()
        except gp.GurobiError as exc:
            elapsed = time.perf_counter() - start
            model.dispose()
            if exc.errno == SIZE_LIMIT_ERRNO:
                return LpResult(LpStatus.SIZE_LIMIT, None, float("nan"), elapsed,
                                message=f"Gurobi licence size limit ({problem.n_vars} variables, "
                                        f"{problem.n_rows} rows): {exc}")
            return LpResult(LpStatus.ERROR, None, float("nan"), elapsed, message=f"Gurobi error: {exc}")
        status = model.Status
        has_solution = model.SolCount > 0
        if status == grb.OPTIMAL:
            lp_status = LpStatus.OPTIMAL
        elif status == grb.INFEASIBLE:
            lp_status, has_solution = LpStatus.INFEASIBLE, False
        elif status == grb.UNBOUNDED:
            lp_status, has_solution = LpStatus.UNBOUNDED, False
        elif status == grb.TIME_LIMIT:
            lp_status = LpStatus.TIME_LIMIT
        else:
            lp_status = LpStatus.ERROR
        values = np.asarray(x.X, dtype=float) if has_solution else None
        objective = float(model.ObjVal) if has_solution else float("nan")
        gap = (float(model.MIPGap) if model.IsMIP else 0.0) if has_solution else float("nan")
        message = f"Gurobi status {status}"
        model.dispose()
        return LpResult(lp_status, values, objective, time.perf_counter() - start, mip_gap=gap, message=message)
