"""A registry of typed plugin records per kind, built from a fresh plugin manager.

* two plugins providing one name in one kind is an error naming both sources;
* an unknown name fails with "choose one of: …";
* a record whose required modules are missing (or whose ``check`` fails) is listed as
  unavailable, with the reason, and asking for it by name raises that reason.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from spinemocap.errors import PluginError
from spinemocap.plugin.manager import LoadedPlugins, get_plugin_manager
from spinemocap.plugin.records import (
    RECORD_TYPES,
    BodyModelPlugin,
    CalibrationReaderPlugin,
    DotDetectorPlugin,
    ExporterPlugin,
    LayoutPlugin,
    MrfPlugin,
    PluginRecord,
    SolverPlugin,
    TapeDetectorPlugin,
)

R = TypeVar("R", bound=PluginRecord)

_EXTRA_OF_MODULE = {"torch": "torch", "torchvision": "torch", "opensim": "opensim",
                    "pyomo": "pyomo", "gurobipy": "gurobi", "dask": "dask", "distributed": "dask",
                    "anny": "body", "smplx": "smplx"}


@dataclass(frozen=True, slots=True)
class Entry(Generic[R]):
    record: R
    source: str
    unavailable_reason: str | None

    @property
    def available(self) -> bool:
        return self.unavailable_reason is None


def _availability(record: PluginRecord) -> str | None:
    for module in record.requires:
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            extra = _EXTRA_OF_MODULE.get(module.split(".")[0])
            hint = f" (pip install 'spinemocap[{extra}]')" if extra else ""
            return f"missing Python module {module!r}{hint}"
    if record.check is not None:
        return record.check()
    return None


class KindRegistry(Generic[R]):
    """The records of one kind, by name."""

    def __init__(self, kind: str, entries: dict[str, Entry[R]]) -> None:
        self.kind = kind
        self._entries = entries

    def __iter__(self) -> Iterator[Entry[R]]:
        return iter(self._entries.values())

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def names(self, *, available_only: bool = False) -> list[str]:
        return [n for n, e in self._entries.items() if e.available or not available_only]

    def records(self) -> tuple[R, ...]:
        """The available records, in registration order (built-ins first)."""
        return tuple(e.record for e in self._entries.values() if e.available)

    def entry(self, name: str) -> Entry[R]:
        try:
            return self._entries[name]
        except KeyError:
            known = ", ".join(sorted(self._entries)) or "(none registered)"
            raise PluginError(f"unknown {self.kind.replace('_', ' ')} {name!r}; choose one of: {known}") from None

    def get(self, name: str) -> R:
        """The record ``name``; raises :class:`PluginError` if unknown or unavailable."""
        entry = self.entry(name)
        if entry.unavailable_reason is not None:
            raise PluginError(
                f"{self.kind.replace('_', ' ')} {name!r} from {entry.source} is unavailable: "
                f"{entry.unavailable_reason}"
            )
        return entry.record


class Registry:
    """Every plugin kind, from one fresh plugin manager. Build it once with :meth:`load` where the
    work starts (a CLI command, :func:`~spinemocap.tracking.run_track`, a worker) and pass it down.

    One attribute per kind, named by the record type's ``attribute`` (:data:`RECORD_TYPES`).
    """

    tape_detectors: KindRegistry[TapeDetectorPlugin]
    dot_detectors: KindRegistry[DotDetectorPlugin]
    solvers: KindRegistry[SolverPlugin]
    mrf_variants: KindRegistry[MrfPlugin]
    layouts: KindRegistry[LayoutPlugin]
    exporters: KindRegistry[ExporterPlugin]
    calibration_readers: KindRegistry[CalibrationReaderPlugin]
    body_models: KindRegistry[BodyModelPlugin]

    def __init__(self, loaded: LoadedPlugins) -> None:
        self.loaded = loaded
        self._kinds: dict[str, KindRegistry[Any]] = {r.kind: self._collect(r) for r in RECORD_TYPES}
        for record_type in RECORD_TYPES:
            setattr(self, record_type.attribute, self._kinds[record_type.kind])

    @classmethod
    def load(cls, *, load_entry_points: bool = True) -> Registry:
        return cls(get_plugin_manager(load_entry_points=load_entry_points))

    def kinds(self) -> dict[str, KindRegistry[Any]]:
        return dict(self._kinds)

    def _collect(self, record_type: type[R]) -> KindRegistry[R]:
        kind = record_type.kind
        pm = self.loaded.manager
        hook = getattr(pm.hook, record_type.hook)
        entries: dict[str, Entry[R]] = {}
        for impl in hook.get_hookimpls():  # registration order: built-ins first
            source = self.loaded.sources.get(impl.plugin_name, impl.plugin_name)
            provided = impl.function()
            try:
                records = list(provided or ())
            except TypeError:
                raise PluginError(
                    f"plugin {source}: {hook.name} must return a list of records, "
                    f"got {type(provided).__name__}"
                ) from None
            for record in records:
                if not isinstance(record, record_type):
                    raise PluginError(
                        f"plugin {source} returned {type(record).__name__} from {hook.name}; "
                        f"expected {record_type.__name__}"
                    )
                if record.name in entries:
                    raise PluginError(
                        f"two {kind.replace('_', ' ')} plugins are named {record.name!r}: "
                        f"{entries[record.name].source} and {source}"
                    )
                entries[record.name] = Entry(record, source, _availability(record))
        return KindRegistry(kind, entries)
