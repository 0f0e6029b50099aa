"""Calibration TOML (Anipose/aniposelib, Pose2Sim): round trips, ordering, options, bad files."""

from __future__ import annotations

import copy
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w

from spinemocap.errors import CalibrationError, PluginError
from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import rodrigues_to_matrix
from spinemocap.io.anipose_toml import natural_key
from spinemocap.io.calibration import read_calibration, rig_to_toml, write_calibration
from spinemocap.plugin.registry import Registry


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry.load(load_entry_points=False)


def make_rig(n: int = 3) -> Rig:
    rng = np.random.default_rng(7)
    cams = []
    for i in range(n):
        cams.append(Camera(
            name=f"cam{i}", size_px=(1920 + i, 1080 - i),
            matrix=np.array([[1400.0 + i, 0.25, 960.5], [0.0, 1398.0, 540.25], [0.0, 0.0, 1.0]]),
            distortion=rng.normal(0, 0.05, 5), rotation_rodrigues=rng.normal(0, 1, 3),
            translation_m=rng.normal(0, 2, 3),
        ))
    return Rig(tuple(cams))


def camera_table(name: str = "A", **overrides: Any) -> dict[str, Any]:
    table: dict[str, Any] = {
        "name": name, "size": [1920, 1080],
        "matrix": [[1400.0, 0.0, 960.0], [0.0, 1400.0, 540.0], [0.0, 0.0, 1.0]],
        "distortions": [-0.1, 0.01, 0.0, 0.0, 0.0],
        "rotation": [0.1, -0.2, 0.3], "translation": [0.5, -0.2, 3.0],
    }
    table.update(overrides)
    return table


def write_doc(path: Path, doc: dict[str, Any]) -> Path:
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    return path


# --- round trip ----------------------------------------------------------------------------------
def test_write_then_read_round_trips(tmp_path: Path, registry: Registry) -> None:
    rig = make_rig(3)
    path = write_calibration(rig, tmp_path / "calibration.toml", metadata={"note": "test"})
    back = read_calibration(path, readers=registry.calibration_readers.records())
    assert back.names == rig.names
    for a, b in zip(rig, back, strict=True):
        assert a.size_px == b.size_px
        for attr in ("matrix", "distortion", "rotation_rodrigues", "translation_m", "rotation"):
            np.testing.assert_allclose(getattr(b, attr), getattr(a, attr), rtol=0, atol=1e-12, err_msg=attr)
    points = np.random.default_rng(1).uniform(-0.5, 0.5, (20, 3))
    np.testing.assert_allclose(back.project(points), rig.project(points), atol=1e-9)
    # Written atomically: no temporary files left behind, and the mode a plain open() gives.
    assert sorted(p.name for p in tmp_path.iterdir()) == ["calibration.toml"]
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_rig_to_toml_is_the_anipose_format() -> None:
    import tomllib

    doc = tomllib.loads(rig_to_toml(make_rig(2)))
    assert list(doc) == ["cam_0", "cam_1", "metadata"]
    assert set(doc["cam_0"]) == {"name", "size", "matrix", "distortions", "rotation", "translation", "fisheye"}
    assert len(doc["cam_0"]["distortions"]) == 5


POSE2SIM_TEXT = """\
[cam_01]
name = "cam_01"
size = [ 1088.0, 1920.0,]
matrix = [ [ 1676.0, 0.0, 543.5,], [ 0.0, 1676.0, 959.5,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.0123, 0.0456, -0.0007, 0.0008,]
rotation = [ 1.2, 1.1, -1.2,]
translation = [ 0.5, 0.9, 4.1,]
fisheye = false

[cam_02]
name = "cam_02"
size = [ 1088.0, 1920.0,]
matrix = [ [ 1680.0, 0.0, 543.5,], [ 0.0, 1680.0, 959.5,], [ 0.0, 0.0, 1.0,],]
distortions = [ -0.0101, 0.0302, 0.0001, -0.0002,]
rotation = [ 1.3, -0.9, 1.0,]
translation = [ -0.4, 0.8, 4.0,]
fisheye = false

[metadata]
adjusted = false
error = 0.0
"""


def test_reads_pose2sim_file(tmp_path: Path, registry: Registry) -> None:
    path = tmp_path / "Calib_board.toml"
    path.write_text(POSE2SIM_TEXT, encoding="utf-8")
    rig = read_calibration(path, readers=registry.calibration_readers.records())
    assert rig.names == ("cam_01", "cam_02")
    cam = rig[0]
    assert cam.size_px == (1088, 1920)  # floats with whole values are accepted, as Pose2Sim writes them
    np.testing.assert_array_equal(cam.distortion, [-0.0123, 0.0456, -0.0007, 0.0008, 0.0])  # 4 → k3 = 0
    np.testing.assert_allclose(cam.translation_m, [0.5, 0.9, 4.1])


# --- ordering and options -----------------------------------------------------------------------------
def test_camera_tables_in_numeric_order(tmp_path: Path, registry: Registry) -> None:
    doc = {f"cam_{i}": camera_table(f"C{i}", translation=[0.5 * i, -0.2, 3.0]) for i in (10, 2, 1, 0, 11, 3)}
    doc["metadata"] = {"adjusted": False}
    rig = read_calibration(write_doc(tmp_path / "c.toml", doc), readers=registry.calibration_readers.records())
    assert rig.names == ("C0", "C1", "C2", "C3", "C10", "C11")


def test_natural_key() -> None:
    names = ["cam_10", "cam_2", "cam_1", "cam", "cam_2b", "cam_02", "b", "a10", "a9", "²"]
    assert sorted(names, key=natural_key) == [
        "a9", "a10", "b", "cam", "cam_1", "cam_2", "cam_02", "cam_2b", "cam_10", "²"]
    assert natural_key("x" + "9" * 5000) > natural_key("x" + "9" * 4999)  # no int() digit limit


def test_table_name_is_the_default_camera_name(tmp_path: Path, registry: Registry) -> None:
    table = camera_table()
    del table["name"]
    rig = read_calibration(write_doc(tmp_path / "c.toml", {"left": table}), readers=registry.calibration_readers.records())
    assert rig.names == ("left",)


@pytest.mark.parametrize("coefficients", [[-0.1, 0.01, 0.001, -0.002], [-0.1, 0.01, 0.001, -0.002, 0.03]])
def test_four_or_five_distortion_coefficients(tmp_path: Path, registry: Registry,
                                               coefficients: list[float]) -> None:
    doc = {"cam_0": camera_table(distortions=coefficients)}
    cam = read_calibration(write_doc(tmp_path / "c.toml", doc), readers=registry.calibration_readers.records())[0]
    expected = np.zeros(5)
    expected[: len(coefficients)] = coefficients
    np.testing.assert_array_equal(cam.distortion, expected)


def test_translation_unit_mm(tmp_path: Path, registry: Registry) -> None:
    doc = {"cam_0": camera_table(translation=[500.0, -200.0, 3000.0])}
    path = write_doc(tmp_path / "c.toml", doc)
    cam_mm = read_calibration(path, translation_unit="mm", readers=registry.calibration_readers.records())[0]
    np.testing.assert_allclose(cam_mm.translation_m, [0.5, -0.2, 3.0])
    cam_m = read_calibration(path, readers=registry.calibration_readers.records())[0]  # metres by default
    np.testing.assert_allclose(cam_m.translation_m, [500.0, -200.0, 3000.0])
    with pytest.raises(CalibrationError, match="translation unit 'cm'; choose one of: m, mm"):
        read_calibration(path, translation_unit="cm", readers=registry.calibration_readers.records())  # type: ignore[arg-type]


def test_rotation_matrix_accepted(tmp_path: Path, registry: Registry) -> None:
    rvec = np.array([0.1, -0.2, 0.3])
    doc = {"cam_0": camera_table(rotation=rodrigues_to_matrix(rvec).tolist())}
    cam = read_calibration(write_doc(tmp_path / "c.toml", doc), readers=registry.calibration_readers.records())[0]
    np.testing.assert_allclose(cam.rotation_rodrigues, rvec, atol=1e-12)


def test_reader_choice_errors(tmp_path: Path, registry: Registry) -> None:
    path = write_doc(tmp_path / "c.yaml", {"cam_0": camera_table()})
    with pytest.raises(CalibrationError, match=r"no calibration reader for '\.yaml' files; readable: \.toml"):
        read_calibration(path, readers=registry.calibration_readers.records())
    rig = read_calibration(path, reader="anipose-toml", readers=registry.calibration_readers.records())  # explicit reader: any suffix
    assert rig.names == ("A",)
    with pytest.raises(PluginError, match="choose one of: anipose-toml"):
        read_calibration(path, reader="qualisys", readers=registry.calibration_readers.records())
    with pytest.raises(CalibrationError, match="calibration file not found"):
        read_calibration(tmp_path / "missing.toml", readers=registry.calibration_readers.records())


# --- bad files: one clear CalibrationError naming file, table and key ------------------------------------
def _mutate(**overrides: Any) -> Callable[[dict[str, Any]], None]:
    def apply(doc: dict[str, Any]) -> None:
        doc["cam_1"].update(overrides)

    return apply


def _delete(key: str) -> Callable[[dict[str, Any]], None]:
    def apply(doc: dict[str, Any]) -> None:
        del doc["cam_1"][key]

    return apply


BAD_DOCS: dict[str, tuple[Callable[[dict[str, Any]], None], list[str]]] = {
    "missing key": (_delete("matrix"), ["[cam_1]", "missing key 'matrix'"]),
    "wrong shape": (_mutate(matrix=[[1400.0, 0.0, 960.0], [0.0, 1400.0, 540.0]]),
                    ["[cam_1].matrix", "shape (3, 3), got (2, 3)"]),
    "ragged matrix": (_mutate(matrix=[[1400.0, 0.0, 960.0], [0.0, 1400.0], [0.0, 0.0, 1.0]]),
                      ["[cam_1].matrix", "shape (3, 3)"]),
    "non-finite": (_mutate(translation=[0.0, float("nan"), 3.0]), ["[cam_1].translation", "non-finite"]),
    "infinite": (_mutate(distortions=[float("inf"), 0.0, 0.0, 0.0]), ["[cam_1].distortions", "non-finite"]),
    "non-rotation 3x3": (_mutate(rotation=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 2.0]]),
                         ["[cam_1].rotation", "not a rotation"]),
    "reflection 3x3": (_mutate(rotation=[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]),
                       ["[cam_1].rotation", "not a rotation"]),
    "rotation wrong length": (_mutate(rotation=[0.1, 0.2]), ["[cam_1].rotation", "shape (3,)"]),
    "implausible rodrigues": (_mutate(rotation=[1000.0, 0.0, 0.0]), ["[cam_1].rotation", "Rodrigues"]),
    "duplicate names": (_mutate(name="A"), ["[cam_1].name", "'A'", "[cam_0]"]),
    "bad name": (_mutate(name="../etc"), ["[cam_1].name", "plain camera name"]),
    "bad size zero": (_mutate(size=[0, 1080]), ["[cam_1].size", "whole pixels"]),
    "bad size fraction": (_mutate(size=[1920.5, 1080]), ["[cam_1].size", "whole pixels"]),
    "bad size length": (_mutate(size=[1920]), ["[cam_1].size"]),
    "huge size": (_mutate(size=[100_000_000, 100_000_000]), ["[cam_1].size", "larger than any"]),
    "huge integer size": (_mutate(size=[10**400, 1080]), ["[cam_1].size", "larger than any"]),  # no OverflowError
    "huge rotation matrix": (_mutate(rotation=[[0, 0, 0], [0, 0, 0], [0, 0, 1.34e154]]),
                             ["[cam_1].rotation", "not a rotation"]),  # no overflow warning
    "huge rodrigues": (_mutate(rotation=[0, 0, 1.34e154]), ["[cam_1].rotation", "Rodrigues"]),
    "newline in camera name": (_mutate(name="a\nb"), ["[cam_1].name", "plain camera name"]),
    "newline in table name": (lambda doc: doc.update({"\n": {**doc.pop("cam_1"), "matrix": 1.0}}),
                              ["['\\n'].matrix"]),
    "bad matrix fx": (_mutate(matrix=[[-1400.0, 0.0, 960.0], [0.0, 1400.0, 540.0], [0.0, 0.0, 1.0]]),
                      ["[cam_1].matrix", "not an intrinsic matrix"]),
    "bad matrix last row": (_mutate(matrix=[[1400.0, 0.0, 960.0], [0.0, 1400.0, 540.0], [0.0, 1.0, 1.0]]),
                            ["[cam_1].matrix", "not an intrinsic matrix"]),
    "strings for numbers": (_mutate(matrix=[["1400", "0", "960"], ["0", "1400", "540"], ["0", "0", "1"]]),
                            ["[cam_1].matrix", "must be numbers"]),
    "booleans for numbers": (_mutate(translation=[True, False, True]), ["[cam_1].translation", "numbers"]),
    "three distortions": (_mutate(distortions=[0.1, 0.0, 0.0]), ["[cam_1].distortions", "4 or 5"]),
    "distortions not a list": (_mutate(distortions=0.1), ["[cam_1].distortions", "4 or 5"]),
    "fisheye with 5 coefficients": (_mutate(fisheye=True), ["[cam_1].distortions", "fisheye", "4 coefficients"]),
    "fisheye not a boolean": (_mutate(fisheye="yes"), ["[cam_1].fisheye", "true or false"]),
    "stray top-level key": (lambda doc: doc.update(version=2), ["unexpected top-level key 'version'"]),
    "no cameras": (lambda doc: doc.clear(), ["no camera tables"]),
}

BAD_BYTES: dict[str, tuple[bytes, list[str]]] = {
    "not TOML": (b"[cam_0\nname = 'A'\n", ["not valid TOML"]),
    "duplicate table": (b"[cam_0]\nname = 'A'\n[cam_0]\nname = 'B'\n", ["not valid TOML"]),
    "not UTF-8": ("[cam_0]\nname = 'Ä'\n".encode("latin-1"), ["not UTF-8"]),
    "empty": (b"", ["no camera tables"]),
    "only metadata": (b"[metadata]\nadjusted = false\n", ["no camera tables"]),
}


def _good_doc() -> dict[str, Any]:
    return {"cam_0": camera_table("A"), "cam_1": camera_table("B"), "metadata": {"adjusted": False}}


@pytest.mark.parametrize("case", sorted(BAD_DOCS))
def test_bad_calibration_document(tmp_path: Path, registry: Registry, case: str) -> None:
    mutate, fragments = BAD_DOCS[case]
    doc = copy.deepcopy(_good_doc())
    mutate(doc)
    path = write_doc(tmp_path / "calib.toml", doc)
    _assert_one_clear_error(path, registry, fragments)


@pytest.mark.parametrize("case", sorted(BAD_BYTES))
def test_bad_calibration_bytes(tmp_path: Path, registry: Registry, case: str) -> None:
    data, fragments = BAD_BYTES[case]
    path = tmp_path / "calib.toml"
    path.write_bytes(data)
    _assert_one_clear_error(path, registry, fragments)


def test_at_least_eight_kinds_of_bad_file() -> None:
    assert len(BAD_DOCS) + len(BAD_BYTES) >= 8


def _assert_one_clear_error(path: Path, registry: Registry, fragments: list[str]) -> None:
    with pytest.raises(CalibrationError) as info:
        read_calibration(path, readers=registry.calibration_readers.records())
    message = str(info.value)
    assert "\n" not in message, message
    assert message.startswith(f"{path}: "), message  # names the file
    for fragment in fragments:  # names the table and key
        assert fragment in message, (fragment, message)
    assert info.value.exit_code == 4
    assert info.value.path == path


def test_directory_is_not_a_calibration(tmp_path: Path, registry: Registry) -> None:
    from spinemocap.io.anipose_toml import read_anipose_toml

    with pytest.raises(CalibrationError, match="cannot read"):
        read_anipose_toml(tmp_path)
