"""Calibration files: reading through the reader plugins, and writing Anipose/Pose2Sim TOML."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
import tomli_w

from spinemocap.errors import CalibrationError, PluginError
from spinemocap.geometry import Rig
from spinemocap.io.anipose_toml import read_anipose_toml
from spinemocap.io.atomic import write_text_atomic
from spinemocap.plugin.records import CalibrationReaderPlugin

TranslationUnit = Literal["m", "mm"]
TOML_READER = "anipose-toml"
"""The name of the built-in reader of Anipose/Pose2Sim TOML files."""


def rig_to_toml(rig: Rig, *, metadata: dict[str, object] | None = None) -> str:
    """The Anipose/Pose2Sim TOML text of a rig (translation in metres)."""
    doc: dict[str, object] = {}
    for i, cam in enumerate(rig):
        doc[f"cam_{i}"] = {
            "name": cam.name,
            "size": [int(cam.size_px[0]), int(cam.size_px[1])],
            "matrix": cam.matrix.tolist(),
            "distortions": (cam.distortion[:4] if cam.fisheye else cam.distortion).tolist(),
            "rotation": cam.rotation_rodrigues.tolist(),
            "translation": cam.translation_m.tolist(),
            "fisheye": cam.fisheye,
        }
    doc["metadata"] = {"adjusted": False, "error": 0.0, **(metadata or {})}
    return tomli_w.dumps(doc)


def write_calibration(rig: Rig, path: str | Path, *, metadata: dict[str, object] | None = None) -> Path:
    return write_text_atomic(path, rig_to_toml(rig, metadata=metadata))


def read_calibration(path: str | Path, *, readers: Sequence[CalibrationReaderPlugin] = (),
                     reader: str | None = None, translation_unit: TranslationUnit = "m") -> Rig:
    """Read a calibration file into a :class:`~spinemocap.geometry.Rig`.

    Parameters
    ----------
    path : the calibration file.
    readers : the calibration reader plugins to choose from (``registry.calibration_readers.records()``),
        first match wins. Without them, only the Anipose/Pose2Sim TOML format (``anipose-toml``,
        :mod:`spinemocap.io.anipose_toml`) is read.
    reader : a reader by name (any suffix); default: the first reader claiming the file's suffix.
    translation_unit : ``"m"`` or ``"mm"``, the unit of the file's translations.
    """
    path = Path(path)
    if not path.is_file():
        raise CalibrationError("calibration file not found", path=path)
    if reader is None:
        matches = [r for r in readers if path.suffix.lower() in r.suffixes] if readers else (
            [None] if path.suffix.lower() == ".toml" else [])
        if not matches:
            known = sorted({s for r in readers for s in r.suffixes} | (set() if readers else {".toml"}))
            raise CalibrationError(f"no calibration reader for {path.suffix!r} files; readable: {', '.join(known)}", path=path)
        chosen = matches[0]
    else:
        by_name = {r.name: r for r in readers}
        if reader in by_name:
            chosen = by_name[reader]
        elif reader == TOML_READER and not readers:
            chosen = None
        else:
            names = ", ".join(sorted(by_name) or [TOML_READER])
            raise PluginError(f"unknown calibration reader {reader!r}; choose one of: {names}")
    name = TOML_READER if chosen is None else chosen.name
    rig = (read_anipose_toml(path, translation_unit=translation_unit) if chosen is None
           else chosen.factory().read(path, translation_unit=translation_unit))
    if not isinstance(rig, Rig):
        raise CalibrationError(f"reader {name!r} returned {type(rig).__name__}, not a Rig", path=path)
    check_plausible(rig, path=path)
    return rig


MAX_STATED_ERROR_PX = 1.0
"""A calibration whose ``[metadata] error`` (mean reprojection error, px) is above this gets a warning."""


def calibration_warnings(path: str | Path) -> list[str]:
    """What is worth a warning in a calibration file that reads well: a stated mean reprojection error
    (``[metadata] error``, as Anipose and ``calibrate board`` write it) above ``MAX_STATED_ERROR_PX``."""
    path = Path(path)
    stated = _stated_error_px(path)
    if stated is not None and stated > MAX_STATED_ERROR_PX:
        return [f"calibration {path} states a mean reprojection error of {stated:.3g} px (more than "
                f"{MAX_STATED_ERROR_PX:g} px): 3D positions will be off by as much; recalibrate (spinemocap "
                "calibrate board) or refine it (spinemocap calibrate refine)"]
    return []


def _toml_metadata(path: Path) -> dict[str, object]:
    """The ``[metadata]`` table of a TOML calibration; empty for other files, unreadable ones or none."""
    import tomllib

    if path.suffix.lower() != ".toml":
        return {}
    try:
        metadata = tomllib.loads(path.read_text(encoding="utf-8")).get("metadata", {})
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return {}
    return metadata if isinstance(metadata, dict) else {}


def _stated_error_px(path: Path) -> float | None:
    """The ``[metadata] error`` of a TOML calibration (Anipose and ``calibrate board`` write it), if any."""
    value = _toml_metadata(path).get("error")
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value == value:
        return float(value)
    return None


MIN_FOCAL_FRACTION = 0.01
MAX_FOCAL_FRACTION = 1000.0
"""A focal length is plausible between 1 % and 1000× the image's larger side (fields of view from
~180° down to ~0.06°); anything else is a unit or typing error (e.g. ``fx = 1e-300``)."""
MAX_TRANSLATION_M = 1e4


def check_plausible(rig: Rig, *, path: Path) -> None:
    """Raise :class:`CalibrationError` for a camera no measurement can come from: non-finite numbers,
    a focal length outside ``MIN/MAX_FOCAL_FRACTION`` of the image size, a principal point far
    outside the image, a camera farther than ``MAX_TRANSLATION_M`` from the origin."""
    for cam in rig:
        where = f"camera {cam.name!r}"
        numbers = (cam.matrix, cam.distortion, cam.rotation_rodrigues, cam.translation_m)
        if not all(np.all(np.isfinite(np.asarray(v, dtype=float))) for v in numbers):
            raise CalibrationError(f"{where}: non-finite intrinsics or extrinsics", path=path)
        width, height = (float(v) for v in cam.size_px)
        side = max(width, height)
        for key, value in (("fx", cam.matrix[0, 0]), ("fy", cam.matrix[1, 1])):
            if not MIN_FOCAL_FRACTION * side <= value <= MAX_FOCAL_FRACTION * side:
                raise CalibrationError(f"{where}: matrix {key} = {value:g} px is implausible for a {width:g}×"
                                       f"{height:g} image (expected {MIN_FOCAL_FRACTION * side:g}.."
                                       f"{MAX_FOCAL_FRACTION * side:g} px)", path=path)
        for key, value, extent in (("cx", cam.matrix[0, 2], width), ("cy", cam.matrix[1, 2], height)):
            if not -extent <= value <= 2 * extent:
                raise CalibrationError(f"{where}: matrix {key} = {value:g} px lies far outside the image "
                                       f"(0..{extent:g})", path=path)
        if float(np.linalg.norm(cam.translation_m)) > MAX_TRANSLATION_M:
            raise CalibrationError(f"{where}: translation puts the camera more than {MAX_TRANSLATION_M:g} m from "
                                   "the origin (millimetres read as metres? see translation_unit)", path=path)


def calibration_rate_hz(path: str | Path) -> float | None:
    """The frame rate stated in a TOML calibration's ``[metadata]`` (``fps`` or ``rate_hz``), if any."""
    path = Path(path)
    metadata = _toml_metadata(path)
    for key in ("fps", "rate_hz", "framerate"):
        value = metadata.get(key)
        if value is None:
            continue
        if isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value <= 1e6:
            return float(value)
        raise CalibrationError(f"metadata.{key} = {value!r} is not a frame rate (a number in (0, 1e6] Hz)",
                               path=path)
    return None
