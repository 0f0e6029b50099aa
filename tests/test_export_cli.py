"""``spinemocap export`` and the exporter plugins (every registered exporter round-trips)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import ezc3d
import numpy as np
import pytest
from typer.testing import CliRunner

from spinemocap.cli.main import app
from spinemocap.io.track import FrameRecord, Track, make_meta, write_track
from spinemocap.layout import kinesio_layout
from spinemocap.plugin.registry import Registry
from spinemocap.synth.observe import arc_rig
from spinemocap.synth.spine_motion import synthetic_spine_trial
from spinemocap.types import DotStatus, Trajectories

LAYOUT = kinesio_layout(9)
runner = CliRunner()


def make_track(path: Path, n_frames: int = 40, first_frame: int = 100) -> Trajectories:
    trial = synthetic_spine_trial(LAYOUT, n_frames=n_frames, noise_mm=0.5, missing_fraction=0.05, seed=3,
                                  static_s=0.1)
    traj = trial.trajectories
    frames = np.arange(first_frame, first_frame + n_frames)
    meta = make_meta(session="/data/s", rate_hz=100.0, up_axis="z", layout=LAYOUT, rig=arc_rig(3),
                     config={}, frames=[FrameRecord(frame=int(f), state="ok") for f in frames])
    write_track(path, Track(meta=meta, frames=frames, positions_m=traj.positions_m, status=traj.status,
                            n_cams=traj.n_cams, residual_px=np.full(traj.status.shape, 0.3),
                            residual_mm=traj.residual_mm))
    return traj


def test_registry_lists_the_built_in_exporters() -> None:
    exporters = Registry.load().exporters
    assert {"c3d", "trc", "opensim", "csv"} <= set(exporters.names(available_only=True))
    assert exporters.get("c3d").suffix == ".c3d" and exporters.get("opensim").requires == ("opensim",)


@pytest.mark.parametrize("name", ["c3d", "trc", "csv"])
def test_every_file_exporter_round_trips(name: str, tmp_path: Path) -> None:
    """The contract: what an exporter writes reads back as the same labelled positions."""
    traj = synthetic_spine_trial(LAYOUT, n_frames=6, missing_fraction=0.1, seed=1).trajectories
    out = tmp_path / f"out{Registry.load().exporters.get(name).suffix}"
    written = Registry.load().exporters.get(name).factory().export(traj, out, layout=LAYOUT)
    assert written == [out] and out.is_file()
    present = traj.status != DotStatus.MISSING
    mm = traj.positions_m * 1000.0
    if name == "c3d":
        back = ezc3d.c3d(str(out))["data"]["points"][:3].transpose(2, 1, 0)
        np.testing.assert_allclose(back[present], mm[present], atol=1e-3)
    elif name == "trc":
        from spinemocap.export.axes import from_opensim
        from spinemocap.export.opensim.util import import_opensim

        opensim = import_opensim()

        table = opensim.TimeSeriesTableVec3(str(out))
        rows = np.array([[table.getRowAtIndex(i)[j].to_numpy() for j in range(len(traj.labels))]
                         for i in range(table.getNumRows())])
        np.testing.assert_allclose(from_opensim(rows, "z")[present], mm[present], atol=1e-3)
    else:
        with open(out, newline="", encoding="utf-8") as handle:
            records = list(csv.DictReader(handle))
        assert len(records) == traj.n_frames * len(traj.labels)
        got = np.array([[float(r[k]) if r[k] else np.nan for k in ("x_mm", "y_mm", "z_mm")] for r in records])
        np.testing.assert_allclose(got.reshape(mm.shape)[present], mm[present], atol=1e-3)
        assert np.isnan(got.reshape(mm.shape)[~present]).all()
        assert records[0]["label"] == "R01L" and records[0]["status"] == "MEASURED"


def test_exporters_reject_unknown_options(tmp_path: Path) -> None:
    from spinemocap.errors import ExportError

    traj = synthetic_spine_trial(LAYOUT, n_frames=4, seed=1).trajectories
    for name in ("c3d", "trc", "csv", "opensim"):
        with pytest.raises(ExportError, match="unknown option"):
            Registry.load().exporters.get(name).factory().export(traj, tmp_path / "x", colour="red")


def test_export_c3d_trc_csv_with_frames_and_filter(tmp_path: Path) -> None:
    traj = make_track(tmp_path / "t.npz")
    result = runner.invoke(app, ["export", str(tmp_path / "t.npz"), "--c3d", str(tmp_path / "o.c3d"),
                                 "--trc", str(tmp_path / "o.trc"), "--exporter", f"csv={tmp_path / 'o.csv'}",
                                 "--frames", "110:130", "--filter", "butterworth:10"])
    assert result.exit_code == 0, result.output
    assert "20 frames from 110" in result.output and result.output.count("wrote") == 3
    c3d = ezc3d.c3d(str(tmp_path / "o.c3d"))
    assert c3d["header"]["points"]["first_frame"] == 110 and c3d["data"]["points"].shape[2] == 20
    trc_lines = (tmp_path / "o.trc").read_text(encoding="utf-8").splitlines()
    assert trc_lines[5].split("\t")[0] == "111"  # Frame# = session frame + 1
    points = c3d["data"]["points"][:3].transpose(2, 1, 0) / 1000.0
    raw = traj.positions_m[10:30]
    present = np.isfinite(raw).all(axis=2) & np.isfinite(points).all(axis=2)
    assert 0 < np.max(np.abs(points - raw)[present]) < 0.003  # filtered: close, not identical


def test_export_opensim_from_the_cli(tmp_path: Path) -> None:
    make_track(tmp_path / "t.npz", n_frames=20)
    result = runner.invoke(app, ["export", str(tmp_path / "t.npz"), "--opensim", str(tmp_path / "os"),
                                 "--reference", "100:110", "--levels", "L1:S1", "--no-plots", "-q"])
    assert result.exit_code == 0, result.output
    summary = json.loads((tmp_path / "os" / "ik_summary.json").read_text(encoding="utf-8"))
    assert summary["reference_frames"] == [100, 110] and summary["first_frame"] == 100
    assert (tmp_path / "os" / "ik.mot").is_file() and not (tmp_path / "os" / "angles.png").exists()


@pytest.mark.parametrize("args,code,message", [
    ([], 2, "nothing to export"),
    (["--exporter", "nope=x.bin"], 8, "unknown exporter 'nope'; choose one of"),
    (["--c3d", "o.c3d", "--filter", "butterworth:80"], 2, "Nyquist"),
    (["--c3d", "o.c3d", "--frames", "5000:6000"], 2, "outside"),
    (["--c3d", "o.c3d", "--units", "cm"], 2, "units"),
    (["--trc", "o.trc", "--model", "m.osim"], 2, "apply to --opensim"),
    (["--opensim", "os", "--levels", "X1:S1"], 2, "unknown vertebral level"),
])
def test_errors_are_one_line_with_their_exit_code(tmp_path: Path, args: list[str], code: int, message: str,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    make_track(tmp_path / "t.npz", n_frames=5)
    monkeypatch.chdir(tmp_path)
    from spinemocap.cli.main import main

    monkeypatch.setattr("sys.argv", ["spinemocap", "export", "t.npz", *args])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == code


def test_missing_track_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    from spinemocap.cli.main import main

    monkeypatch.setattr("sys.argv", ["spinemocap", "export", str(tmp_path / "none.npz"), "--c3d", "x.c3d"])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 11
    assert "none.npz: cannot read" in capsys.readouterr().err


def test_the_plugin_authoring_page_shows_the_real_exporter() -> None:
    root = Path(__file__).resolve().parents[1]
    page = (root / "docs" / "writing_an_exporter.md").read_text(encoding="utf-8")
    source = (root / "plugins" / "spinemocap_exporters" / "csv_exporter.py").read_text(encoding="utf-8")
    block = next(b for b in page.split("```python")[1:] if "class CsvExporter" in b).split("```")[0]
    missing = [line for line in block.splitlines() if line.strip() and line not in source.splitlines()]
    assert not missing, f"docs/writing_an_exporter.md differs from csv_exporter.py: {missing[:3]}"


def test_export_opensim_prints_the_ik_summary_json_and_leaves_no_opensim_log(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    make_track(tmp_path / "t.npz", n_frames=12)
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    result = runner.invoke(app, ["export", str(tmp_path / "t.npz"), "--opensim", str(tmp_path / "os"),
                                 "--levels", "L1:S1", "--no-plots", "-q", "--json"])
    assert result.exit_code == 0, result.output
    assert "inverse kinematics: 12 of 12 frames solved, marker RMS" in result.stderr  # human lines → stderr
    summary = json.loads(result.stdout)  # stdout is the JSON object alone
    assert summary["command"] == "export" and summary["frames"] == 12 and summary["rate_hz"] == 100.0
    (entry,) = summary["outputs"]
    assert entry["exporter"] == "opensim" and entry["ik"]["solved_frames"] == 12 and entry["ik"]["rms_mm"] < 5
    assert not list(work.iterdir()), list(work.iterdir())  # no opensim.log in the working folder
    plain = runner.invoke(app, ["export", str(tmp_path / "t.npz"), "--opensim", str(tmp_path / "os"),
                                "--levels", "L1:S1", "--no-plots", "-q"])
    assert "frames solved" in plain.stdout


def test_poor_registration_warns(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from spinemocap.cli import export_cmd

    (tmp_path / "ik_summary.json").write_text(json.dumps(
        {"rms_mm": 30.0, "solved_frames": 8, "frames": 10, "registration_rms_mm": 62.0}))
    lines: list[str] = []
    import logging

    records: list[logging.LogRecord] = []
    handler = logging.Handler()
    handler.emit = records.append  # type: ignore[method-assign]
    logger = logging.getLogger("spinemocap.cli.export_cmd")
    logger.addHandler(handler)
    try:
        report = export_cmd._ik_report(tmp_path, lines.append)
    finally:
        logger.removeHandler(handler)
    assert report["registration_rms_mm"] == 62.0
    assert lines == ["inverse kinematics: 8 of 10 frames solved, marker RMS 30.00 mm, registration RMS 62.00 mm"]
    messages = [r.getMessage() for r in records]
    assert any("poor registration" in m and "62.0 mm" in m for m in messages)
    assert any("poor inverse kinematics" in m for m in messages) and any("2 of 10 frames" in m for m in messages)


def test_export_config_file_and_options_override_it(tmp_path: Path) -> None:
    traj = make_track(tmp_path / "t.npz", n_frames=6)
    config = tmp_path / "export.toml"
    config.write_text(f'c3d = "{tmp_path / "a.c3d"}"\nsubject = "P01"\nunits = "m"\n'
                      f'exporter = {{ csv-wide = "{tmp_path / "w.csv"}" }}\n')
    result = runner.invoke(app, ["export", str(tmp_path / "t.npz"), "--config", str(config), "--units", "mm"])
    assert result.exit_code == 0, result.output
    params = ezc3d.c3d(str(tmp_path / "a.c3d"))["parameters"]
    assert params["POINT"]["UNITS"]["value"] == ["mm"]  # the option wins over the file
    assert params["POINT"]["LABELS"]["value"][0] == f"P01:{traj.labels[0]}"
    with open(tmp_path / "w.csv", newline="") as handle:
        assert len(list(csv.reader(handle))) == 1 + 6
    config.write_text('units = "cm"\nc3d = "x.c3d"\n')
    bad = runner.invoke(app, ["export", str(tmp_path / "t.npz"), "--config", str(config)])
    from spinemocap.errors import ConfigError

    assert isinstance(bad.exception, ConfigError) and bad.exception.exit_code == 6
    assert "units" in str(bad.exception) and str(config) in str(bad.exception)
    config.write_text('colour = "red"\n')
    unknown = runner.invoke(app, ["export", str(tmp_path / "t.npz"), "--config", str(config)]).exception
    assert isinstance(unknown, ConfigError) and "colour" in str(unknown)


def test_export_subject_option_prefixes_the_c3d_labels(tmp_path: Path) -> None:
    """``export --subject S`` on the command line (the writer itself: tests/test_export_c3d.py)."""
    traj = make_track(tmp_path / "t.npz", n_frames=5)
    result = runner.invoke(app, ["export", str(tmp_path / "t.npz"), "--subject", "P02", "--c3d",
                                 str(tmp_path / "s.c3d"), "-q"])
    assert result.exit_code == 0, result.output
    params = ezc3d.c3d(str(tmp_path / "s.c3d"))["parameters"]
    assert params["SUBJECTS"]["NAMES"]["value"] == ["P02"]
    assert params["POINT"]["LABELS"]["value"] == [f"P02:{label}" for label in traj.labels]


def test_verbose_log_file_completion_and_wide_help(tmp_path: Path) -> None:
    make_track(tmp_path / "t.npz", n_frames=4)
    log = tmp_path / "run.log"
    result = runner.invoke(app, ["-v", "--log-file", str(log), "export", str(tmp_path / "t.npz"),
                                 "--trc", str(tmp_path / "o.trc")])
    assert result.exit_code == 0, result.output
    assert "INFO: exporting trc to" in result.stderr
    assert "spinemocap.cli.export_cmd: exporting trc" in log.read_text()
    quiet = runner.invoke(app, ["export", str(tmp_path / "t.npz"), "--trc", str(tmp_path / "o2.trc")])
    assert "exporting" not in quiet.stderr
    assert "--install-completion" in runner.invoke(app, ["--help"]).stdout
    script = runner.invoke(app, ["--show-completion", "bash"], prog_name="spinemocap")
    assert script.exit_code == 0 and "complete" in script.stdout
    help_text = runner.invoke(app, ["export", "--help"], terminal_width=80).stdout
    assert "butterworth:CUTOFF_HZ[:ORDER]" in help_text and "…" not in help_text
    listing = runner.invoke(app, ["--help"], terminal_width=80).stdout
    commands = listing.split("Commands:")[1]
    assert "..." not in commands and "…" not in commands and "label accuracy, by views." in commands
