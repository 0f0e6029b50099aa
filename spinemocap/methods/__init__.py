"""Named method presets: TOML files of ``spinemocap track`` options shipped with the package.

A preset is an ordinary config file (the keys of :class:`~spinemocap.config.TrackConfig`) kept
in this folder as ``NAME.toml``; its first comment line is its one-line description. Selecting one
(``track --method NAME``, or ``method = "NAME"`` in a config file) makes its values the base that
the config file and then the command line override, table by table (``docs/methods.md``).
``spinemocap methods NAME`` prints one, ready to copy and edit.
"""

from __future__ import annotations

from importlib import resources
from typing import Any

from spinemocap.errors import ConfigError

PRESET_SUFFIX = ".toml"


def method_names() -> list[str]:
    """The shipped presets, sorted."""
    folder = resources.files(__name__)
    return sorted(p.name[: -len(PRESET_SUFFIX)] for p in folder.iterdir()
                  if p.name.endswith(PRESET_SUFFIX) and p.is_file())


def method_text(name: str) -> str:
    """The TOML text of preset ``name`` (a :class:`ConfigError` naming the presets if unknown)."""
    names = method_names()
    if name not in names:
        raise ConfigError(f"unknown method {name!r}; choose from: {', '.join(names)} (spinemocap methods)")
    return resources.files(__name__).joinpath(name + PRESET_SUFFIX).read_text(encoding="utf-8")


def method_description(name: str) -> str:
    """The first comment line of the preset, without ``#``."""
    for line in method_text(name).splitlines():
        if line.startswith("#"):
            return line.lstrip("#").strip()
    return ""


def method_values(name: str) -> dict[str, Any]:
    """The preset's options as a nested dict (``method`` itself is not among them)."""
    from spinemocap.config import load_config_text

    values = load_config_text(method_text(name), source=f"method {name}")
    values.pop("method", None)
    return values


PLUGIN_OPTIONS = {"tape_detector": "tape_detector_options", "dot_detector": "dot_detector_options"}
"""Options that belong to one plugin: a preset's are dropped when a later layer picks another plugin."""


def merge_layers(*layers: dict[str, Any]) -> dict[str, Any]:
    """Merge option dicts, later layers winning; tables (dicts) merge key by key, recursively.

    A layer that names another ``tape_detector`` or ``dot_detector`` than the merged ones so far
    replaces that plugin's options instead of merging into them (they are that plugin's).
    """
    merged: dict[str, Any] = {}
    for layer in layers:
        for plugin, options in PLUGIN_OPTIONS.items():
            chosen = layer.get(plugin)
            if chosen is not None and plugin in merged and chosen != merged[plugin]:
                merged.pop(options, None)
        merged = _deep_merge(merged, layer)
    return merged


def _deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in top.items():
        if value is None:
            continue
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out
