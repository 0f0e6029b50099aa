"""The foundation commands (``--version``, ``plugins``, ``layouts``) and the CLI's error contract.

Successful runs go through typer's ``CliRunner``. Error handling lives in
:func:`spinemocap.cli.main.run` (what the console script calls), so exit codes and messages are
checked there with ``capsys``, and once through the installed console script itself.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import pytest
from typer.testing import CliRunner

from spinemocap import __version__
from spinemocap.cli.main import app, run
from spinemocap.errors import EXIT_CODES, LayoutError
from spinemocap.plugin.records import KINDS

runner = CliRunner()


@pytest.fixture(autouse=True)
def _clean_env(monkeypatch: pytest.MonkeyPatch) -> None:
    for var in ("SPINEMOCAP_DEBUG", "SPINEMOCAP_DISABLE_PLUGINS", "SPINEMOCAP_LOAD_PLUGINS"):
        monkeypatch.delenv(var, raising=False)


def layout_file(tmp_path: Path, **overrides: object) -> Path:
    doc = {"name": "my-tape", "units": "mm", "dot_diameter": 10, "tape_width": 50,
           "dots": [{"label": "A1", "x": -7.5, "y": 0}, {"label": "A2", "x": 7.5, "y": 0},
                    {"label": "B1", "x": 0, "y": 22}]}
    doc.update(overrides)
    path = tmp_path / "tape.json"
    path.write_text(json.dumps(doc), encoding="utf-8")
    return path


# --- successful commands ------------------------------------------------------------------------------------
def test_version() -> None:
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.output == f"spinemocap {__version__}\n"


def test_plugins_lists_every_kind_with_sources() -> None:
    result = runner.invoke(app, ["plugins"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert [line[:-1] for line in lines if not line.startswith(" ")] == list(KINDS)  # all eight kinds
    assert any(line.split()[:4] == ["kinesio-5cm", "built-in", "(spinemocap_layouts)", "available"] for line in lines)
    assert any(line.split()[:2] == ["anipose-toml", "built-in"] for line in lines)


def test_plugins_shows_and_blocks_the_example_plugin(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("spinemocap_tape_wide",
                        reason="example plugin not installed: pip install -e plugins/examples/spinemocap-tape-wide")
    result = runner.invoke(app, ["plugins"])
    assert result.exit_code == 0
    assert "kinesio-7.5cm-wide" in result.output
    assert "spinemocap-tape-wide 0.1.0 (entry point tape_wide)" in result.output
    monkeypatch.setenv("SPINEMOCAP_DISABLE_PLUGINS", "tape_wide")
    blocked = runner.invoke(app, ["plugins"])
    assert blocked.exit_code == 0 and "kinesio-7.5cm-wide" not in blocked.output


def test_layouts_list() -> None:
    result = runner.invoke(app, ["layouts"])
    assert result.exit_code == 0
    first = [line.split()[0] for line in result.output.splitlines()]
    assert "kinesio-5cm" in first


def test_layouts_show_table_and_counts() -> None:
    result = runner.invoke(app, ["layouts", "kinesio-5cm"])
    assert result.exit_code == 0, result.output
    out = result.output
    assert "{'transverse': 13, 'longitudinal': 32, 'long': 17}" in out
    assert "lp_edges_n_e           65" in out and "lp_neighbour_bounds    [6, 12]" in out
    rows = [line.split() for line in out.splitlines() if line.startswith("R0")]
    assert len(rows) == 22
    assert rows[0] == ["R01L", "1", "-7.50", "0.00"] and rows[-1] == ["R09R", "9", "7.50", "176.00"]


def test_layouts_show_rows_option() -> None:
    result = runner.invoke(app, ["layouts", "kinesio-5cm", "--rows", "5"])
    assert result.exit_code == 0
    assert "dots                   12" in result.output


def test_layouts_png(tmp_path: Path) -> None:
    png = tmp_path / "sub" / "tape.png"
    result = runner.invoke(app, ["layouts", "kinesio-5cm", "--png", str(png)])
    assert result.exit_code == 0, result.output
    assert result.output.rstrip().endswith(f"wrote {png}")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = matplotlib.image.imread(png)
    assert image.shape[0] > image.shape[1] > 100  # a tall picture of a tape
    assert image[..., :3].std() > 0.05  # something was drawn
    assert sorted(p.name for p in png.parent.iterdir()) == ["tape.png"]  # atomic: no leftovers


def test_layouts_show_json_file(tmp_path: Path) -> None:
    result = runner.invoke(app, ["layouts", str(layout_file(tmp_path))])
    assert result.exit_code == 0, result.output
    assert "name                   my-tape" in result.output
    assert "lp_edges_n_e           3" in result.output


# --- errors: one line on stderr and a documented exit code ---------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "code", "message"),
    [
        (["layouts", "kinesio-5cm", "--rows", "4"], EXIT_CODES["LayoutError"],
         "error: kinesio-5cm needs an odd row count ≥ 3 (it starts and ends with a 2-hole row), got 4"),
        (["layouts", "kinesio-9cm"], EXIT_CODES["PluginError"],
         "error: unknown layout 'kinesio-9cm'; choose one of: "),
        (["layouts", "missing.json"], EXIT_CODES["LayoutError"], "error: missing.json: cannot read: "),
        (["layouts", "--rows", "5"], EXIT_CODES["UsageError"], "error: --rows and --png apply when showing one"),
    ],
)
def test_known_errors(argv: list[str], code: int, message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(argv) == code
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.startswith(message), captured.err
    assert captured.err.count("\n") == 1  # one line


def test_bad_layout_file_names_the_file_and_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = layout_file(tmp_path, units="furlong")
    assert run(["layouts", str(path)]) == 5
    assert capsys.readouterr().err == f"error: {path}: unknown units 'furlong'; choose one of: mm, cm, m\n"


def test_unwritable_png_is_an_output_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert run(["layouts", "kinesio-5cm", "--png", str(blocker / "x.png")]) == EXIT_CODES["OutputError"]
    err = capsys.readouterr().err
    assert err.startswith(f"error: {blocker / 'x.png'}: cannot write") and err.count("\n") == 1


def test_click_usage_errors_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["layouts", "--bogus"]) == 2
    assert "No such option: --bogus" in capsys.readouterr().err
    assert run(["no-such-command"]) == 2
    assert run(["layouts", "kinesio-5cm", "--rows", "many"]) == 2


def test_success_returns_zero(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["--version"]) == 0
    assert capsys.readouterr().out == f"spinemocap {__version__}\n"
    assert run(["layouts"]) == 0


def test_debug_shows_the_exception(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SPINEMOCAP_DEBUG", "1")
    with pytest.raises(LayoutError, match="odd row count"):
        run(["layouts", "kinesio-5cm", "--rows", "4"])


def _console_script() -> Path:
    script = Path(sys.executable).with_name("spinemocap")
    if not script.exists():
        pytest.skip(f"console script not installed beside {sys.executable}")
    return script


@pytest.mark.parametrize("debug", [False, True])
def test_console_script_exit_code_and_traceback(debug: bool) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SPINEMOCAP_")}
    if debug:
        env["SPINEMOCAP_DEBUG"] = "1"
    proc = subprocess.run([str(_console_script()), "layouts", "kinesio-5cm", "--rows", "4"],
                          capture_output=True, text=True, env=env, timeout=120, check=False)
    assert proc.stdout == ""
    if debug:
        assert proc.returncode == 1
        assert proc.stderr.startswith("Traceback (most recent call last):")
        assert "spinemocap.errors.LayoutError: kinesio-5cm needs an odd row count" in proc.stderr
    else:
        assert proc.returncode == 5
        assert proc.stderr == ("error: kinesio-5cm needs an odd row count ≥ 3 "
                               "(it starts and ends with a 2-hole row), got 4\n")
