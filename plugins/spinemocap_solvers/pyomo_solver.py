"""A Pyomo model of the program, solved by any Pyomo solver the user has (optional).

``solver_name`` is a name Pyomo's ``SolverFactory`` knows: ``appsi_highs`` (default; needs only
``highspy``), ``cbc``, ``glpk``, ``gurobi``, ``cplex``, ``scip``, … The time limit and MIP gap are
passed with the option names each of those solvers expects; ``options`` adds any other.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from spinemocap.api import BinaryProgram, LpResult, LpStatus, PluginError
from spinemocap_solvers.common import trivial_result, validate_limits

# Option names for (time limit in s, relative MIP gap) of solvers reached through ``solver.options``.
_LIMIT_OPTIONS: dict[str, tuple[str, str]] = {
    "cbc": ("sec", "ratio"),
    "glpk": ("tmlim", "mipgap"),
    "gurobi": ("TimeLimit", "MIPGap"),
    "gurobi_direct": ("TimeLimit", "MIPGap"),
    "gurobi_persistent": ("TimeLimit", "MIPGap"),
    "cplex": ("timelimit", "mipgap"),
    "cplex_direct": ("timelimit", "mip_tolerances_mipgap"),
    "scip": ("limits/time", "limits/gap"),
    "highs": ("time_limit", "mip_rel_gap"),
    "xpress": ("maxtime", "miprelstop"),
}


class PyomoSolver:
    """Solve :class:`~spinemocap.optim.lp.BinaryProgram` through a Pyomo model.

    Parameters
    ----------
    solver_name : str
        Pyomo solver name (default ``"appsi_highs"``).
    options : dict
        Extra solver options, set on the Pyomo solver's ``options`` (or ``config`` for APPSI).
    """

    def __init__(self, *, solver_name: str = "appsi_highs", options: dict[str, Any] | None = None) -> None:
        import pyomo.environ as pyo

        self._pyo = pyo
        self.solver_name = str(solver_name)
        self.options = dict(options or {})
        solver = pyo.SolverFactory(self.solver_name)
        try:
            available = bool(solver.available(exception_flag=False))
        except Exception as exc:  # Pyomo solver plugins raise many kinds when a binary is missing
            raise PluginError(f"Pyomo solver {self.solver_name!r} cannot be checked: {exc}") from exc
        if not available:
            raise PluginError(f"Pyomo solver {self.solver_name!r} is not available here "
                              "(install it or choose another, e.g. solver_name='appsi_highs')")

    def _model(self, problem: BinaryProgram) -> Any:
        pyo = self._pyo
        from pyomo.core.expr.numeric_expr import LinearExpression

        model = pyo.ConcreteModel()
        n = problem.n_vars
        lower = [None if not np.isfinite(v) else float(v) for v in problem.col_lower]
        upper = [None if not np.isfinite(v) else float(v) for v in problem.col_upper]
        binary = problem.integrality & (problem.col_lower >= 0) & (problem.col_upper <= 1)
        model.x = pyo.Var(range(n), bounds=lambda m, j: (lower[j], upper[j]),
                          domain=lambda m, j: pyo.Binary if binary[j] else (
                              pyo.Integers if problem.integrality[j] else pyo.Reals))
        x = [model.x[j] for j in range(n)]
        csr = problem.matrix
        indptr, indices, data = csr.indptr, csr.indices, csr.data
        row_lo = [None if not np.isfinite(v) else float(v) for v in problem.row_lower]
        row_hi = [None if not np.isfinite(v) else float(v) for v in problem.row_upper]

        def row(m: Any, i: int) -> Any:
            a, b = indptr[i], indptr[i + 1]
            if a == b or (row_lo[i] is None and row_hi[i] is None):
                return pyo.Constraint.Skip
            expr = LinearExpression(constant=0.0, linear_coefs=data[a:b].tolist(),
                                    linear_vars=[x[j] for j in indices[a:b]])
            return (row_lo[i], expr, row_hi[i])

        model.rows = pyo.Constraint(range(problem.n_rows), rule=row)
        nz = np.flatnonzero(problem.cost)
        model.objective = pyo.Objective(
            expr=LinearExpression(constant=0.0, linear_coefs=problem.cost[nz].tolist(),
                                  linear_vars=[x[j] for j in nz]),
            sense=pyo.minimize)
        return model

    def solve(self, problem: BinaryProgram, *, time_limit_s: float, mip_gap: float) -> LpResult:
        """Build the Pyomo model and solve it; statuses as :class:`~spinemocap.optim.lp.LpStatus`."""
        validate_limits(time_limit_s, mip_gap)
        start = time.perf_counter()
        trivial = trivial_result(problem)
        if trivial is not None:
            return trivial
        from pyomo.opt import TerminationCondition as TC

        results = self._run(problem, time_limit_s, mip_gap)
        if isinstance(results, LpResult):
            return results
        model, results = results
        condition = results.solver.termination_condition
        if condition == TC.infeasibleOrUnbounded:
            bounded = bool(np.all(np.isfinite(problem.col_lower)) and np.all(np.isfinite(problem.col_upper)))
            if bounded:
                condition = TC.infeasible
            else:  # the same rows without an objective are never unbounded: feasible ⇒ unbounded
                flat = BinaryProgram(np.zeros(problem.n_vars), problem.matrix, problem.row_lower,
                                     problem.row_upper, problem.col_lower, problem.col_upper,
                                     problem.integrality)
                probe = self._run(flat, time_limit_s, mip_gap)
                if not isinstance(probe, LpResult):
                    found = probe[1].solver.termination_condition
                    condition = TC.unbounded if found == TC.optimal else TC.infeasible
        return self._result(problem, model, results, condition, start)

    def _run(self, problem: BinaryProgram, time_limit_s: float, mip_gap: float) -> Any:
        """``(model, results)`` of one solve, or an :class:`LpResult` when the solver failed."""
        start = time.perf_counter()
        pyo = self._pyo
        model = self._model(problem)
        solver = pyo.SolverFactory(self.solver_name)
        kwargs: dict[str, Any] = {}
        if self.solver_name.startswith("appsi_"):
            # APPSI's legacy ``solve`` resets ``config.time_limit`` from its ``timelimit`` argument.
            kwargs["timelimit"] = float(time_limit_s)
            solver.config.mip_gap = float(mip_gap)
            for key, value in self.options.items():
                setattr(solver.config, key, value)
        else:
            names = _LIMIT_OPTIONS.get(self.solver_name)
            if names is not None:
                solver.options[names[0]] = int(np.ceil(time_limit_s)) if self.solver_name == "glpk" \
                    else float(time_limit_s)
                solver.options[names[1]] = float(mip_gap)
            for key, value in self.options.items():
                solver.options[key] = value
        try:
            results = solver.solve(model, load_solutions=False, **kwargs)
        except Exception as exc:  # a third-party solver's failure becomes a result, not a crash
            return LpResult(LpStatus.ERROR, None, float("nan"), time.perf_counter() - start,
                            message=f"Pyomo/{self.solver_name} failed: {exc}")
        return model, results

    def _result(self, problem: BinaryProgram, model: Any, results: Any, condition: Any,
                start: float) -> LpResult:
        from pyomo.opt import TerminationCondition as TC

        if condition in (TC.optimal, TC.locallyOptimal, TC.globallyOptimal):
            lp_status = LpStatus.OPTIMAL
        elif condition in (TC.infeasible, TC.infeasibleOrUnbounded):
            lp_status = LpStatus.INFEASIBLE
        elif condition == TC.unbounded:
            lp_status = LpStatus.UNBOUNDED
        elif condition == TC.maxTimeLimit:
            lp_status = LpStatus.TIME_LIMIT
        else:
            lp_status = LpStatus.ERROR
        values: np.ndarray | None = None
        objective = float("nan")
        if lp_status in (LpStatus.OPTIMAL, LpStatus.TIME_LIMIT) and len(results.solution) > 0:
            model.solutions.load_from(results)
            raw = [model.x[j].value for j in range(problem.n_vars)]
            if all(v is not None for v in raw):
                values = np.asarray(raw, dtype=float)
                objective = float(problem.cost @ values)
        if lp_status == LpStatus.OPTIMAL and values is None:
            lp_status = LpStatus.ERROR
        return LpResult(lp_status, values, objective, time.perf_counter() - start,
                        message=f"Pyomo/{self.solver_name}: {condition}")
