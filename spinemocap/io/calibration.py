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
    if not np.all([np.all(np.isfinite(c.matrix)) for c in rig]):
        raise CalibrationError("non-finite intrinsics", path=path)
    return rig


def calibration_rate_hz(path: str | Path) -> float | None:
    """The frame rate stated in a TOML calibration's ``[metadata]`` (``fps`` or ``rate_hz``), if any."""
    import tomllib

    path = Path(path)
    if path.suffix.lower() != ".toml":
        return None
    try:
        metadata = tomllib.loads(path.read_text(encoding="utf-8")).get("metadata", {})
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    for key in ("fps", "rate_hz", "framerate"):
        value = metadata.get(key) if isinstance(metadata, dict) else None
        if isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < 1e6:
            return float(value)
    return None
