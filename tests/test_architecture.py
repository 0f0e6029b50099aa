"""The layering rules of docs/architecture.md, checked on the source (AST imports, runtime imports).

* nothing under ``plugins/`` imports ``spinemocap`` except ``spinemocap.api``;
* no module of ``spinemocap/io/`` and not ``pipeline.py`` imports the plugin registry or manager;
* the package's import graph has no cycle (imports inside functions and ``TYPE_CHECKING`` blocks
  excluded: they run after every module has loaded);
* every name ``spinemocap.api`` exports resolves.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "spinemocap"
PLUGINS = ROOT / "plugins"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, *, top_level_only: bool) -> list[tuple[str, int]]:
    """Absolute module names imported by ``path`` (``from a.b import c`` gives ``a.b`` and ``a.b.c``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found: list[tuple[str, int]] = []

    def visit(nodes: list[ast.stmt]) -> None:
        for node in nodes:
            if isinstance(node, ast.Import):
                found.extend((alias.name, node.lineno) for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.append((node.module, node.lineno))
                found.extend((f"{node.module}.{alias.name}", node.lineno) for alias in node.names)
            elif isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
                continue
            elif not top_level_only or isinstance(node, (ast.If, ast.Try, ast.With)):
                for child in ast.iter_child_nodes(node):
                    if isinstance(child, ast.stmt):
                        visit([child])
                if isinstance(node, ast.Try):
                    for handler in node.handlers:
                        visit(handler.body)

    visit(tree.body)
    return found


def _sources(folder: Path) -> list[Path]:
    return sorted(p for p in folder.rglob("*.py") if "build" not in p.parts)


def test_plugins_import_only_the_public_api() -> None:
    offences = [f"{path.relative_to(ROOT)}:{line} imports {name}"
                for path in _sources(PLUGINS) for name, line in _imports(path, top_level_only=False)
                if (name == "spinemocap" or name.startswith("spinemocap.")) and not name.startswith("spinemocap.api")
                and name != "spinemocap.__version__"]
    assert not offences, "plugins must import from spinemocap.api only:\n" + "\n".join(offences)


@pytest.mark.parametrize("module", [*sorted(_sources(PACKAGE / "io")), PACKAGE / "pipeline.py"],
                         ids=lambda p: str(p.relative_to(PACKAGE)))
def test_io_and_pipeline_do_not_reach_the_registry(module: Path) -> None:
    banned = ("spinemocap.plugin.registry", "spinemocap.plugin.manager")
    offences = [f"line {line}: {name}" for name, line in _imports(module, top_level_only=False)
                if name.startswith(banned)]
    assert not offences, f"{module.name} imports the registry (hand it the plugins instead): {offences}"


def _strongly_connected(graph: dict[str, list[str]]) -> list[list[str]]:
    """Tarjan's strongly connected components of size > 1."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def connect(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in graph[node]:
            if nxt not in index:
                connect(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for name in graph:
        if name not in index:
            connect(name)
    return components


def test_no_import_cycles_at_module_level() -> None:
    modules = {_module_name(p): p for p in _sources(PACKAGE)}
    graph = {name: sorted({imp for imp, _ in _imports(path, top_level_only=True) if imp in modules} - {name})
             for name, path in modules.items()}
    cycles = _strongly_connected(graph)
    assert not cycles, "modules importing each other at load time: " + "; ".join(" ↔ ".join(c) for c in cycles)


def test_every_public_name_resolves() -> None:
    from spinemocap import api

    missing = [name for name in api.__all__ if not hasattr(api, name)]
    assert not missing
    with pytest.raises(AttributeError, match="no attribute"):
        api.not_a_name  # noqa: B018


@pytest.mark.render
def test_the_python_recipe_of_the_docs_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """docs/architecture.md's "Track and export from Python", run as written on a rendered capture."""
    from spinemocap.synth import make_capture

    page = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    section = page.split("## Track and export from Python", 1)[1]
    code = section.split("```python", 1)[1].split("```", 1)[0]
    make_capture(tmp_path / "SESSION", n_frames=3, seed=4)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "docs/architecture.md", "exec"), {})
    printed = capsys.readouterr().out
    assert "3 frames, 0 failed" in printed
    mean_mm = float(printed.split("mean ", 1)[1].split(" mm", 1)[0])
    assert mean_mm < 1.0  # the small clean capture tracks to ~0.1 mm
    assert (tmp_path / "session.track.npz").is_file()
    assert (tmp_path / "out.c3d").stat().st_size > 0 and (tmp_path / "out.trc").stat().st_size > 0
