"""Parsing the Anipose/aniposelib and Pose2Sim calibration TOML (docs/data_model.md#calibration-files).

The project's own calibration format (:func:`spinemocap.io.calibration.rig_to_toml` writes it, track
files embed it), so the core parses it; the ``anipose-toml`` reader plugin calls :func:`read_anipose_toml`.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from spinemocap.errors import CalibrationError
from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.camera import matrix_to_rodrigues
from spinemocap.io._files import read_text_limited

MAX_IMAGE_PIXELS = 200_000_000
MAX_CAMERAS = 256
_UNIT_SCALE = {"m": 1.0, "mm": 1e-3}

MAX_CALIBRATION_BYTES = 5_000_000
MIN_FOCAL_PER_SIDE, MAX_FOCAL_PER_SIDE, MAX_FOCAL_RATIO = 0.05, 1000.0, 5.0
"""Plausible focal lengths: a multiple of the image's longer side, and at most this fx/fy ratio."""
MAX_CAMERA_SPREAD_M = 50.0
MIN_CAMERA_SPREAD_M = 0.02
"""A rig whose cameras are farther apart than this (or all closer) has its translations in the wrong unit."""
MIN_CAMERA_SEPARATION_M = 1e-6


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


def _only_numbers(value: Any) -> bool:
    """True if ``value`` is a number or (nested) lists of numbers: no strings, booleans or tables."""
    stack = [value]
    while stack:
        item = stack.pop()
        if isinstance(item, list):
            stack.extend(item)
        elif isinstance(item, bool) or not isinstance(item, (int, float)):
            return False
    return True


def _numbers(value: Any, shape: tuple[int, ...], where: str, path: Path) -> np.ndarray:
    if not _only_numbers(value):
        raise CalibrationError(f"{where} must be numbers of shape {shape}", path=path)
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise CalibrationError(f"{where} must be numbers of shape {shape}", path=path) from None
    if array.shape != shape:
        raise CalibrationError(f"{where} must have shape {shape}, got {array.shape}", path=path)
    if not np.all(np.isfinite(array)):
        raise CalibrationError(f"{where} contains a non-finite number", path=path)
    return array


def _flat_vector(value: Any) -> Any:
    """A (3, 1) column or (1, 3) row vector as a flat list (aniposelib and Pose2Sim accept both); else as given."""
    if isinstance(value, list) and all(isinstance(row, list) for row in value):
        if len(value) == 3 and all(len(row) == 1 for row in value):
            return [row[0] for row in value]
        if len(value) == 1 and len(value[0]) == 3:
            return list(value[0])
    return value


def _whole_pixels(value: Any) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, int):  # any size: no float() of huge TOML integers
        return value >= 1
    return isinstance(value, float) and math.isfinite(value) and value.is_integer() and value >= 1


def _label(table_name: str) -> str:
    """The table name as shown in messages (quoted when it has odd characters, e.g. a newline)."""
    return table_name if table_name.isprintable() and table_name.strip() == table_name else repr(table_name)


def _camera(table_name: str, table: dict[str, Any], path: Path, scale: float) -> Camera:
    label = _label(table_name)
    for key in ("size", "matrix", "distortions", "rotation", "translation"):
        if key not in table:
            raise CalibrationError(f"[{label}] is missing key {key!r}", path=path)
    name = table.get("name", table_name)
    if (not isinstance(name, str) or not name or not name.isprintable() or "/" in name or "\\" in name
            or name in (".", "..")):
        raise CalibrationError(f"[{label}].name must be a plain camera name, got {name!r}", path=path)
    size = table["size"]
    if not isinstance(size, list) or len(size) != 2 or not all(_whole_pixels(v) for v in size):
        raise CalibrationError(f"[{label}].size must be [width, height] in whole pixels", path=path)
    width, height = int(size[0]), int(size[1])
    if width * height > MAX_IMAGE_PIXELS or width > 100_000 or height > 100_000:
        raise CalibrationError(f"[{label}].size {width}×{height} is larger than any supported camera", path=path)
    matrix = _numbers(table["matrix"], (3, 3), f"[{label}].matrix", path)
    if matrix[0, 0] <= 0 or matrix[1, 1] <= 0 or not np.allclose(matrix[2], [0, 0, 1]) or matrix[1, 0] != 0:
        raise CalibrationError(
            f"[{label}].matrix is not an intrinsic matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0",
            path=path,
        )
    fx, fy, cx, cy = matrix[0, 0], matrix[1, 1], matrix[0, 2], matrix[1, 2]
    longest = max(width, height)
    if not (MIN_FOCAL_PER_SIDE * longest <= min(fx, fy) and max(fx, fy) <= MAX_FOCAL_PER_SIDE * longest
            and max(fx, fy) <= MAX_FOCAL_RATIO * min(fx, fy)):
        raise CalibrationError(
            f"[{label}].matrix has implausible focal lengths fx = {fx:.6g}, fy = {fy:.6g} px for a {width}×{height} "
            f"image (expected {MIN_FOCAL_PER_SIDE:g}–{MAX_FOCAL_PER_SIDE:g}× the longer side, fx/fy within "
            f"1/{MAX_FOCAL_RATIO:g}–{MAX_FOCAL_RATIO:g}); recalibrate the intrinsics", path=path)
    if not (-width <= cx <= 2 * width and -height <= cy <= 2 * height):
        raise CalibrationError(f"[{label}].matrix principal point ({cx:.6g}, {cy:.6g}) lies far outside the "
                               f"{width}×{height} image; recalibrate the intrinsics", path=path)
    fisheye = table.get("fisheye", False)
    if not isinstance(fisheye, bool):
        raise CalibrationError(f"[{label}].fisheye must be true or false, got {fisheye!r}", path=path)
    dist_raw = table["distortions"]
    n_dist = len(dist_raw) if isinstance(dist_raw, list) else -1
    if fisheye and n_dist != 4:
        raise CalibrationError(f"[{label}].distortions of a fisheye camera must have 4 coefficients (k1, k2, k3, k4)",
                               path=path)
    if n_dist not in (4, 5):
        raise CalibrationError(f"[{label}].distortions must have 4 or 5 coefficients (k1, k2, p1, p2[, k3])", path=path)
    dist = _numbers(dist_raw, (n_dist,), f"[{label}].distortions", path)
    rotation_raw = table["rotation"]
    rot = np.array(rotation_raw, dtype=object)
    if rot.shape in ((3, 1), (1, 3)):  # a column vector, as some Pose2Sim files write it
        rotation_raw = _flat_vector(rotation_raw)
        rot = np.array(rotation_raw, dtype=object)
    if rot.shape == (3, 3):
        matrix_r = _numbers(rotation_raw, (3, 3), f"[{label}].rotation", path)
        if not (np.all(np.abs(matrix_r) <= 1.0 + 1e-5)  # before the products: no overflow
                and np.allclose(matrix_r @ matrix_r.T, np.eye(3), atol=1e-5) and np.linalg.det(matrix_r) > 0):
            raise CalibrationError(f"[{label}].rotation is a 3×3 matrix but not a rotation", path=path)
        rvec = matrix_to_rodrigues(matrix_r)
    else:
        rvec = _numbers(rotation_raw, (3,), f"[{label}].rotation (Rodrigues vector)", path)
        if np.any(np.abs(rvec) > 100) or np.linalg.norm(rvec) > 100:
            raise CalibrationError(f"[{label}].rotation is not a plausible Rodrigues vector", path=path)
    tvec = _numbers(_flat_vector(table["translation"]), (3,), f"[{label}].translation", path) * scale
    return Camera(name=name, size_px=(width, height), matrix=matrix, distortion=dist,
                  rotation_rodrigues=rvec, translation_m=tvec, fisheye=fisheye)


def read_anipose_toml(path: str | Path, *, translation_unit: str = "m") -> Rig:
    """Read an Anipose/Pose2Sim calibration; camera tables in numeric order (``cam_2`` < ``cam_10``)."""
    path = Path(path)
    text = read_text_limited(path, max_bytes=MAX_CALIBRATION_BYTES, error=CalibrationError, kind="calibration")
    return rig_from_toml(text, path=path, translation_unit=translation_unit)


def rig_from_toml(text: str, *, path: str | Path, translation_unit: str = "m") -> Rig:
    """Parse calibration TOML text; ``path`` names its source in error messages."""
    path = Path(path)
    if translation_unit not in _UNIT_SCALE:
        raise CalibrationError(f"translation unit {translation_unit!r}; choose one of: m, mm", path=path)
    try:
        doc = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise CalibrationError(f"not valid TOML: {exc}", path=path) from None
    tables = {k: v for k, v in doc.items() if k != "metadata" and isinstance(v, dict)}
    stray = [k for k, v in doc.items() if k != "metadata" and not isinstance(v, dict)]
    if stray:
        hint = (" — this looks like an Anipose config.toml; pass the calibration.toml it produced"
                if "project" in doc or "calibration" in tables else "")
        raise CalibrationError(f"unexpected top-level key {stray[0]!r} (cameras are tables like [cam_0]){hint}",
                               path=path)
    if not tables:
        raise CalibrationError("no camera tables (expected [cam_0], [cam_1], …)", path=path)
    if len(tables) > MAX_CAMERAS:
        raise CalibrationError(f"{len(tables)} camera tables; at most {MAX_CAMERAS} are supported", path=path)
    scale = _UNIT_SCALE[translation_unit]
    cameras = [_camera(name, tables[name], path, scale) for name in sorted(tables, key=natural_key)]
    seen: dict[str, str] = {}
    for table_name, cam in zip(sorted(tables, key=natural_key), cameras, strict=True):
        if cam.name in seen:
            raise CalibrationError(
                f"[{_label(table_name)}].name {cam.name!r} duplicates the name of [{_label(seen[cam.name])}]",
                path=path,
            )
        seen[cam.name] = table_name
    rig = Rig(tuple(cameras))
    check_rig_plausible(rig, path=path, translation_unit=translation_unit)
    return rig


def check_rig_plausible(rig: Rig, *, path: str | Path, translation_unit: str = "m") -> None:
    """Fail with a one-line :class:`CalibrationError` naming the fix for a rig no real capture has.

    Cameras all at one pose (a file of intrinsics only, e.g. every camera at the identity), two cameras
    at the same centre, and rigs spread over more than ``MAX_CAMERA_SPREAD_M`` (translations in
    millimetres read as metres) or less than ``MIN_CAMERA_SPREAD_M`` (metres read as millimetres).
    """
    if len(rig) < 2:
        return
    centres = rig.centres_m  # (C, 3)
    distance = np.linalg.norm(centres[:, None] - centres[None], axis=-1)  # (C, C)
    rotations = np.stack([c.rotation for c in rig])
    if np.all(distance < MIN_CAMERA_SEPARATION_M) and np.allclose(rotations, rotations[0], atol=1e-9):
        raise CalibrationError(
            "every camera has the same pose (rotation and translation"
            + (" all zero" if np.allclose(rotations, np.eye(3)) and np.allclose(centres, 0) else "")
            + "): the file holds intrinsics only; calibrate the extrinsics (e.g. spinemocap calibrate board)",
            path=path)
    apart = distance.copy()
    np.fill_diagonal(apart, np.inf)
    i, j = sorted(np.unravel_index(np.argmin(apart), apart.shape))
    if apart[i, j] < MIN_CAMERA_SEPARATION_M:
        raise CalibrationError(f"cameras {rig[i].name!r} and {rig[j].name!r} are at the same place; "
                               "recalibrate the extrinsics", path=path)
    spread = float(distance.max())
    if spread > MAX_CAMERA_SPREAD_M and translation_unit == "m":
        raise CalibrationError(
            f"cameras are up to {spread:.4g} m apart, implausible for a capture volume: the translations are "
            "probably in millimetres (Anipose writes the board's unit); pass --translation-unit mm", path=path)
    if spread < MIN_CAMERA_SPREAD_M and translation_unit == "mm":
        raise CalibrationError(
            f"cameras are at most {spread * 1000:.4g} mm apart with --translation-unit mm: the translations are "
            "probably in metres; pass --translation-unit m", path=path)

