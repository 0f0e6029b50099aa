"""C3D export: read back with ezc3d and with the independent ``c3d`` package; compare with a lab file."""

from __future__ import annotations

import struct
from pathlib import Path

import c3d
import ezc3d
import numpy as np
import pytest

from spinemocap.errors import ExportError
from spinemocap.export.c3d import RESIDUAL_LSB_MM, residual_words, write_c3d
from spinemocap.layout import TapeLayout, kinesio_layout
from spinemocap.types import DotStatus, Trajectories

ROOT = Path(__file__).resolve().parents[1]
LAB_FILE = ROOT / ".." / "shared" / "data" / "c3d" / "opensimcore_walking2.c3d"


def sample(n_frames: int = 30, first_frame: int = 12, rows: int = 9) -> tuple[Trajectories, TapeLayout]:
    layout = kinesio_layout(rows)
    d = layout.n_dots
    rng = np.random.default_rng(7)
    positions = rng.normal(0.0, 0.2, (n_frames, d, 3)) + np.array([0.1, 2.0, 1.1])
    status = np.full((n_frames, d), DotStatus.MEASURED, np.int8)
    status[2, 3] = DotStatus.MISSING
    status[4, 5] = DotStatus.INFERRED_ONE_VIEW
    status[5, 6] = DotStatus.INFERRED_MODEL
    status[6, 7] = DotStatus.GAP_FILLED
    positions[2, 3] = np.nan
    residual = rng.uniform(0.05, 3.0, (n_frames, d))
    residual[8, 0] = np.nan  # measured but unknown residual
    residual[9, 0] = 40.0  # beyond what C3D can hold
    n_cams = rng.integers(2, 6, (n_frames, d)).astype(np.int16)
    n_cams[status != DotStatus.MEASURED] = 1
    return Trajectories(layout.labels, positions, status, n_cams, residual, 120.0, first_frame=first_frame), layout


def read_with_c3d_package(path: Path) -> tuple[c3d.Reader, np.ndarray, np.ndarray]:
    with open(path, "rb") as handle:
        reader = c3d.Reader(handle)
        frames = list(reader.read_frames())
    points = np.array([p for _, p, _ in frames])  # (T, D, 5): x, y, z, residual, camera byte
    analog = np.array([a for _, _, a in frames])  # (T, A, 1)
    return reader, points, analog


def test_round_trip_with_ezc3d_and_c3d_package(tmp_path: Path) -> None:
    traj, layout = sample()
    path = write_c3d(traj, tmp_path / "out.c3d", layout=layout)
    assert not list(tmp_path.glob("*.part*"))
    expected_mm = traj.positions_m * 1000.0

    ez = ezc3d.c3d(str(path))
    assert ez["parameters"]["POINT"]["LABELS"]["value"] == list(traj.labels)
    assert ez["parameters"]["POINT"]["UNITS"]["value"] == ["mm"]
    assert ez["parameters"]["POINT"]["RATE"]["value"][0] == 120.0
    assert ez["header"]["points"]["first_frame"] == 12
    assert ez["parameters"]["POINT"]["DESCRIPTIONS"]["value"][:3] == ["row 1 column L", "row 1 column R",
                                                                      "row 2 column L"]
    ez_points = ez["data"]["points"][:3].transpose(2, 1, 0)
    present = traj.status != DotStatus.MISSING
    np.testing.assert_allclose(ez_points[present], expected_mm[present], atol=1e-3)  # float32 mm
    assert np.isnan(ez_points[2, 3]).all()
    ez_analog = ez["data"]["analogs"][0]  # (2D, T)
    d = len(traj.labels)
    np.testing.assert_array_equal(ez_analog[:d].T, traj.status)
    np.testing.assert_array_equal(ez_analog[d:].T, traj.n_cams)

    reader, points, analog = read_with_c3d_package(path)
    assert reader.first_frame == 13 and reader.last_frame == 42  # 1-based C3D frames = session frame + 1
    assert reader.point_rate == 120.0 and reader.point_scale == pytest.approx(-RESIDUAL_LSB_MM)
    assert [s.strip() for s in reader.point_labels] == list(traj.labels)
    np.testing.assert_allclose(points[present][:, :3], expected_mm[present], atol=1e-3)
    np.testing.assert_allclose(points[present][:, :3], ez_points[present], atol=1e-6)  # the two readers agree
    np.testing.assert_array_equal(analog[:, :d, 0], traj.status)
    # the C3D residual convention, read the standard way
    residual = points[:, :, 3]
    assert residual[2, 3] == -1.0
    assert residual[4, 5] == 0.0 and residual[5, 6] == 0.0 and residual[6, 7] == 0.0
    measured = (traj.status == DotStatus.MEASURED) & np.isfinite(traj.residual_mm) & (traj.residual_mm < 25)
    np.testing.assert_allclose(residual[measured], np.clip(np.round(traj.residual_mm[measured] / 0.1), 1, 255) * 0.1,
                               atol=1e-5)
    assert residual[8, 0] == pytest.approx(0.1) and residual[9, 0] == pytest.approx(25.5)
    assert np.all(residual[traj.status == DotStatus.MEASURED] > 0)


def test_fourth_word_is_the_standard_one(tmp_path: Path) -> None:
    traj, layout = sample(n_frames=12)
    path = write_c3d(traj, tmp_path / "w.c3d", layout=layout, status_channels=False)
    raw = path.read_bytes()
    start = (struct.unpack_from("<H", raw, 16)[0] - 1) * 512
    d = len(traj.labels)
    words = np.frombuffer(raw, "<f4", 12 * 4 * d, start).reshape(12, d, 4)[:, :, 3]
    np.testing.assert_array_equal(words, residual_words(traj).astype(np.float32))
    assert struct.unpack_from("<f", raw, 12)[0] == pytest.approx(-0.1)  # header scale = POINT:SCALE


@pytest.mark.skipif(not LAB_FILE.is_file(), reason=f"the lab C3D is not beside the checkout: {LAB_FILE}")
def test_parameter_groups_resemble_a_lab_file(tmp_path: Path) -> None:
    traj, layout = sample(n_frames=12)
    ours = ezc3d.c3d(str(write_c3d(traj, tmp_path / "p.c3d", layout=layout, subject="S01")))["parameters"]
    lab = ezc3d.c3d(str(LAB_FILE))["parameters"]
    for group in ("POINT", "ANALOG", "FORCE_PLATFORM", "TRIAL", "SUBJECTS", "MANUFACTURER"):
        assert group in ours and group in lab
    for group, skip in (("POINT", {"MOVIE_DELAY", "MOVIE_ID"}), ("TRIAL", {"X_DIRECTION", "Y_DIRECTION", "Z_DIRECTION"}),
                        ("SUBJECTS", set()), ("MANUFACTURER", set()),
                        ("ANALOG", {"FORMAT", "BITS"})):
        wanted = {k for k in lab[group] if k != "__METADATA__"} - skip
        assert wanted <= set(ours[group]), (group, wanted - set(ours[group]))
        for key in wanted:
            assert ours[group][key]["type"] == lab[group][key]["type"], (group, key)
    assert ours["POINT"]["X_SCREEN"]["value"] == lab["POINT"]["X_SCREEN"]["value"] == ["+X"]
    assert ours["POINT"]["Y_SCREEN"]["value"] == lab["POINT"]["Y_SCREEN"]["value"] == ["+Z"]
    assert list(ours["TRIAL"]["ACTUAL_START_FIELD"]["value"]) == [13, 0]
    assert list(ours["TRIAL"]["ACTUAL_END_FIELD"]["value"]) == [24, 0]
    assert ours["SUBJECTS"]["NAMES"]["value"] == ["S01"]
    assert ours["SUBJECTS"]["MARKER_SETS"]["value"] == ["kinesio-5cm"]
    assert ours["FORCE_PLATFORM"]["USED"]["value"][0] == 0
    spm = ours["SPINEMOCAP"]
    assert list(spm["ROWS"]["value"]) == list(layout.rows)
    assert spm["COLUMNS"]["value"][:5] == ["L", "R", "L", "C", "R"]
    assert spm["STATUS_CODES"]["value"][0] == "0 MISSING"


def test_metres(tmp_path: Path) -> None:
    traj, layout = sample(n_frames=12)
    path = write_c3d(traj, tmp_path / "m.c3d", layout=layout, units="m")
    ez = ezc3d.c3d(str(path))
    assert ez["parameters"]["POINT"]["UNITS"]["value"] == ["m"]
    present = traj.status != DotStatus.MISSING
    np.testing.assert_allclose(ez["data"]["points"][:3].transpose(2, 1, 0)[present], traj.positions_m[present],
                               atol=1e-6)
    _, points, _ = read_with_c3d_package(path)
    measured = (traj.status == DotStatus.MEASURED) & np.isfinite(traj.residual_mm)
    np.testing.assert_allclose(points[:, :, 3][measured],
                               np.clip(np.round(traj.residual_mm[measured] / 0.1), 1, 255) * 1e-4, atol=1e-7)


def test_frames_beyond_the_16_bit_header(tmp_path: Path) -> None:
    traj, layout = sample(n_frames=12, first_frame=70_000)
    ez = ezc3d.c3d(str(write_c3d(traj, tmp_path / "long.c3d", layout=layout)))
    assert ez["header"]["points"]["first_frame"] == 0  # the header's 16-bit field cannot hold it: TRIAL does
    start = ez["parameters"]["TRIAL"]["ACTUAL_START_FIELD"]["value"]
    assert int(start[0]) + 65536 * int(start[1]) == 70_001  # low word, high word (C3D user guide)
    assert ez["parameters"]["SPINEMOCAP"]["FIRST_FRAME"]["value"][0] == 70_000


def test_errors(tmp_path: Path) -> None:
    traj, _ = sample(n_frames=12)
    with pytest.raises(ExportError, match="units"):
        write_c3d(traj, tmp_path / "x.c3d", units="cm")  # type: ignore[arg-type]
    with pytest.raises(ExportError, match="labels"):
        write_c3d(traj, tmp_path / "x.c3d", layout=kinesio_layout(3))
    big = kinesio_layout(61)  # 152 dots: 304 status channels do not fit a C3D parameter
    many = Trajectories(big.labels, np.zeros((2, big.n_dots, 3)), np.ones((2, big.n_dots), np.int8),
                        np.ones((2, big.n_dots), np.int16), np.ones((2, big.n_dots)), 100.0)
    with pytest.raises(ExportError, match="no-status-channels"):
        write_c3d(many, tmp_path / "x.c3d", layout=big)
    assert not list(tmp_path.iterdir())
    write_c3d(many, tmp_path / "ok.c3d", layout=big, status_channels=False)
    assert ezc3d.c3d(str(tmp_path / "ok.c3d"))["data"]["points"].shape == (4, big.n_dots, 2)




def test_subject_prefixes_read_back_by_ezc3d_and_c3d(tmp_path: Path) -> None:
    """``--subject S``: SUBJECTS:NAMES = S, USES_PREFIXES = 1, POINT:LABELS ``S:label`` (Vicon Nexus style)."""
    traj, layout = sample(n_frames=10)
    path = write_c3d(traj, tmp_path / "s.c3d", layout=layout, subject="Pat 01")
    params = ezc3d.c3d(str(path))["parameters"]
    assert params["SUBJECTS"]["NAMES"]["value"] == ["Pat 01"]
    assert list(params["SUBJECTS"]["USES_PREFIXES"]["value"]) == [1]
    assert params["POINT"]["LABELS"]["value"] == [f"Pat 01:{label}" for label in traj.labels]
    assert params["ANALOG"]["LABELS"]["value"][0] == f"{traj.labels[0]}_status"  # channels stay unprefixed
    with open(path, "rb") as handle:
        reader = c3d.Reader(handle)
        labels = [label.strip() for label in reader.point_labels]
        assert labels == [f"Pat 01:{label}" for label in traj.labels]
        group = reader.get("SUBJECTS")
        assert group.get("NAMES").string_array[0].strip() == "Pat 01"
        assert group.get("USES_PREFIXES").int16_value == 1
        frames = [points for _, points, _ in reader.read_frames()]
    np.testing.assert_allclose(frames[0][:, :3], np.nan_to_num(traj.positions_m[0] * 1000.0), atol=1e-3)
    plain = ezc3d.c3d(str(write_c3d(traj, tmp_path / "p.c3d", layout=layout, subject="S", prefixes=False)))
    assert plain["parameters"]["POINT"]["LABELS"]["value"] == list(traj.labels)
    assert list(plain["parameters"]["SUBJECTS"]["USES_PREFIXES"]["value"]) == [0]
    for bad in ("a:b", " x", "é", "x" * 65):
        with pytest.raises(ExportError, match="subject name"):
            write_c3d(traj, tmp_path / "bad.c3d", subject=bad)
