"""Small helpers around the ``opensim`` Python package (imported lazily; an optional dependency)."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from spinemocap.errors import ExportError

FloatArray = NDArray[np.float64]


_FILE_SINK_REMOVED = False


def import_opensim() -> Any:
    """``import opensim`` or an :class:`ExportError` saying how to install it.

    The first call removes OpenSim's default log file sink, which would otherwise create
    ``opensim.log`` in the current directory at the first message: spinemocap writes files only
    where it is asked to. OpenSim's console messages are unaffected.
    """
    global _FILE_SINK_REMOVED
    try:
        import opensim
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ExportError(f"the OpenSim exporter needs the 'opensim' package "
                          f"(pip install 'spinemocap[opensim]'): {exc}") from None
    if not _FILE_SINK_REMOVED:
        opensim.Logger.removeFileSink()
        _FILE_SINK_REMOVED = True
    return opensim


def _set_level_silently(osim: Any, level: str) -> None:
    """``Logger.setLevelString`` announces the new level on stdout (C level); swallow that line."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            osim.Logger.setLevelString(level)
    finally:
        os.dup2(saved, 1)
        os.close(saved)


@contextmanager
def quiet_opensim(level: str = "Error") -> Iterator[Any]:
    """OpenSim's logger prints to stdout; keep it at ``level`` inside the block, then restore it."""
    osim = import_opensim()
    previous = osim.Logger.getLevelString()
    if previous == level:
        yield osim
        return
    osim.Logger.setLevelString(level)
    try:
        yield osim
    finally:
        _set_level_silently(osim, previous)


def vec3(values: FloatArray) -> Any:
    osim = import_opensim()
    v = np.asarray(values, dtype=float)
    return osim.Vec3(float(v[0]), float(v[1]), float(v[2]))


def euler_xyz(rotation: FloatArray) -> FloatArray:
    """Body-fixed X-Y-Z angles (rad) of a rotation matrix: OpenSim's ``orientation`` properties."""
    return np.asarray(Rotation.from_matrix(rotation).as_euler("XYZ"), dtype=float)


def matrix_from_euler_xyz(angles: FloatArray) -> FloatArray:
    return np.asarray(Rotation.from_euler("XYZ", np.asarray(angles, dtype=float)).as_matrix(), dtype=float)


def rotation_matrix(rotation: Any) -> FloatArray:
    """A ``SimTK::Rotation`` as a ``(3, 3)`` array."""
    mat = rotation.asMat33()
    return np.array([[mat.get(i, j) for j in range(3)] for i in range(3)], dtype=float)


def frame_in_ground(frame: Any, state: Any) -> tuple[FloatArray, FloatArray]:
    """``(R (3, 3), p (3,))`` of an OpenSim frame in ground."""
    transform = frame.getTransformInGround(state)
    return rotation_matrix(transform.R()), np.asarray(transform.p().to_numpy(), dtype=float)


def offset_frame_transform(frame: Any) -> tuple[FloatArray, FloatArray]:
    """``(R, p)`` of a PhysicalOffsetFrame relative to its parent (from its properties)."""
    osim = import_opensim()
    offset = osim.PhysicalOffsetFrame.safeDownCast(frame)
    if offset is None:
        return np.eye(3), np.zeros(3)
    return (matrix_from_euler_xyz(offset.get_orientation().to_numpy()),
            np.asarray(offset.get_translation().to_numpy(), dtype=float))
