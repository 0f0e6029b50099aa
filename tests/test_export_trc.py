"""TRC export, read back by OpenSim's own TRC reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spinemocap.errors import ExportError
from spinemocap.export.axes import to_opensim
from spinemocap.export.opensim.util import import_opensim
from spinemocap.export.trc import write_trc
from spinemocap.layout import kinesio_layout
from spinemocap.types import DotStatus, Trajectories

osim = pytest.importorskip("opensim")
import_opensim()  # drops OpenSim's default opensim.log file sink in the working directory


def sample(n_frames: int = 25, first_frame: int = 40, up_axis: str = "z") -> Trajectories:
    layout = kinesio_layout(5)
    d = layout.n_dots
    rng = np.random.default_rng(3)
    positions = rng.normal(0, 0.3, (n_frames, d, 3)) + np.array([0.0, 2.5, 1.0])
    status = np.full((n_frames, d), DotStatus.MEASURED, np.int8)
    status[3, 1] = DotStatus.MISSING
    status[7, :] = DotStatus.MISSING  # a whole frame missing
    positions[status == DotStatus.MISSING] = np.nan
    return Trajectories(layout.labels, positions, status, np.ones((n_frames, d), np.int16), np.ones((n_frames, d)),
                        100.0, first_frame=first_frame, up_axis=up_axis)


def table_points(table: object) -> np.ndarray:
    rows = [table.getRowAtIndex(i) for i in range(table.getNumRows())]  # type: ignore[attr-defined]
    return np.array([[row[j].to_numpy() for j in range(row.size())] for row in rows])


@pytest.mark.parametrize("units,scale", [("mm", 1000.0), ("m", 1.0)])
def test_opensim_reads_it_back(tmp_path: Path, units: str, scale: float) -> None:
    traj = sample()
    path = write_trc(traj, tmp_path / "m.trc", units=units)  # type: ignore[arg-type]
    table = osim.TimeSeriesTableVec3(str(path))
    assert list(table.getColumnLabels()) == list(traj.labels)
    assert table.getNumRows() == traj.n_frames
    np.testing.assert_allclose(np.array(table.getIndependentColumn()), traj.times_s, atol=1e-6)
    assert table.getTableMetaDataAsString("Units") == units
    assert float(table.getTableMetaDataAsString("DataRate")) == 100.0
    got = table_points(table)
    want = to_opensim(traj.positions_m, "z") * scale
    present = traj.status != DotStatus.MISSING
    np.testing.assert_allclose(got[present], want[present], atol=1e-4 if units == "mm" else 1e-7)
    assert np.isnan(got[3, 1]).all() and np.isnan(got[7]).all()
    markers = osim.MarkerData(str(path))
    assert markers.getNumFrames() == traj.n_frames
    assert markers.getUnits().getAbbreviation() == units


def test_header_exactly_as_opensim_wants_it(tmp_path: Path) -> None:
    traj = sample()
    text = write_trc(traj, tmp_path / "h.trc").read_text(encoding="utf-8")
    lines = text.split("\n")
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\th.trc"
    assert lines[1].split("\t") == ["DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
                                    "OrigDataStartFrame", "OrigNumFrames"]
    assert lines[2].split("\t") == ["100", "100", "25", "12", "mm", "100", "41", "25"]
    assert lines[3].startswith("Frame#\tTime\tR01L\t\t\tR01R\t\t\t")
    assert lines[4].split("\t")[:5] == ["", "", "X1", "Y1", "Z1"] and lines[4].endswith("Z12")
    assert "" not in lines[:-1]  # no blank lines anywhere (the file ends with one newline)
    first = lines[5].split("\t")
    assert first[0] == "41" and float(first[1]) == pytest.approx(0.4)  # Frame# = session frame + 1
    assert len(first) == 2 + 3 * 12
    assert lines[5 + 3].split("\t")[5:8] == ["NaN", "NaN", "NaN"]  # frame 3, dot R01R


def test_axes_and_errors(tmp_path: Path) -> None:
    traj = sample(up_axis="y")
    table = osim.TimeSeriesTableVec3(str(write_trc(traj, tmp_path / "y.trc", units="m")))
    present = traj.status != DotStatus.MISSING
    np.testing.assert_allclose(table_points(table)[present], traj.positions_m[present], atol=1e-7)  # Y up: unchanged
    raw = osim.TimeSeriesTableVec3(str(write_trc(sample(), tmp_path / "raw.trc", units="m", opensim_axes=False)))
    np.testing.assert_allclose(table_points(raw)[present], sample().positions_m[present], atol=1e-7)
    with pytest.raises(ExportError, match="units"):
        write_trc(traj, tmp_path / "bad.trc", units="cm")  # type: ignore[arg-type]


