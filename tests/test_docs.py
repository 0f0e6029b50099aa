"""The docs say what the code does: hooks, exit codes, commands, layout counts; mkdocs builds."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from spinemocap.errors import EXIT_CODES
from spinemocap.layout import EDGE_KINDS, kinesio_layout
from spinemocap.plugin.hookspecs import HOOK_NAMES

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def sections(path: Path) -> dict[str, str]:
    """Heading text → the text up to the next heading of the same or a higher level."""
    text = path.read_text(encoding="utf-8")
    headings = list(re.finditer(r"^(#+) (.+)$", text, re.M))
    out = {}
    for i, match in enumerate(headings):
        level = len(match.group(1))
        end = next((h.start() for h in headings[i + 1:] if len(h.group(1)) <= level), len(text))
        out[match.group(2).strip()] = text[match.end():end]
    return out


def table_rows(text: str) -> list[list[str]]:
    """Cells of the markdown table rows in ``text`` (header and rule excluded)."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in text.splitlines()
            if line.strip().startswith("|")]
    return [r for r in rows[2:] if r]


# --- plugins.md: one heading per hook, each with an example ---------------------------------------------------
@pytest.mark.parametrize("hook", HOOK_NAMES)
def test_every_hook_has_a_heading_with_an_example(hook: str) -> None:
    found = sections(DOCS / "plugins.md")
    assert hook in found, f"docs/plugins.md needs a heading '### {hook}'"
    body = found[hook]
    assert "```python" in body and "@hookimpl" in body and f"def {hook}():" in body, (
        f"docs/plugins.md, section {hook}: add a ```python example with @hookimpl def {hook}():"
    )


def test_no_heading_for_a_hook_that_does_not_exist() -> None:
    documented = [h for h in sections(DOCS / "plugins.md") if h.startswith("spinemocap_")]
    assert sorted(documented) == sorted(HOOK_NAMES)


# --- cli.md: exit codes and commands ---------------------------------------------------------------------------
def test_exit_code_table_matches_errors() -> None:
    body = sections(DOCS / "cli.md")["Errors and exit codes"]
    table = {row[0].strip("`"): int(row[1]) for row in table_rows(body) if row[0].startswith("`")}
    assert table == EXIT_CODES


def test_every_command_is_documented() -> None:
    import typer.main

    from spinemocap.cli.main import app

    group = typer.main.get_command(app)
    commands = sorted(group.commands)  # type: ignore[attr-defined]
    assert {"plugins", "layouts"} <= set(commands)
    text = "\n".join(p.read_text(encoding="utf-8") for p in DOCS.glob("**/*.md"))
    missing = [c for c in commands if f"spinemocap {c}" not in text]
    assert not missing, f"commands not mentioned as 'spinemocap <command>' in docs/: {missing}"


# --- layouts.md: the counts table is the code's ------------------------------------------------------------------
def test_layout_counts_table_matches_the_code() -> None:
    body = sections(DOCS / "layouts.md")["Derived counts of `kinesio-5cm`"]
    rows = table_rows(body)
    assert [int(r[0].strip("*")) for r in rows] == [3, 5, 7, 9, 11]
    for row in rows:
        cells = [c.strip("*") for c in row]
        tape = kinesio_layout(int(cells[0]))
        kinds = [len(tape.edges_of_kind(k)) for k in EDGE_KINDS]
        lo, hi = tape.lp_neighbour_bounds
        assert cells[1:] == [str(tape.n_dots), *map(str, kinds), str(tape.n_e), str(tape.paper_n_e()),
                             f"{lo}..{hi}"], row


# --- mkdocs ---------------------------------------------------------------------------------------------------------
def test_mkdocs_nav_points_at_existing_pages() -> None:
    text = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    pages = re.findall(r"^\s+- [^:]+: (\S+\.md)\s*$", text, re.M)
    assert "index.md" in pages and "plugins.md" in pages
    assert [p for p in pages if not (DOCS / p).is_file()] == []


def test_mkdocs_builds_strict(tmp_path: Path) -> None:
    pytest.importorskip("mkdocs", reason="mkdocs not installed (pip install 'spinemocap[dev]')")
    mkdocs = shutil.which("mkdocs", path=str(Path(sys.executable).parent)) or shutil.which("mkdocs")
    command = [mkdocs] if mkdocs else [sys.executable, "-m", "mkdocs"]
    proc = subprocess.run([*command, "build", "--strict", "-f", str(ROOT / "mkdocs.yml"), "-d", str(tmp_path / "site")],
                          capture_output=True, text=True, timeout=300, check=False, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
