"""The tape attached to the skin: tape-plane millimetres → the body's material coordinates.

On the rest pose the tape is laid without stretch: its ``y`` (along, from the caudal end) is arc
length along the back's midline (``a = 0``) from ``start_m`` (the arc length of the midline from
the bottom ring to the tape's row 1), and its ``x`` (across, negative = subject's left = −X) is
arc length along the body's cross-section ring at that level. The resulting material coordinates
``(s, a)`` are fixed for the whole sequence, so the tape and its holes move and stretch with the
skin. The rendered tape is the surface lifted by ``thickness_m`` along the normal; ground-truth
hole centres are the same map applied to the layout's dot coordinates.

Any body surface with ``points(s, a)`` and ``normals(s, a)`` works (:class:`BodySurface`): the
procedural torso, or a mesh body's chart (:mod:`spinemocap.synth.mesh_body`), whose ``a`` range
is narrower (``a_limit``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from spinemocap.layout import TapeLayout
from spinemocap.synth.body import BackSurface, BodyShape, SpinePose

FloatArray = NDArray[np.float64]

_S_GRID = np.linspace(0.0, 1.0, 4097)
_A_GRID = np.linspace(-np.pi / 2, np.pi / 2, 2049)


class BodySurface(Protocol):
    """What the tape needs of a body at one instant."""

    @property
    def a_limit(self) -> float: ...

    @property
    def length_m(self) -> float: ...

    def points(self, s: FloatArray, a: FloatArray) -> FloatArray: ...

    def normals(self, s: FloatArray, a: FloatArray) -> FloatArray: ...


def rest_pose(shape: BodyShape) -> SpinePose:
    return SpinePose(pelvis_m=(0.0, 0.0, shape.base_height_m), pelvis_rotvec=(0.0, 0.0, 0.0),
                     flexion_rad=0.0, lateral_rad=0.0, twist_rad=0.0)


def _rest_surface(body: BodyShape | BodySurface) -> BodySurface:
    return BackSurface(body, rest_pose(body)) if isinstance(body, BodyShape) else body


def tape_plane_to_material(body: BodyShape | BodySurface, xy_m: FloatArray, *, start_m: float
                           ) -> tuple[FloatArray, FloatArray]:
    """Material coordinates ``(s, a)`` (N,), (N,) of tape-plane points ``xy_m (N, 2)`` in metres.

    ``body`` is a procedural :class:`BodyShape` (laid on its rest pose) or a rest surface.
    """
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    rest = _rest_surface(body)
    a_grid = _A_GRID if rest.a_limit >= np.pi / 2 else np.linspace(-rest.a_limit, rest.a_limit, 1025)
    mid = rest.points(_S_GRID, np.zeros_like(_S_GRID))
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(mid, axis=0), axis=1))])
    along = start_m + xy[:, 1]
    if along.min() < 0 or along.max() > arc[-1]:
        raise ValueError(f"tape spans {along.min():.3f}..{along.max():.3f} m of a {arc[-1]:.3f} m back")
    s = np.interp(along, arc, _S_GRID)
    unique_s, row = np.unique(s, return_inverse=True)
    ring = rest.points(unique_s[:, None], a_grid[None, :])  # (U, A, 3)
    seg = np.linalg.norm(np.diff(ring, axis=1), axis=2)  # (U, A-1)
    cum = np.concatenate([np.zeros((len(unique_s), 1)), np.cumsum(seg, axis=1)], axis=1)
    centre = len(a_grid) // 2
    signed = cum - cum[:, centre : centre + 1]  # arc length from the midline, (U, A)
    # one monotone search over all rows at once: offset each row by a large constant
    big = 10.0 * (np.abs(signed).max() + np.abs(xy[:, 0]).max() + 1.0)
    flat = (signed + big * np.arange(len(unique_s))[:, None]).ravel()
    query = xy[:, 0] + big * row
    hi = np.clip(np.searchsorted(flat, query), 1, flat.size - 1)
    lo = hi - 1
    frac = (query - flat[lo]) / (flat[hi] - flat[lo])
    if np.abs(xy[:, 0]).max() > np.abs(signed[:, [0, -1]]).min():
        raise ValueError("the tape is wider than the back's chart")
    a_flat = np.tile(a_grid, len(unique_s))
    a = a_flat[lo] + frac * (a_flat[hi] - a_flat[lo])
    return s, a


@dataclass(frozen=True, slots=True, eq=False)
class TapeModel:
    """The tape's mesh and holes in material coordinates.

    Parameters
    ----------
    uv_mm : (N, 2) ndarray
        Tape-plane coordinates of the mesh vertices (mm), passed to the shader for analytic holes.
    s, a : (N,) ndarray
        Material coordinates of the mesh vertices.
    faces : (F, 3) int32
    hole_uv_mm : (D, 2) ndarray
        Hole centres in the tape plane (the layout's ``xy_mm``).
    hole_s, hole_a : (D,) ndarray
    hole_radius_mm : float
    thickness_m : float
    """

    uv_mm: FloatArray
    s: FloatArray
    a: FloatArray
    faces: NDArray[np.int32]
    hole_uv_mm: FloatArray
    hole_s: FloatArray
    hole_a: FloatArray
    hole_radius_mm: float
    thickness_m: float

    @classmethod
    def build(cls, shape: BodyShape | BodySurface, layout: TapeLayout, *, start_m: float, step_mm: float = 1.0,
              end_margin_mm: float = 12.0, thickness_m: float = 0.0005) -> TapeModel:
        half_w = layout.tape_width_mm / 2
        y0 = float(layout.xy_mm[:, 1].min()) - end_margin_mm
        y1 = float(layout.xy_mm[:, 1].max()) + end_margin_mm
        nx = int(np.ceil(2 * half_w / step_mm)) + 1
        ny = int(np.ceil((y1 - y0) / step_mm)) + 1
        gx, gy = np.meshgrid(np.linspace(-half_w, half_w, nx), np.linspace(y0, y1, ny))
        uv = np.stack([gx.ravel(), gy.ravel()], axis=1)
        idx = np.arange(nx * ny).reshape(ny, nx)
        a0, a1, b0, b1 = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
        faces = np.concatenate([np.stack([a0, a1, b0], -1).reshape(-1, 3),
                                np.stack([a1, b1, b0], -1).reshape(-1, 3)]).astype(np.int32)
        rest = _rest_surface(shape)
        s, a = tape_plane_to_material(rest, uv / 1000.0, start_m=start_m)
        hs, ha = tape_plane_to_material(rest, layout.xy_mm / 1000.0, start_m=start_m)
        return cls(uv_mm=uv, s=s, a=a, faces=faces, hole_uv_mm=np.array(layout.xy_mm, dtype=float),
                   hole_s=hs, hole_a=ha, hole_radius_mm=layout.dot_diameter_mm / 2, thickness_m=thickness_m)

    def vertices(self, surface: BodySurface) -> tuple[FloatArray, FloatArray]:
        """Tape vertex positions and normals (N, 3) of one frame (lifted by the thickness)."""
        n = surface.normals(self.s, self.a)
        return surface.points(self.s, self.a) + self.thickness_m * n, n

    def holes(self, surface: BodySurface) -> tuple[FloatArray, FloatArray]:
        """Ground-truth hole centres on the tape's outer surface and their normals, (D, 3)."""
        n = surface.normals(self.hole_s, self.hole_a)
        return surface.points(self.hole_s, self.hole_a) + self.thickness_m * n, n
