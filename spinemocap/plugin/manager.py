"""Building a plugin manager: built-ins by explicit import, then entry points, then check_pending.

Environment variables:

``SPINEMOCAP_DISABLE_PLUGINS``
    Comma-separated plugin names (built-in module names such as ``spinemocap_solvers`` or
    entry-point names) that are blocked and never loaded.
``SPINEMOCAP_LOAD_PLUGINS``
    Comma-separated entry-point names: only these third-party plugins load (empty: none).
    Built-ins always load unless disabled.
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass
from importlib.metadata import entry_points

import pluggy

from spinemocap.errors import PluginError
from spinemocap.plugin import hookspecs

BUILTIN_PLUGINS: tuple[str, ...] = (
    "spinemocap_layouts",
    "spinemocap_calibration",
    "spinemocap_solvers",
    "spinemocap_detectors",
    "spinemocap_mrf",
    "spinemocap_exporters",
    "spinemocap_bodymodels",
)
ENTRY_POINT_GROUP = "spinemocap"


def _env_names(var: str) -> set[str] | None:
    value = os.environ.get(var)
    if value is None:
        return None
    return {name.strip() for name in value.split(",") if name.strip()}


@dataclass(frozen=True)
class LoadedPlugins:
    """A fresh plugin manager and where each registered plugin came from."""

    manager: pluggy.PluginManager
    sources: dict[str, str]


def get_plugin_manager(*, load_entry_points: bool = True) -> LoadedPlugins:
    """Return a fresh plugin manager with the built-ins and (optionally) third-party plugins."""
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    sources: dict[str, str] = {}
    disabled = _env_names("SPINEMOCAP_DISABLE_PLUGINS") or set()
    for name in disabled:
        pm.set_blocked(name)
    for module_name in BUILTIN_PLUGINS:
        if module_name in disabled:
            continue
        module = importlib.import_module(f"{module_name}.plugin")
        pm.register(module, name=module_name)
        sources[module_name] = f"built-in ({module_name})"
    if load_entry_points:
        allowed = _env_names("SPINEMOCAP_LOAD_PLUGINS")
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            if ep.name in disabled or pm.has_plugin(ep.name):
                continue
            if allowed is not None and ep.name not in allowed:
                continue
            try:
                plugin = ep.load()
            except Exception as exc:  # report which third-party package is broken
                raise PluginError(f"plugin {ep.name!r} ({ep.value}) failed to import: {exc}") from exc
            try:
                pm.register(plugin, name=ep.name)
            except ValueError as exc:  # e.g. the module is already registered under another name
                raise PluginError(f"plugin {ep.name!r} ({ep.value}) cannot be registered: {exc}") from None
            dist = ep.dist
            origin = f"{dist.name} {dist.version}" if dist is not None else ep.value
            sources[ep.name] = f"{origin} (entry point {ep.name})"
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        raise PluginError(f"invalid plugin: {exc}") from exc
    return LoadedPlugins(pm, sources)
