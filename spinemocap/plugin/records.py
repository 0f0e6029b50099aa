"""Typed plugin records: what each hook returns, one record per provided implementation.

Every record has a ``name`` (what users type), a ``factory`` building the implementation, a
``description``, and ``requires``: importable modules it needs. A record whose modules are missing,
or whose ``check`` returns a reason, is listed as unavailable with that reason.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar


@dataclass(frozen=True, slots=True)
class PluginRecord:
    name: str
    factory: Callable[..., Any]
    description: str = ""
    requires: tuple[str, ...] = ()
    check: Callable[[], str | None] | None = None
    """Optional availability check run after ``requires``; returns a reason or None."""
    kind: ClassVar[str] = "plugin"


@dataclass(frozen=True, slots=True)
class TapeDetectorPlugin(PluginRecord):
    """``factory(**options) -> TapeDetector``."""

    kind: ClassVar[str] = "tape_detector"


@dataclass(frozen=True, slots=True)
class DotDetectorPlugin(PluginRecord):
    """``factory(**options) -> DotDetector``."""

    kind: ClassVar[str] = "dot_detector"


@dataclass(frozen=True, slots=True)
class SolverPlugin(PluginRecord):
    """``factory(**options) -> LpSolver``."""

    kind: ClassVar[str] = "solver"


@dataclass(frozen=True, slots=True)
class MrfPlugin(PluginRecord):
    """``factory(**options) -> MrfVariant``."""

    kind: ClassVar[str] = "mrf"


@dataclass(frozen=True, slots=True)
class LayoutPlugin(PluginRecord):
    """``factory(rows: int | None = None) -> TapeLayout``."""

    kind: ClassVar[str] = "layout"


@dataclass(frozen=True, slots=True)
class ExporterPlugin(PluginRecord):
    """``factory(**options) -> Exporter``; ``suffix`` is the usual output suffix ("" = folder)."""

    suffix: str = ""
    kind: ClassVar[str] = "exporter"


@dataclass(frozen=True, slots=True)
class CalibrationReaderPlugin(PluginRecord):
    """``factory() -> CalibrationReader``; ``suffixes`` are the file suffixes it reads."""

    suffixes: tuple[str, ...] = ()
    kind: ClassVar[str] = "calibration_reader"


RECORD_TYPES: tuple[type[PluginRecord], ...] = (
    TapeDetectorPlugin,
    DotDetectorPlugin,
    SolverPlugin,
    MrfPlugin,
    LayoutPlugin,
    ExporterPlugin,
    CalibrationReaderPlugin,
)
KINDS: tuple[str, ...] = tuple(r.kind for r in RECORD_TYPES)
