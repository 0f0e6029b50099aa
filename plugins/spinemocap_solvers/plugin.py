"""Registers the built-in LP/MIP solver backends: ``highs`` (default), ``gurobi``, ``pyomo``.

Every backend is imported lazily, inside its factory; the records list the modules they need, so
a missing one makes the backend *unavailable* with the reason instead of failing the registry.
"""

from __future__ import annotations

from typing import Any

from spinemocap.api import SolverPlugin, hookimpl

DEFAULT_SOLVER = "highs"


def _highs(**options: Any) -> Any:
    from spinemocap_solvers.highs import HighsSolver

    return HighsSolver(**options)


def _gurobi(**options: Any) -> Any:
    from spinemocap_solvers.gurobi import GurobiSolver

    return GurobiSolver(**options)


def _gurobi_check() -> str | None:
    from spinemocap_solvers.gurobi import availability

    return availability()


def _pyomo(**options: Any) -> Any:
    from spinemocap_solvers.pyomo_solver import PyomoSolver

    return PyomoSolver(**options)


@hookimpl
def spinemocap_solvers() -> list[SolverPlugin]:
    return [
        SolverPlugin(
            name="highs", factory=_highs, requires=("highspy",),
            description="HiGHS MIP solver through highspy (default); options: threads, presolve, "
                        "random_seed, options={HiGHS option: value}",
        ),
        SolverPlugin(
            name="gurobi", factory=_gurobi, requires=("gurobipy",), check=_gurobi_check,
            description="Gurobi through gurobipy; the PyPI wheel's licence is size-limited "
                        "(2000 variables/constraints: larger frames report status size_limit); "
                        "options: threads, params={Gurobi parameter: value}",
        ),
        SolverPlugin(
            name="pyomo", factory=_pyomo, requires=("pyomo", "packaging"),
            description="a Pyomo model solved by any Pyomo solver; options: solver_name "
                        "(default appsi_highs; e.g. cbc, glpk, gurobi), options={solver option: value}",
        ),
    ]
