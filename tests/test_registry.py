"""The plugin system: fresh managers, entry points, env vars, the registry's errors.

Third-party plugins are simulated with real modules written to ``tmp_path`` and real
``importlib.metadata.EntryPoint`` objects, swapped in for the installed entry points.
"""

from __future__ import annotations

import importlib.util
import sys
import textwrap
from collections.abc import Iterator
from importlib.metadata import EntryPoint
from pathlib import Path

import pytest

from spinemocap.errors import PluginError
from spinemocap.layout import TapeLayout, kinesio_layout
from spinemocap.plugin import hookspecs
from spinemocap.plugin import manager as plugins
from spinemocap.plugin.hookspecs import hookimpl
from spinemocap.plugin.manager import BUILTIN_PLUGINS, get_plugin_manager
from spinemocap.plugin.records import KINDS, LayoutPlugin, SolverPlugin
from spinemocap.plugin.registry import Registry

PLUGIN_SOURCE = {
    "fake_tapes": """
        from spinemocap.plugin.hookspecs import hookimpl
        from spinemocap.layout import kinesio_layout
        from spinemocap.plugin.records import LayoutPlugin, SolverPlugin

        @hookimpl
        def spinemocap_layouts():
            return [LayoutPlugin("fake-tape", factory=lambda rows=None: kinesio_layout(rows or 3, name="fake-tape"))]

        @hookimpl
        def spinemocap_solvers():
            return [
                SolverPlugin("needs-missing", factory=object, requires=("spinemocap_no_such_module_xyz",)),
                SolverPlugin("fails-check", factory=object, check=lambda: "licence expired"),
            ]
    """,
    "fake_dup": """
        from spinemocap.plugin.hookspecs import hookimpl
        from spinemocap.plugin.records import LayoutPlugin

        @hookimpl
        def spinemocap_layouts():
            return [LayoutPlugin("kinesio-5cm", factory=lambda rows=None: None)]
    """,
    "fake_misspelt": """
        from spinemocap.plugin.hookspecs import hookimpl

        @hookimpl
        def spinemocap_layout():  # misspelt: the hook is spinemocap_layouts
            return []
    """,
    "fake_broken": """
        raise ImportError("this plugin needs libfoo")
    """,
}


@pytest.fixture
def fake_entry_points(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[list[EntryPoint]]:
    """Replace the installed entry points of group ``spinemocap`` with the list this yields."""
    for module, source in PLUGIN_SOURCE.items():
        (tmp_path / f"{module}.py").write_text(textwrap.dedent(source), encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    eps: list[EntryPoint] = []

    def fake(*, group: str) -> list[EntryPoint]:
        assert group == "spinemocap"
        return list(eps)

    monkeypatch.setattr(plugins, "entry_points", fake)
    monkeypatch.delenv("SPINEMOCAP_DISABLE_PLUGINS", raising=False)
    monkeypatch.delenv("SPINEMOCAP_LOAD_PLUGINS", raising=False)
    yield eps
    for module in PLUGIN_SOURCE:
        sys.modules.pop(module, None)


def builtin_names(kind: str) -> list[str]:
    """Names the built-in plugins provide for ``kind`` (other stages add built-ins over time)."""
    return Registry.load(load_entry_points=False).kinds()[kind].names()


def ep(name: str, module: str) -> EntryPoint:
    return EntryPoint(name=name, value=module, group="spinemocap")


# --- built-ins -------------------------------------------------------------------------------------------
def test_builtins_register_every_kind(fake_entry_points: list[EntryPoint]) -> None:
    registry = Registry.load()
    assert tuple(registry.kinds()) == KINDS
    assert len(KINDS) == 8 and len(hookspecs.HOOK_NAMES) == 8
    assert "kinesio-5cm" in registry.layouts and "anipose-toml" in registry.calibration_readers
    entry = registry.layouts.entry("kinesio-5cm")
    assert entry.available and entry.source == "built-in (spinemocap_layouts)"
    layout = registry.layouts.get("kinesio-5cm").factory(rows=None)
    assert isinstance(layout, TapeLayout) and layout.n_dots == 22
    names = registry.loaded.manager.list_name_plugin()
    assert [n for n, _ in names] == list(BUILTIN_PLUGINS)


def test_every_hookspec_is_listed_and_documented() -> None:
    specs = sorted(n for n in dir(hookspecs) if n.startswith("spinemocap_"))
    assert specs == sorted(hookspecs.HOOK_NAMES)
    for name in hookspecs.HOOK_NAMES:
        doc = getattr(hookspecs, name).__doc__ or ""
        assert "Example::" in doc and "@hookimpl" in doc, name


def test_fresh_manager_per_call() -> None:
    first = get_plugin_manager(load_entry_points=False)
    second = get_plugin_manager(load_entry_points=False)
    assert first.manager is not second.manager

    class Extra:
        @hookimpl
        def spinemocap_layouts(self) -> list[LayoutPlugin]:
            return [LayoutPlugin("extra", factory=kinesio_layout)]

    first.manager.register(Extra(), name="extra")
    first.sources["extra"] = "test (extra)"
    assert "extra" in Registry(first).layouts
    assert "extra" not in Registry(second).layouts
    assert "extra" not in Registry.load(load_entry_points=False).layouts


# --- entry points ------------------------------------------------------------------------------------------
def test_entry_point_plugin_is_discovered_with_its_source(fake_entry_points: list[EntryPoint]) -> None:
    fake_entry_points.append(ep("tapes", "fake_tapes"))
    registry = Registry.load()
    entry = registry.layouts.entry("fake-tape")
    assert entry.source == "fake_tapes (entry point tapes)"  # no distribution: the module path
    assert registry.layouts.names() == [*builtin_names("layout"), "fake-tape"]  # built-ins first
    assert registry.layouts.get("fake-tape").factory().n_rows == 3


def test_unknown_name_lists_the_known_ones(fake_entry_points: list[EntryPoint],
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    fake_entry_points.append(ep("tapes", "fake_tapes"))
    registry = Registry.load()
    with pytest.raises(PluginError) as info:
        registry.layouts.get("nope")
    known = ", ".join(sorted([*builtin_names("layout"), "fake-tape"]))
    assert str(info.value) == f"unknown layout 'nope'; choose one of: {known}"
    monkeypatch.setenv("SPINEMOCAP_DISABLE_PLUGINS", ",".join(BUILTIN_PLUGINS))
    with pytest.raises(PluginError, match=r"unknown tape detector 'hsv'; choose one of: \(none registered\)"):
        Registry.load().tape_detectors.get("hsv")


def test_unavailable_plugins_are_listed_with_the_reason(fake_entry_points: list[EntryPoint]) -> None:
    fake_entry_points.append(ep("tapes", "fake_tapes"))
    registry = Registry.load()
    missing = registry.solvers.entry("needs-missing")
    assert not missing.available
    assert missing.unavailable_reason == "missing Python module 'spinemocap_no_such_module_xyz'"
    assert registry.solvers.names() == [*builtin_names("solver"), "needs-missing", "fails-check"]
    assert not {"needs-missing", "fails-check"} & set(registry.solvers.names(available_only=True))
    with pytest.raises(PluginError, match=(r"solver 'needs-missing' from fake_tapes \(entry point tapes\) is "
                                           r"unavailable: missing Python module 'spinemocap_no_such_module_xyz'")):
        registry.solvers.get("needs-missing")
    with pytest.raises(PluginError, match="unavailable: licence expired"):
        registry.solvers.get("fails-check")


def test_missing_optional_dependency_suggests_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "torch" else real_find_spec(name, *a))
    loaded = get_plugin_manager(load_entry_points=False)

    class TorchThing:
        @hookimpl
        def spinemocap_dot_detectors(self) -> list[object]:
            from spinemocap.plugin.records import DotDetectorPlugin

            return [DotDetectorPlugin("cnn", factory=object, requires=("torch",))]

    loaded.manager.register(TorchThing(), name="torch_thing")
    entry = Registry(loaded).dot_detectors.entry("cnn")
    assert entry.unavailable_reason == "missing Python module 'torch' (pip install 'spinemocap[torch]')"


def test_duplicate_names_error_names_both_sources(fake_entry_points: list[EntryPoint]) -> None:
    fake_entry_points.append(ep("dup", "fake_dup"))
    with pytest.raises(PluginError) as info:
        Registry.load()
    assert str(info.value) == ("two layout plugins are named 'kinesio-5cm': built-in (spinemocap_layouts) "
                               "and fake_dup (entry point dup)")


def test_wrong_record_type_and_non_list_result() -> None:
    loaded = get_plugin_manager(load_entry_points=False)

    class Wrong:
        @hookimpl
        def spinemocap_layouts(self) -> list[object]:
            return [SolverPlugin("x", factory=object)]

    loaded.manager.register(Wrong(), name="wrong")
    with pytest.raises(PluginError, match="returned SolverPlugin from spinemocap_layouts; expected LayoutPlugin"):
        Registry(loaded)

    loaded = get_plugin_manager(load_entry_points=False)

    class Single:
        @hookimpl
        def spinemocap_layouts(self) -> object:
            return 42

    loaded.manager.register(Single(), name="single")
    with pytest.raises(PluginError, match="must return a list of records, got int"):
        Registry(loaded)


def test_misspelt_hook_fails_check_pending(fake_entry_points: list[EntryPoint]) -> None:
    fake_entry_points.append(ep("misspelt", "fake_misspelt"))
    with pytest.raises(PluginError, match=r"invalid plugin: .*spinemocap_layout"):
        get_plugin_manager()


def test_broken_plugin_import_names_the_plugin(fake_entry_points: list[EntryPoint]) -> None:
    fake_entry_points.append(ep("broken", "fake_broken"))
    with pytest.raises(PluginError, match=r"plugin 'broken' \(fake_broken\) failed to import: this plugin needs libfoo"):
        get_plugin_manager()


# --- environment variables ---------------------------------------------------------------------------------
def test_disable_plugins_blocks_entry_points_and_builtins(fake_entry_points: list[EntryPoint],
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    fake_entry_points.extend([ep("tapes", "fake_tapes"), ep("dup", "fake_dup"), ep("broken", "fake_broken")])
    monkeypatch.setenv("SPINEMOCAP_DISABLE_PLUGINS", "dup, broken")
    registry = Registry.load()  # the duplicate and the broken plugin are never imported
    assert registry.layouts.names() == [*builtin_names("layout"), "fake-tape"]
    monkeypatch.setenv("SPINEMOCAP_DISABLE_PLUGINS", "dup,broken,tapes,spinemocap_layouts")
    registry = Registry.load()
    assert "kinesio-5cm" not in registry.layouts and "fake-tape" not in registry.layouts
    assert "anipose-toml" in registry.calibration_readers
    assert not registry.loaded.manager.has_plugin("spinemocap_layouts")


def test_load_plugins_allows_only_the_named_entry_points(fake_entry_points: list[EntryPoint],
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    fake_entry_points.extend([ep("tapes", "fake_tapes"), ep("dup", "fake_dup")])
    monkeypatch.setenv("SPINEMOCAP_LOAD_PLUGINS", "tapes")
    assert Registry.load().layouts.names() == [*builtin_names("layout"), "fake-tape"]
    monkeypatch.setenv("SPINEMOCAP_LOAD_PLUGINS", "")  # empty: no third-party plugins, built-ins only
    assert Registry.load().layouts.names() == builtin_names("layout")
    monkeypatch.setenv("SPINEMOCAP_LOAD_PLUGINS", "tapes")
    monkeypatch.setenv("SPINEMOCAP_DISABLE_PLUGINS", "tapes")  # disabling wins
    assert Registry.load().layouts.names() == builtin_names("layout")


def test_load_entry_points_false_ignores_installed_plugins(fake_entry_points: list[EntryPoint]) -> None:
    fake_entry_points.append(ep("dup", "fake_dup"))
    assert Registry.load(load_entry_points=False).layouts.names() == builtin_names("layout")


def test_entry_point_to_an_already_registered_module(fake_entry_points: list[EntryPoint]) -> None:
    fake_entry_points.append(ep("again", "spinemocap_layouts.plugin"))
    with pytest.raises(PluginError, match=r"plugin 'again' \(spinemocap_layouts.plugin\) cannot be registered"):
        get_plugin_manager()
