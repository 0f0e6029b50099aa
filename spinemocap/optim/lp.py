"""Solver-agnostic mixed-integer linear programs, and what a solver returns.

``minimise c·x  subject to  row_lower ≤ A x ≤ row_upper,  col_lower ≤ x ≤ col_upper``,
``x_j`` integer where ``integrality[j]``. Backends (plugins of kind ``solver``) translate this
into their own API; nothing else in the project talks to a solver.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from spinemocap._arrays import set_frozen

FloatArray = NDArray[np.float64]


class LpStatus(StrEnum):
    OPTIMAL = "optimal"
    """Proven optimal within the requested MIP gap."""
    INFEASIBLE = "infeasible"
    TIME_LIMIT = "time_limit"
    """Stopped by the time limit; ``x`` is the best solution found (if any), not proven optimal."""
    UNBOUNDED = "unbounded"
    SIZE_LIMIT = "size_limit"
    """The backend's licence or size limit refused the problem."""
    ERROR = "error"


@dataclass(frozen=True, slots=True, eq=False)
class BinaryProgram:
    """A (mixed-)integer linear program in row form.

    cost : (n,) objective coefficients (minimised)
    matrix : (m, n) scipy CSR constraint matrix
    row_lower, row_upper : (m,) bounds (±inf allowed)
    col_lower, col_upper : (n,) variable bounds
    integrality : (n,) bool, True for integer variables
    names : optional variable-group description for diagnostics
    """

    cost: FloatArray
    matrix: sp.csr_matrix
    row_lower: FloatArray
    row_upper: FloatArray
    col_lower: FloatArray
    col_upper: FloatArray
    integrality: NDArray[np.bool_]

    def __post_init__(self) -> None:
        set_frozen(self, "cost", self.cost, shape=(None,))
        n = len(self.cost)
        matrix = sp.csr_matrix(self.matrix, dtype=float)
        if matrix.shape[1] != n:
            raise ValueError(f"matrix has {matrix.shape[1]} columns, cost has {n}")
        object.__setattr__(self, "matrix", matrix)
        m = matrix.shape[0]
        set_frozen(self, "row_lower", self.row_lower, shape=(m,))
        set_frozen(self, "row_upper", self.row_upper, shape=(m,))
        set_frozen(self, "col_lower", self.col_lower, shape=(n,))
        set_frozen(self, "col_upper", self.col_upper, shape=(n,))
        set_frozen(self, "integrality", self.integrality, dtype=bool, shape=(n,))

    @property
    def n_vars(self) -> int:
        return len(self.cost)

    @property
    def n_rows(self) -> int:
        return int(self.matrix.shape[0])


@dataclass(frozen=True, slots=True, eq=False)
class LpResult:
    status: LpStatus
    x: FloatArray | None
    objective: float
    solve_time_s: float
    mip_gap: float = float("nan")
    message: str = ""

    def __post_init__(self) -> None:
        if self.x is not None:
            set_frozen(self, "x", self.x, shape=(None,))

    @property
    def has_solution(self) -> bool:
        return self.x is not None
