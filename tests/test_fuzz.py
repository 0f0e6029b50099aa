"""Fuzzing every reader: no input makes it raise anything but the project's own error types.

Each reader gets raw bytes, structurally random documents, and near-valid documents with one or
more values replaced by junk (which reach the deep checks). A reader may succeed; if it raises, the
error must be its own :class:`~spinemocap.errors.SpinemocapError` subclass with a one-line message
naming the file. pytest runs with ``filterwarnings = error``, so numpy warnings (overflow, invalid
values) count as failures too.
"""

from __future__ import annotations

import copy
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from spinemocap.config import FrameRange, read_config_file, resolve_config
from spinemocap.errors import CalibrationError, ConfigError, LayoutError, SpinemocapError
from spinemocap.geometry import Rig
from spinemocap.io.calibration import read_calibration
from spinemocap.io.layout_file import layout_from_json_text, read_layout_file
from spinemocap.layout import TapeLayout
from spinemocap.plugin.registry import Registry

# SPINEMOCAP_FUZZ_EXAMPLES=5000 pytest tests/test_fuzz.py fuzzes harder (CI: 150 per test).
FUZZ = settings(max_examples=int(os.environ.get("SPINEMOCAP_FUZZ_EXAMPLES", "150")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry.load(load_entry_points=False)


# --- value strategies ----------------------------------------------------------------------------------------
keys = st.text(min_size=1, max_size=8)
floats = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1e308])
numbers = st.integers(-(2**70), 2**70) | floats | st.sampled_from([0, 1, -1, 2, 3, 1920, 10**400])
scalars = numbers | st.booleans() | st.text(max_size=12) | st.dates()
toml_values = st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=5) | st.dictionaries(keys, inner, max_size=3), max_leaves=12
)
json_scalars = st.none() | st.booleans() | st.integers(-(2**70), 2**70) | floats | st.text(max_size=12)
json_values = st.recursive(
    json_scalars, lambda inner: st.lists(inner, max_size=5) | st.dictionaries(keys, inner, max_size=4),
    max_leaves=16,
)


def matrices(rows: int, cols: int) -> st.SearchStrategy[list[list[Any]]]:
    return st.lists(st.lists(numbers, min_size=cols, max_size=cols), min_size=rows, max_size=rows)


def vectors(n: int) -> st.SearchStrategy[list[Any]]:
    return st.lists(numbers, min_size=n, max_size=n)


# Junk shaped like the real thing, so the fuzzer gets past the shape checks into the numeric ones.
camera_junk = (
    toml_values | matrices(3, 3) | matrices(2, 3) | vectors(2) | vectors(3) | vectors(4) | vectors(5)
    | st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3)
)


def _camera_table(name: str) -> dict[str, Any]:
    return {
        "name": name, "size": [1920, 1080],
        "matrix": [[1400.0, 0.0, 960.0], [0.0, 1400.0, 540.0], [0.0, 0.0, 1.0]],
        "distortions": [-0.1, 0.01, 0.0, 0.0, 0.0],
        "rotation": [0.1, -0.2, 0.3], "translation": [0.5, -0.2, 3.0], "fisheye": False,
    }


CALIBRATION_KEYS = ["name", "size", "matrix", "distortions", "rotation", "translation", "fisheye"]


@st.composite
def near_valid_calibrations(draw: st.DrawFn) -> dict[str, Any]:
    n = draw(st.integers(1, 3))
    doc: dict[str, Any] = {f"cam_{i}": _camera_table(f"C{i}") for i in range(n)}
    for _ in range(draw(st.integers(1, 4))):
        table = doc[draw(st.sampled_from(sorted(doc)))]
        key = draw(st.sampled_from(CALIBRATION_KEYS))
        if draw(st.booleans()) and key in table:
            table[key] = draw(camera_junk)
        else:
            table.pop(key, None)
    if draw(st.booleans()):
        doc[draw(keys)] = draw(toml_values)
    return doc


VALID_CALIBRATION = tomli_w.dumps({"cam_0": _camera_table("A"),
                                   "cam_1": {**_camera_table("B"), "translation": [-0.5, -0.2, 3.0]}})


def _check_calibration(path: Path, registry: Registry) -> None:
    try:
        rig = read_calibration(path, readers=registry.calibration_readers.records())
    except CalibrationError as exc:
        _assert_clear(exc, path)
        return
    assert isinstance(rig, Rig)
    for cam in rig:  # whatever was accepted must be a usable camera
        assert np.all(np.isfinite(cam.matrix)) and np.all(np.isfinite(cam.translation_m))
        assert np.all(np.isfinite(cam.rotation))


def _assert_clear(exc: SpinemocapError, path: Path | str) -> None:
    message = str(exc)
    assert "\n" not in message, message
    assert message.startswith(f"{path}: "), message


# --- calibration ---------------------------------------------------------------------------------------------
@FUZZ
@given(data=st.binary(max_size=400))
def test_calibration_raw_bytes(workdir: Path, registry: Registry, data: bytes) -> None:
    path = workdir / "raw.toml"
    path.write_bytes(data)
    _check_calibration(path, registry)


@FUZZ
@given(doc=st.dictionaries(keys, toml_values, max_size=4))
def test_calibration_random_documents(workdir: Path, registry: Registry, doc: dict[str, Any]) -> None:
    path = workdir / "random.toml"
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    _check_calibration(path, registry)


@FUZZ
@given(doc=near_valid_calibrations())
@example(doc={"cam_0": {**_camera_table("A"), "size": [10**400, 1080]}})  # found: OverflowError
@example(doc={"cam_0": {**_camera_table("A"), "rotation": [0, 0, 1.34e154]}})  # found: overflow warning
@example(doc={"cam_0": _camera_table("A"), "\n": {}})  # found: newline in a message
def test_calibration_near_valid_documents(workdir: Path, registry: Registry, doc: dict[str, Any]) -> None:
    path = workdir / "near.toml"
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    _check_calibration(path, registry)


@FUZZ
@given(position=st.integers(0, len(VALID_CALIBRATION)), junk=st.text(max_size=6), cut=st.integers(0, 5))
def test_calibration_text_mutations(workdir: Path, registry: Registry, position: int, junk: str, cut: int) -> None:
    path = workdir / "mutated.toml"
    path.write_text(VALID_CALIBRATION[:position] + junk + VALID_CALIBRATION[position + cut:], encoding="utf-8")
    _check_calibration(path, registry)


# --- layout --------------------------------------------------------------------------------------------------
dot_numbers = (st.floats(allow_nan=True, allow_infinity=True) | st.integers(-(2**70), 2**70)
               | st.floats(-60, 60) | st.sampled_from([1e300, -1e300, 1e-300, 5e5, 2e6]))
plain_diameter = st.sampled_from([10, 10.0, 1, 0.5])


def mostly(valid: st.SearchStrategy[Any], junk: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """``valid`` four times in five, else ``junk``: documents that are wrong in one or two places."""
    return st.integers(0, 4).flatmap(lambda i: junk if i == 0 else valid)


@st.composite
def near_valid_layouts(draw: st.DrawFn) -> dict[str, Any]:
    n = draw(st.integers(0, 12))
    unique = draw(st.integers(0, 4)) > 0
    dots = [{"label": f"d{i}" if unique else draw(st.sampled_from(["a", "b", "R01L"]) | st.text(max_size=4)),
             "x": draw(mostly(st.floats(-60, 60), dot_numbers)),
             "y": draw(mostly(st.sampled_from([0, 22, 44, 66]), dot_numbers))}
            for i in range(n)]
    doc: dict[str, Any] = {
        "name": draw(mostly(st.just("t"), st.text(max_size=6))),
        "units": draw(mostly(st.just("mm"), st.sampled_from(["cm", "m", "in", ""]))),
        "dot_diameter": draw(mostly(plain_diameter, dot_numbers)),
        "tape_width": draw(mostly(st.just(50), dot_numbers)),
        "dots": dots,
    }
    if draw(st.booleans()):
        doc["stretch"] = draw(mostly(st.floats(0, 0.99), dot_numbers))
    if draw(st.integers(0, 3)) == 0:
        doc[draw(st.sampled_from([*doc, "extra"]))] = draw(json_values)
    return doc


def _check_layout_text(text: str) -> None:
    try:
        layout = layout_from_json_text(text, source="fuzz.json")
    except LayoutError as exc:
        _assert_clear(exc, "fuzz.json")
        return
    assert isinstance(layout, TapeLayout)
    # Everything derived from an accepted layout must work and be finite.
    assert layout.edges.shape[1] == 2 and len(layout.edge_kinds) == len(layout.edges)
    assert np.all(np.isfinite(layout.edge_lengths_mm))
    lo, hi = layout.edge_band_mm
    assert 0 < lo <= hi and math.isfinite(hi)
    assert layout.n_e >= 1
    low, high = layout.lp_neighbour_bounds
    assert 0 <= low <= high
    json.dumps(layout.describe())


@FUZZ
@given(text=st.text(max_size=300))
def test_layout_raw_text(text: str) -> None:
    _check_layout_text(text)


@FUZZ
@given(value=json_values)
def test_layout_random_json(value: Any) -> None:
    _check_layout_text(json.dumps(value))


@FUZZ
@given(doc=near_valid_layouts())
def test_layout_near_valid_documents(doc: dict[str, Any]) -> None:
    _check_layout_text(json.dumps(doc))


@settings(max_examples=60, deadline=None)
@given(data=st.binary(max_size=200))
def test_layout_file_raw_bytes(workdir: Path, data: bytes) -> None:
    path = workdir / "layout.json"
    path.write_bytes(data)
    try:
        read_layout_file(path)
    except LayoutError as exc:
        _assert_clear(exc, path)


# --- config --------------------------------------------------------------------------------------------------
CONFIG_KEYS = ["layout", "rows", "tape_detector", "solver", "solver_options", "mrf", "frames", "cameras",
               "trim", "translation_unit", "fps", "up_axis", "temporal", "chunk_frames", "max_gap_frames",
               "filter", "jobs", "executor", "scheduler"]


@st.composite
def near_valid_configs(draw: st.DrawFn) -> dict[str, Any]:
    doc: dict[str, Any] = {"layout": "kinesio-5cm", "rows": 9, "frames": {"start": 0, "stop": 10}}
    for _ in range(draw(st.integers(1, 4))):
        key = draw(st.sampled_from(CONFIG_KEYS))
        doc[key] = draw(toml_values | st.fixed_dictionaries(
            {}, optional={"start": numbers, "stop": numbers, "step": numbers, "cutoff_hz": numbers,
                          "order": numbers, "kind": st.text(max_size=12)}))
    return doc


def _check_config(path: Path) -> None:
    try:
        resolve_config(read_config_file(path), source=str(path))
    except ConfigError as exc:
        _assert_clear(exc, path)


@FUZZ
@given(data=st.binary(max_size=300))
def test_config_raw_bytes(workdir: Path, data: bytes) -> None:
    path = workdir / "raw-config.toml"
    path.write_bytes(data)
    _check_config(path)


@FUZZ
@given(doc=st.dictionaries(st.sampled_from(CONFIG_KEYS) | keys, toml_values, max_size=5) | near_valid_configs())
@example(doc={"\n": []})  # found by fuzzing: a newline in a key broke the one-line message
def test_config_documents(workdir: Path, doc: dict[str, Any]) -> None:
    path = workdir / "config.toml"
    path.write_text(tomli_w.dumps(doc), encoding="utf-8")
    _check_config(path)


@FUZZ
@given(text=st.text(alphabet=st.sampled_from("0123456789:-+ x_"), max_size=12) | st.text(max_size=8))
def test_frame_range_parse(text: str) -> None:
    try:
        FrameRange.parse(text)
    except ConfigError as exc:
        assert "\n" not in str(exc)


def test_fuzz_helpers_reach_the_deep_checks(workdir: Path, registry: Registry) -> None:
    """The near-valid strategies are not vacuous: an unmutated document is accepted."""
    path = workdir / "valid.toml"
    path.write_text(VALID_CALIBRATION, encoding="utf-8")
    assert read_calibration(path, readers=registry.calibration_readers.records()).names == ("A", "B")
    doc = copy.deepcopy({"name": "t", "units": "mm", "dot_diameter": 10, "tape_width": 50,
                         "dots": [{"label": "a", "x": 0, "y": 0}, {"label": "b", "x": 0, "y": 22}]})
    assert layout_from_json_text(json.dumps(doc)).n_e == 1
