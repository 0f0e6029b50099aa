"""Where the vertebrae of the generated spine model sit under the tape (NumPy only).

Given the tape in the reference frame (:class:`~spinemocap.export.tape_geometry.TapeShape`, OpenSim
frame) and the levels it spans (caudal first, ``levels[0]`` under row 1, ``levels[-1]`` under the
last row):

* **level centres** along the tape: ``σ_k = L · P_k / P_K`` with ``P_k`` the cumulative nominal
  pitch (:data:`~spinemocap.export.opensim.spine_levels.PITCH_MM`) from ``levels[0]`` to ``levels[k]``, so
  the model's segment lengths are the nominal ones scaled by ``L / P_K`` (``scale``);
* **joints** between levels ``k−1`` and ``k`` at arc ``j_k = (σ_{k−1} + σ_k) / 2`` and depth
  ``skin_depth_m`` (times ``scale``) anterior of the tape midline: ``J_k = C(j_k) + d · X(j_k)``;
* **bodies**: the lowest level's body (the root) at ``C(σ_0) + d · X(σ_0)``, every other body's
  origin at its lower joint, with the local frame's axes (X anterior, Y cranial, Z right) there;
  in the model's default pose the spine therefore has the reference frame's shape, and every joint
  angle is 0 in the reference frame;
* **markers**: each row belongs to the body whose arc interval ``[j_k, j_{k+1})`` holds the row's
  arc; a dot's marker sits at its reference position expressed in that body's frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.export.opensim.spine_levels import BODY_NAMES, PITCH_MM, check_levels, joint_name
from spinemocap.export.tape_geometry import TapeShape
from spinemocap.layout import TapeLayout

FloatArray = NDArray[np.float64]

DEFAULT_SKIN_DEPTH_M = 0.07
"""Nominal depth of the intervertebral joint centres under the skin over the spinous processes."""


@dataclass(frozen=True, slots=True, eq=False)
class SpineGeometry:
    """Bodies, joints and markers of a spine model in its default pose (OpenSim ground frame).

    levels : (K,) vertebral levels, caudal first
    body_names : (K,)
    origins_m : (K, 3) body origins
    axes : (K, 3, 3) body axes (columns X anterior, Y cranial, Z right)
    level_arc_m : (K,) level centres along the tape midline
    joint_arc_m : (K − 1,) joints along the tape midline
    marker_body : (D,) index of each dot's body
    marker_location_m : (D, 3) each dot in its body's frame
    scale : model length / nominal length
    """

    levels: tuple[str, ...]
    body_names: tuple[str, ...]
    origins_m: FloatArray
    axes: FloatArray
    level_arc_m: FloatArray
    joint_arc_m: FloatArray
    marker_body: NDArray[np.int64]
    marker_location_m: FloatArray
    scale: float

    @property
    def joint_names(self) -> tuple[str, ...]:
        """``<upper>_<lower>`` per joint, caudal first (K − 1,)."""
        return tuple(joint_name(a, b) for a, b in zip(self.levels[:-1], self.levels[1:], strict=True))

    def relative_joint_frames(self) -> tuple[FloatArray, FloatArray]:
        """Joint ``k`` in its parent body: locations ``(K−1, 3)`` and rotations ``(K−1, 3, 3)``."""
        parent_axes = self.axes[:-1]
        offsets = self.origins_m[1:] - self.origins_m[:-1]
        locations = np.einsum("kji,kj->ki", parent_axes, offsets)
        rotations = np.einsum("kji,kjl->kil", parent_axes, self.axes[1:])
        return locations, rotations


def nominal_arcs(levels: tuple[str, ...]) -> FloatArray:
    """Cumulative nominal pitch (mm) of each level above ``levels[0]`` (0 for the first)."""
    return np.concatenate([[0.0], np.cumsum([PITCH_MM[level] for level in levels[1:]])])


def row_arcs_to_bodies(row_arc_m: FloatArray, joint_arc_m: FloatArray) -> NDArray[np.int64]:
    """Body index of each row: the number of joints at or below the row's arc."""
    return np.searchsorted(joint_arc_m, row_arc_m, side="right").astype(np.int64)


def generated_geometry(shape: TapeShape, reference_m: FloatArray, layout: TapeLayout,
                       levels: tuple[str, ...], *, skin_depth_m: float = DEFAULT_SKIN_DEPTH_M,
                       level_arc_m: FloatArray | None = None) -> SpineGeometry:
    """The spine under the tape (see the module docstring).

    Parameters
    ----------
    shape : TapeShape
        The tape in the reference frame.
    reference_m : (D, 3) ndarray
        Every dot in the reference frame (OpenSim frame, metres, no NaN).
    layout : TapeLayout
    levels : tuple of str
        Consecutive levels, caudal first, ``levels[0]`` under row 1 and ``levels[-1]`` under the
        last row.
    skin_depth_m : float
        Joint depth under the skin for a nominal-size spine (scaled with the spine).
    level_arc_m : (K,) ndarray, optional
        Level centres along the tape, overriding the nominal proportions (synthetic subjects).
    """
    levels = check_levels(levels)
    nominal = nominal_arcs(levels)
    scale = shape.length_m / (nominal[-1] / 1000.0)
    level_arc = shape.length_m * nominal / nominal[-1] if level_arc_m is None else np.asarray(level_arc_m, float)
    if level_arc.shape != (len(levels),) or np.any(np.diff(level_arc) <= 0):
        raise ValueError("level_arc_m must be increasing, one per level")
    joint_arc = 0.5 * (level_arc[:-1] + level_arc[1:])
    body_arc = np.concatenate([[level_arc[0]], joint_arc])
    axes = shape.frames(body_arc)
    depth = skin_depth_m * scale
    origins = shape.position(body_arc) + depth * axes[:, :, 0]
    row_body = row_arcs_to_bodies(shape.row_arc_m, joint_arc)
    marker_body = row_body[layout.rows - 1]
    offsets = np.asarray(reference_m, dtype=float) - origins[marker_body]
    locations = np.einsum("dji,dj->di", axes[marker_body], offsets)
    return SpineGeometry(
        levels=levels, body_names=tuple(BODY_NAMES[level] for level in levels), origins_m=origins, axes=axes,
        level_arc_m=level_arc, joint_arc_m=joint_arc, marker_body=marker_body, marker_location_m=locations,
        scale=float(scale),
    )
