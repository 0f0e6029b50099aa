"""Calibration files: reading through the reader plugins, and writing Anipose/Pose2Sim TOML."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

import numpy as np
import tomli_w

from spinemocap.errors import CalibrationError
from spinemocap.geometry import Rig
from spinemocap.io.atomic import write_text_atomic

TranslationUnit = Literal["m", "mm"]
MAX_CALIBRATION_BYTES = 5_000_000


def natural_key(name: str) -> tuple[object, ...]:
    """Sort key that orders ``cam_2`` before ``cam_10``.

    Text and digit runs alternate (text at even positions); a digit run compares by its value
    without ``int()``, so any number of digits and any Unicode decimal digits are fine.
    """
    key: list[object] = []
    for i, part in enumerate(re.split(r"(\d+)", name)):
        if i % 2:
            digits = part.lstrip("0") or "0"
            key.append((len(digits), digits))
        else:
            key.append(part)
    return tuple(key)


def rig_to_toml(rig: Rig, *, metadata: dict[str, object] | None = None) -> str:
    """The Anipose/Pose2Sim TOML text of a rig (translation in metres)."""
    doc: dict[str, object] = {}
    for i, cam in enumerate(rig):
        doc[f"cam_{i}"] = {
            "name": cam.name,
            "size": [int(cam.size_px[0]), int(cam.size_px[1])],
            "matrix": cam.matrix.tolist(),
            "distortions": cam.distortion.tolist(),
            "rotation": cam.rotation_rodrigues.tolist(),
            "translation": cam.translation_m.tolist(),
            "fisheye": False,
        }
    doc["metadata"] = {"adjusted": False, "error": 0.0, **(metadata or {})}
    return tomli_w.dumps(doc)


def write_calibration(rig: Rig, path: str | Path, *, metadata: dict[str, object] | None = None) -> Path:
    return write_text_atomic(path, rig_to_toml(rig, metadata=metadata))


def read_calibration(path: str | Path, *, reader: str | None = None,
                     translation_unit: TranslationUnit = "m", registry: object | None = None) -> Rig:
    """Read a calibration with the reader plugin ``reader`` or the one claiming the file's suffix."""
    from spinemocap.plugin.registry import Registry

    path = Path(path)
    if not path.is_file():
        raise CalibrationError("calibration file not found", path=path)
    reg = registry if isinstance(registry, Registry) else Registry.load()
    if reader is None:
        matches = [e.record.name for e in reg.calibration_readers if path.suffix.lower() in e.record.suffixes]
        if not matches:
            known = sorted({s for e in reg.calibration_readers for s in e.record.suffixes})
            raise CalibrationError(f"no calibration reader for {path.suffix!r} files; readable: {', '.join(known)}", path=path)
        reader = matches[0]
    rig = reg.calibration_readers.get(reader).factory().read(path, translation_unit=translation_unit)
    if not isinstance(rig, Rig):
        raise CalibrationError(f"reader {reader!r} returned {type(rig).__name__}, not a Rig", path=path)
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
