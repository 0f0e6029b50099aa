"""What each plugin kind's implementation must do (structural types)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from spinemocap.geometry import Rig
    from spinemocap.optim.lp import BinaryProgram, LpResult
    from spinemocap.stages.fit.problem import FitProblem
    from spinemocap.types import Dots2D, TapeFit, Trajectories


@runtime_checkable
class TapeDetector(Protocol):
    def detect(self, image: NDArray[np.uint8]) -> NDArray[np.bool_]:
        """``image (H, W, 3)`` RGB uint8 → tape mask ``(H, W)`` bool."""
        ...


@runtime_checkable
class DotDetector(Protocol):
    def detect(self, image: NDArray[np.uint8], mask: NDArray[np.bool_]) -> Dots2D:
        """Holes inside ``mask`` of ``image (H, W, 3)`` → :class:`~spinemocap.types.Dots2D`."""
        ...


@runtime_checkable
class LpSolver(Protocol):
    def solve(self, problem: BinaryProgram, *, time_limit_s: float, mip_gap: float) -> LpResult:
        """Solve a solver-agnostic mixed-integer program; never raise for infeasible/timeouts."""
        ...


@runtime_checkable
class MrfVariant(Protocol):
    def fit(self, problem: FitProblem, *, previous: TapeFit | None = None) -> TapeFit:
        """Fit the tape model to one frame's problem, optionally warm-started from ``previous``
        (the previous frame's fit in temporal mode); a rejected fit says why in ``failure``."""
        ...


@runtime_checkable
class Exporter(Protocol):
    def export(self, trajectories: Trajectories, out: Path, **options: Any) -> list[Path]:
        """Write ``trajectories`` to ``out``; return the files written."""
        ...


@runtime_checkable
class CalibrationReader(Protocol):
    def read(self, path: Path, *, translation_unit: str = "m") -> Rig:
        """Read a calibration file into a :class:`~spinemocap.geometry.Rig`."""
        ...
