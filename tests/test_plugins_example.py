"""The separately installable example plugin ``plugins/examples/spinemocap-tape-wide``.

It must be installed (``pip install -e plugins/examples/spinemocap-tape-wide``) for these tests
to run; without it they skip, saying so.
"""

from __future__ import annotations

from importlib.metadata import Distribution, PackageNotFoundError, distribution, entry_points

import numpy as np
import pytest

from spinemocap.errors import LayoutError, PluginError
from spinemocap.io.layout_file import resolve_layout
from spinemocap.layout import EDGE_KINDS
from spinemocap.plugin.registry import Registry

DIST: Distribution | None
try:
    DIST = distribution("spinemocap-tape-wide")
except PackageNotFoundError:
    DIST = None

pytestmark = pytest.mark.skipif(
    DIST is None,
    reason="example plugin not installed: pip install -e plugins/examples/spinemocap-tape-wide",
)
NAME = "kinesio-7.5cm-wide"


@pytest.fixture(autouse=True)
def _no_plugin_env(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SPINEMOCAP_DISABLE_PLUGINS", raising=False)
    monkeypatch.delenv("SPINEMOCAP_LOAD_PLUGINS", raising=False)


def test_declares_an_entry_point_in_group_spinemocap() -> None:
    eps = [e for e in entry_points(group="spinemocap") if e.name == "tape_wide"]
    assert len(eps) == 1 and eps[0].value == "spinemocap_tape_wide.plugin"
    assert eps[0].dist is not None and eps[0].dist.name == "spinemocap-tape-wide"


def test_discovered_through_the_entry_point_with_its_source() -> None:
    registry = Registry.load()
    entry = registry.layouts.entry(NAME)
    assert DIST is not None
    assert entry.source == f"spinemocap-tape-wide {DIST.version} (entry point tape_wide)"
    assert entry.available
    assert registry.layouts.names()[0] == "kinesio-5cm"  # built-ins first
    assert NAME not in Registry.load(load_entry_points=False).layouts


def test_usable_by_name() -> None:
    tape = resolve_layout(NAME, layouts=Registry.load().layouts)
    assert tape.tape_width_mm == 75.0 and tape.n_rows == 9 and tape.n_dots == 31
    assert tape.row_counts() == (3, 4, 3, 4, 3, 4, 3, 4, 3)
    assert tape.labels[:7] == ("R01A", "R01B", "R01C", "R02A", "R02B", "R02C", "R02D")
    counts = {kind: len(tape.edges_of_kind(kind)) for kind in EDGE_KINDS}
    # 5 rows × 2 + 4 rows × 3; 8 row pairs × 6 nearest pairs; long: 4 × 3 + 3 × 4.
    assert counts == {"transverse": 22, "longitudinal": 48, "long": 24}
    np.testing.assert_allclose(tape.xy_mm[tape.index("R02A")], [-22.5, 22.0])
    small = resolve_layout(NAME, rows=5, layouts=Registry.load().layouts)
    assert small.n_dots == 3 * 3 + 2 * 4
    with pytest.raises(LayoutError, match="odd row count"):
        resolve_layout(NAME, rows=4, layouts=Registry.load().layouts)


def test_blocked_by_disable_plugins(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SPINEMOCAP_DISABLE_PLUGINS", "tape_wide")
    registry = Registry.load()
    assert NAME not in registry.layouts
    assert not registry.loaded.manager.has_plugin("tape_wide")
    with pytest.raises(PluginError, match=f"unknown layout '{NAME}'; choose one of: kinesio-5cm"):
        resolve_layout(NAME, layouts=registry.layouts)


def test_not_loaded_when_load_plugins_names_others(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SPINEMOCAP_LOAD_PLUGINS", "something_else")
    assert NAME not in Registry.load().layouts
    monkeypatch.setenv("SPINEMOCAP_LOAD_PLUGINS", "tape_wide")
    assert NAME in Registry.load().layouts
