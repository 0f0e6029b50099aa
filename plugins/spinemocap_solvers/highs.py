"""HiGHS through ``highspy``: the default solver backend."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from spinemocap.api import BinaryProgram, LpResult, LpStatus
from spinemocap_solvers.common import trivial_result, validate_limits


class HighsSolver:
    """Solve :class:`~spinemocap.optim.lp.BinaryProgram` with HiGHS (``highspy``).

    Parameters
    ----------
    threads : int
        HiGHS worker threads (default 1: one core per frame; parallelism is across frames).
    presolve : bool
        Run HiGHS presolve (default True).
    random_seed : int
        HiGHS random seed, for reproducible branching (default 0).
    options : dict
        Any other HiGHS option, passed through ``setOptionValue``.
    """

    def __init__(self, *, threads: int = 1, presolve: bool = True, random_seed: int = 0,
                 options: dict[str, Any] | None = None) -> None:
        import highspy

        self._highspy = highspy
        self.threads = int(threads)
        self.presolve = bool(presolve)
        self.random_seed = int(random_seed)
        self.options = dict(options or {})

    def _new(self, *, set_threads: bool = True) -> Any:
        hs = self._highspy
        # ``highspy.Highs`` wires Python callbacks into every solve and prints a banner; the core
        # class underneath does neither. Prefer it where this highspy version exposes it.
        core = getattr(hs, "_Highs", None) or hs.Highs
        h = core()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("presolve", "on" if self.presolve else "off")
        h.setOptionValue("random_seed", self.random_seed)
        if set_threads:
            h.setOptionValue("threads", self.threads)
        for key, value in self.options.items():
            h.setOptionValue(key, value)
        return h

    def solve(self, problem: BinaryProgram, *, time_limit_s: float, mip_gap: float) -> LpResult:
        """Solve ``problem`` within ``time_limit_s`` to relative gap ``mip_gap``; never raises for
        infeasible problems or time limits (see :class:`~spinemocap.optim.lp.LpStatus`)."""
        validate_limits(time_limit_s, mip_gap)
        start = time.perf_counter()
        trivial = trivial_result(problem)
        if trivial is not None:
            return trivial
        hs = self._highspy
        note = ""
        h, status = self._run(problem, time_limit_s, mip_gap, set_threads=True)
        if status == hs.HighsStatus.kError and h.getModelStatus() == hs.HighsModelStatus.kNotset:
            # HiGHS keeps one thread pool per process, sized by the first solve; a later solve
            # that asks for another size is refused. Solve with the pool as it is.
            h, status = self._run(problem, time_limit_s, mip_gap, set_threads=False)
            note = f" (HiGHS's thread pool was already started with another size than {self.threads})"
        if status == hs.HighsStatus.kError and h.getModelStatus() == hs.HighsModelStatus.kNotset:
            return LpResult(LpStatus.ERROR, None, float("nan"), time.perf_counter() - start,
                            message="HiGHS refused the model" + note)
        model_status = h.getModelStatus()
        info = h.getInfo()
        has_solution = int(info.primal_solution_status) == 2  # kSolutionStatusFeasible
        x = np.asarray(h.getSolution().col_value, dtype=float) if has_solution else None
        ms = hs.HighsModelStatus
        if model_status == ms.kOptimal:
            lp_status = LpStatus.OPTIMAL
        elif model_status == ms.kInfeasible:
            lp_status, x = LpStatus.INFEASIBLE, None
        elif model_status == ms.kUnboundedOrInfeasible:
            bounded = bool(np.all(np.isfinite(problem.col_lower)) and np.all(np.isfinite(problem.col_upper)))
            lp_status, x = (LpStatus.INFEASIBLE if bounded else LpStatus.UNBOUNDED), None
        elif model_status == ms.kUnbounded:
            lp_status, x = LpStatus.UNBOUNDED, None
        elif model_status == ms.kTimeLimit:
            lp_status = LpStatus.TIME_LIMIT
        else:
            lp_status = LpStatus.ERROR
        objective = float(info.objective_function_value) if x is not None else float("nan")
        gap = float(info.mip_gap) if x is not None else float("nan")
        return LpResult(lp_status, x, objective, time.perf_counter() - start, mip_gap=gap,
                        message=h.modelStatusToString(model_status) + note)

    def _run(self, problem: BinaryProgram, time_limit_s: float, mip_gap: float, *,
             set_threads: bool) -> tuple[Any, Any]:
        """A new HiGHS instance with ``problem`` passed and run: ``(highs, run status)``."""
        hs = self._highspy
        h = self._new(set_threads=set_threads)
        h.setOptionValue("time_limit", float(time_limit_s))
        h.setOptionValue("mip_rel_gap", float(mip_gap))
        csc = problem.matrix.tocsc()
        csc.sort_indices()
        inf = hs.kHighsInf

        def bound(a: np.ndarray) -> np.ndarray:
            return np.clip(np.asarray(a, dtype=np.float64), -inf, inf)

        status = h.passModel(
            problem.n_vars, problem.n_rows, int(csc.nnz), int(hs.MatrixFormat.kColwise),
            int(hs.ObjSense.kMinimize), 0.0,
            np.asarray(problem.cost, dtype=np.float64), bound(problem.col_lower), bound(problem.col_upper),
            bound(problem.row_lower), bound(problem.row_upper),
            csc.indptr.astype(np.int32), csc.indices.astype(np.int32), csc.data.astype(np.float64),
            problem.integrality.astype(np.int32),
        )
        if status == hs.HighsStatus.kError:
            return h, status
        return h, h.run()
