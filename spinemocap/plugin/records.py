"""Typed plugin records: what each hook returns, one record per provided implementation.

Every record has a ``name`` (what users type), a ``factory`` building the implementation, a
``description``, and ``requires``: importable modules it needs. A record whose modules are missing,
or whose ``check`` returns a reason, is listed as unavailable with that reason.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from spinemocap.compare.body_model import BodyModel
    from spinemocap.layout import TapeLayout
    from spinemocap.plugin.protocols import (
        CalibrationReader,
        DotDetector,
        Exporter,
        LpSolver,
        MrfVariant,
        TapeDetector,
    )


@dataclass(frozen=True, slots=True)
class PluginRecord:
    name: str
    factory: Callable[..., Any]
    description: str = ""
    requires: tuple[str, ...] = ()
    check: Callable[[], str | None] | None = None
    """Optional availability check run after ``requires``; returns a reason or None."""
    kind: ClassVar[str] = "plugin"
    """The kind's name (``spinemocap plugins`` lists by it)."""
    hook: ClassVar[str] = ""
    """The hook (:mod:`spinemocap.plugin.hookspecs`) that provides records of this kind."""
    attribute: ClassVar[str] = ""
    """The :class:`~spinemocap.plugin.registry.Registry` attribute holding this kind."""


@dataclass(frozen=True, slots=True)
class TapeDetectorPlugin(PluginRecord):
    """``factory(**options) -> TapeDetector``."""

    factory: Callable[..., TapeDetector]
    kind: ClassVar[str] = "tape_detector"
    hook: ClassVar[str] = "spinemocap_tape_detectors"
    attribute: ClassVar[str] = "tape_detectors"


@dataclass(frozen=True, slots=True)
class DotDetectorPlugin(PluginRecord):
    """``factory(**options) -> DotDetector``."""

    factory: Callable[..., DotDetector]
    kind: ClassVar[str] = "dot_detector"
    hook: ClassVar[str] = "spinemocap_dot_detectors"
    attribute: ClassVar[str] = "dot_detectors"


@dataclass(frozen=True, slots=True)
class SolverPlugin(PluginRecord):
    """``factory(**options) -> LpSolver``."""

    factory: Callable[..., LpSolver]
    kind: ClassVar[str] = "solver"
    hook: ClassVar[str] = "spinemocap_solvers"
    attribute: ClassVar[str] = "solvers"


@dataclass(frozen=True, slots=True)
class MrfPlugin(PluginRecord):
    """``factory(**options) -> MrfVariant``."""

    factory: Callable[..., MrfVariant]
    kind: ClassVar[str] = "mrf"
    hook: ClassVar[str] = "spinemocap_mrf_variants"
    attribute: ClassVar[str] = "mrf_variants"


@dataclass(frozen=True, slots=True)
class LayoutPlugin(PluginRecord):
    """``factory(rows: int | None = None) -> TapeLayout``."""

    factory: Callable[..., TapeLayout]
    kind: ClassVar[str] = "layout"
    hook: ClassVar[str] = "spinemocap_layouts"
    attribute: ClassVar[str] = "layouts"


@dataclass(frozen=True, slots=True)
class ExporterPlugin(PluginRecord):
    """``factory(**options) -> Exporter``; ``suffix`` is the usual output suffix ("" = folder)."""

    suffix: str = ""
    factory: Callable[..., Exporter]
    kind: ClassVar[str] = "exporter"
    hook: ClassVar[str] = "spinemocap_exporters"
    attribute: ClassVar[str] = "exporters"


@dataclass(frozen=True, slots=True)
class CalibrationReaderPlugin(PluginRecord):
    """``factory() -> CalibrationReader``; ``suffixes`` are the file suffixes it reads."""

    suffixes: tuple[str, ...] = ()
    factory: Callable[..., CalibrationReader]
    kind: ClassVar[str] = "calibration_reader"
    hook: ClassVar[str] = "spinemocap_calibration_readers"
    attribute: ClassVar[str] = "calibration_readers"


@dataclass(frozen=True, slots=True)
class BodyModelPlugin(PluginRecord):
    """``factory(model_path: Path | None = None) -> BodyModel`` (:mod:`spinemocap.compare.body_model`);
    ``needs_model_path``: the model reads the user's model files (``--model-path``)."""

    needs_model_path: bool = False
    factory: Callable[..., BodyModel]
    kind: ClassVar[str] = "body_model"
    hook: ClassVar[str] = "spinemocap_body_models"
    attribute: ClassVar[str] = "body_models"


RECORD_TYPES: tuple[type[PluginRecord], ...] = (
    TapeDetectorPlugin,
    DotDetectorPlugin,
    SolverPlugin,
    MrfPlugin,
    LayoutPlugin,
    ExporterPlugin,
    CalibrationReaderPlugin,
    BodyModelPlugin,
)
KINDS: tuple[str, ...] = tuple(r.kind for r in RECORD_TYPES)
