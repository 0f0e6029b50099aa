"""Helpers shared by the solver backends."""

from __future__ import annotations

import math

import numpy as np

from spinemocap.api import BinaryProgram, LpResult, LpStatus


def validate_limits(time_limit_s: float, mip_gap: float) -> None:
    """Reject a non-positive time limit or a negative MIP gap (a programming error)."""
    if not (time_limit_s > 0) or math.isnan(time_limit_s):
        raise ValueError(f"time_limit_s must be positive, got {time_limit_s}")
    if not (mip_gap >= 0) or math.isnan(mip_gap):
        raise ValueError(f"mip_gap must be non-negative, got {mip_gap}")


def trivial_result(problem: BinaryProgram) -> LpResult | None:
    """The answer for a program without variables (backends differ on empty models), else None."""
    if problem.n_vars:
        return None
    feasible = bool(np.all(problem.row_lower <= 0.0) and np.all(problem.row_upper >= 0.0))
    if feasible:
        return LpResult(LpStatus.OPTIMAL, np.zeros(0), 0.0, 0.0, mip_gap=0.0, message="no variables")
    return LpResult(LpStatus.INFEASIBLE, None, float("nan"), 0.0, message="no variables; a row excludes 0")


def split_rows(problem: BinaryProgram) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows as one-sided constraints for backends without ranged rows.

    Returns ``(row_index, sense, rhs)``: ``sense`` is ``'='``, ``'>'`` or ``'<'``; a row with
    both bounds finite and different appears twice; free rows are dropped.
    """
    lo, hi = problem.row_lower, problem.row_upper
    idx = np.arange(problem.n_rows)
    equal = np.isfinite(lo) & np.isfinite(hi) & (lo == hi)
    has_lo = np.isfinite(lo) & ~equal
    has_hi = np.isfinite(hi) & ~equal
    rows = np.concatenate([idx[equal], idx[has_lo], idx[has_hi]])
    sense = np.concatenate([np.full(int(equal.sum()), "="), np.full(int(has_lo.sum()), ">"),
                            np.full(int(has_hi.sum()), "<")])
    rhs = np.concatenate([lo[equal], lo[has_lo], hi[has_hi]])
    return rows, sense, rhs
