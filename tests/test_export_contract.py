"""The exporter contract, for every exporter the registry knows (docs/writing_an_exporter.md).

Parametrised over ``Registry.load().exporters``, so an exporter registered by a new plugin is
covered without editing this file; an unavailable one is listed as skipped with its reason. Each
exporter writes to a temporary path (a file named with its record's ``suffix``, or a folder when the
suffix is ``""``), accepting ``layout=``; it returns the files it wrote, every one of them exists,
is non-empty and lies at ``out`` (or inside the folder ``out``), nothing else is left behind, and an
unknown option is an ``ExportError``. Every written file whose suffix has a reader here (C3D through
ezc3d, TRC as text, CSV) reads back as the same labelled positions, frame numbers and missing dots.

The per-format details stay in test_export_c3d.py, test_export_trc.py, test_export_opensim.py and
test_export_cli.py.
"""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from spinemocap.errors import ExportError
from spinemocap.export.axes import from_opensim
from spinemocap.layout import kinesio_layout
from spinemocap.plugin.protocols import Exporter
from spinemocap.plugin.registry import Registry
from spinemocap.synth.spine_motion import synthetic_spine_trial
from spinemocap.types import DotStatus, Trajectories

LAYOUT = kinesio_layout(9)
FIRST_FRAME = 37
TOLERANCE_MM = 1e-3  # C3D stores float32 mm; TRC and CSV at least 4 decimals of mm


def _exporter_params() -> list[object]:
    params = []
    for entry in Registry.load().exporters:
        marks = () if entry.available else pytest.mark.skip(reason=f"{entry.record.name}: {entry.unavailable_reason}")
        params.append(pytest.param(entry.record.name, id=entry.record.name, marks=marks))
    return params


EXPORTERS = _exporter_params()


@pytest.fixture(scope="module")
def trajectories() -> Trajectories:
    traj = synthetic_spine_trial(LAYOUT, n_frames=8, missing_fraction=0.1, seed=1).trajectories
    return dataclasses.replace(traj, first_frame=FIRST_FRAME)


# Readers: file → (labels, session frame numbers (T,), positions in world mm (T, D, 3), NaN where missing).
Readback = tuple[list[str], np.ndarray, np.ndarray]


def _read_c3d(path: Path, up_axis: str) -> Readback:
    import ezc3d

    c3d = ezc3d.c3d(str(path))
    point = c3d["parameters"]["POINT"]
    scale = {"mm": 1.0, "m": 1000.0}[point["UNITS"]["value"][0]]
    xyz = c3d["data"]["points"][:3].transpose(2, 1, 0) * scale
    first = c3d["header"]["points"]["first_frame"]
    return list(point["LABELS"]["value"]), first + np.arange(xyz.shape[0]), xyz


def _read_trc(path: Path, up_axis: str) -> Readback:
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[0].startswith("PathFileType\t4\t(X/Y/Z)"), lines[0]
    keys, values = lines[1].split("\t"), lines[2].split("\t")
    header = dict(zip(keys, values, strict=True))
    scale = {"mm": 1.0, "m": 1000.0}[header["Units"]]
    labels = [label for label in lines[3].split("\t")[2:] if label]
    rows = [line.split("\t") for line in lines[5:]]
    assert len(rows) == int(header["NumFrames"]) and len(labels) == int(header["NumMarkers"])
    frames = np.array([int(r[0]) - 1 for r in rows])  # TRC Frame# counts from 1
    xyz = np.array([[float(v) for v in r[2:]] for r in rows]).reshape(len(rows), len(labels), 3)
    return labels, frames, from_opensim(xyz * scale, up_axis)  # TRC holds OpenSim axes (+Y up)


def _read_wide_csv(records: list[dict[str, str]], fields: list[str]) -> Readback:
    """Anipose-style: one row per frame, ``label_x/_y/_z/_error/_ncams`` columns."""
    labels = [name[: -len("_x")] for name in fields if name.endswith("_x")]
    assert fields == ["fnum"] + [f"{lab}_{s}" for lab in labels for s in ("x", "y", "z", "error", "ncams")], fields
    frames = np.array([int(r["fnum"]) for r in records])
    xyz = np.array([[[float(r[f"{lab}_{k}"]) if r[f"{lab}_{k}"] else np.nan for k in "xyz"] for lab in labels]
                    for r in records])
    return labels, frames, xyz


def _read_csv(path: Path, up_axis: str) -> Readback:
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        records = list(reader)
    if reader.fieldnames and reader.fieldnames[0] == "fnum":
        return _read_wide_csv(records, list(reader.fieldnames))
    labels = list(dict.fromkeys(r["label"] for r in records))
    frames = np.array(list(dict.fromkeys(int(r["frame"]) for r in records)))
    assert len(records) == len(labels) * len(frames)
    xyz = np.array([[float(r[k]) if r[k] else np.nan for k in ("x_mm", "y_mm", "z_mm")] for r in records])
    return labels, frames, xyz.reshape(len(frames), len(labels), 3)


READERS: dict[str, Callable[[Path, str], Readback]] = {".c3d": _read_c3d, ".trc": _read_trc, ".csv": _read_csv}


def _export(name: str, traj: Trajectories, tmp_path: Path) -> tuple[Path, list[Path]]:
    record = Registry.load().exporters.get(name)
    exporter = record.factory()
    assert isinstance(exporter, Exporter)
    out = tmp_path / f"out{record.suffix}" if record.suffix else tmp_path / "out"
    written = exporter.export(traj, out, layout=LAYOUT)
    return out, written


@pytest.mark.parametrize("name", EXPORTERS)
def test_exporter_writes_what_it_returns(name: str, trajectories: Trajectories, tmp_path: Path) -> None:
    out, written = _export(name, trajectories, tmp_path)
    assert isinstance(written, list) and written, f"{name}: returned {written!r}, expected the files written"
    assert all(isinstance(p, Path) for p in written), written
    paths = [p.resolve() for p in written]
    assert len(set(paths)) == len(paths), f"{name}: a file listed twice: {written}"
    for path in paths:
        assert path.is_file(), f"{name}: returned {path} but it is not a file"
        assert path.stat().st_size > 0, f"{name}: {path} is empty"
    if Registry.load().exporters.get(name).suffix:
        assert out.resolve() in paths, f"{name}: wrote {written}, not the requested {out}"
    else:
        assert out.is_dir() and all(out.resolve() in p.parents for p in paths), (out, written)
    on_disk = {p.resolve() for p in tmp_path.rglob("*") if p.is_file()}
    assert on_disk == set(paths), f"{name}: files written but not returned (or left over): {on_disk - set(paths)}"


@pytest.mark.parametrize("name", EXPORTERS)
def test_exported_trajectories_read_back(name: str, trajectories: Trajectories, tmp_path: Path) -> None:
    _, written = _export(name, trajectories, tmp_path)
    readable = [p for p in written if p.suffix.lower() in READERS]
    if not readable:
        pytest.skip(f"{name}: no reader here for {sorted({p.suffix for p in written})}")
    present = np.all(np.isfinite(trajectories.positions_m), axis=2) & (trajectories.status != DotStatus.MISSING)
    assert (~present).any() and present.any()  # the sample does have missing dots
    want_mm = trajectories.positions_m * 1000.0
    for path in readable:
        labels, frames, got_mm = READERS[path.suffix.lower()](path, trajectories.up_axis)
        assert labels == list(trajectories.labels), path
        np.testing.assert_array_equal(frames, FIRST_FRAME + np.arange(trajectories.n_frames), err_msg=str(path))
        assert got_mm.shape == want_mm.shape, path
        np.testing.assert_allclose(got_mm[present], want_mm[present], atol=TOLERANCE_MM, err_msg=str(path))
        assert np.isnan(got_mm[~present]).all(), f"{path}: a missing dot has coordinates"


@pytest.mark.parametrize("name", EXPORTERS)
def test_exporter_rejects_unknown_options(name: str, trajectories: Trajectories, tmp_path: Path) -> None:
    record = Registry.load().exporters.get(name)
    with pytest.raises(ExportError):
        record.factory().export(trajectories, tmp_path / f"x{record.suffix}", layout=LAYOUT, colour="red")
    assert not list(tmp_path.iterdir())  # nothing written


def test_wide_csv_has_one_row_per_frame_and_loads_in_pandas(trajectories: Trajectories, tmp_path: Path) -> None:
    """The Anipose-style CSV: one row per frame; pandas (when installed) reads NaN for missing dots."""
    _, written = _export("csv-wide", trajectories, tmp_path)
    with open(written[0], newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    assert len(rows) == 1 + trajectories.n_frames and {len(r) for r in rows} == {1 + 5 * len(trajectories.labels)}
    label = trajectories.labels[0]
    assert rows[0][:6] == ["fnum", f"{label}_x", f"{label}_y", f"{label}_z", f"{label}_error", f"{label}_ncams"]
    pandas = pytest.importorskip("pandas", reason="pandas is not installed; the csv-module reader above checks the file")
    frame = pandas.read_csv(written[0])
    assert len(frame) == trajectories.n_frames and frame["fnum"].tolist() == list(
        FIRST_FRAME + np.arange(trajectories.n_frames))
    missing = trajectories.status[:, 0] == DotStatus.MISSING
    assert frame[f"{label}_x"].isna().to_numpy().tolist() == missing.tolist()
