"""The bodies a synthetic capture can film: the procedural torso, the ``anny`` body model, or a
user's mesh sequence.

Each is a :class:`SceneBody`: one mesh topology (``faces``, material coordinates of the
vertices) and, per instant, the surface the tape is attached to plus the mesh to render. The
procedural torso follows a :class:`~spinemocap.synth.body.SpinePose`; anny is posed from the
same poses (:mod:`spinemocap.synth.anny_body`); a mesh sequence follows its own frames (one
capture frame per mesh frame, linear interpolation within a frame for motion blur).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from spinemocap.errors import UsageError
from spinemocap.synth.body import BUILDS, BackSurface, BodyShape, SpinePose, TorsoMesh
from spinemocap.synth.mesh_body import (
    ChartAxis,
    MeshChart,
    MeshSurface,
    loop_subdivision,
    orient_outwards,
    triangulate,
    vertex_normals,
)
from spinemocap.synth.relief import BackRelief
from spinemocap.synth.tape import BodySurface, rest_pose

FloatArray = NDArray[np.float64]
BODIES = ("procedural", "anny")


class SceneBody(Protocol):
    """A body to render: fixed topology, a rest surface for laying the tape, per-instant frames."""

    @property
    def name(self) -> str: ...

    @property
    def shape(self) -> BodyShape: ...

    @property
    def faces(self) -> NDArray[np.int32]: ...

    @property
    def material_sa(self) -> FloatArray: ...

    @property
    def n_vertices(self) -> int: ...

    def rest_surface(self) -> BodySurface: ...

    def frame(self, pose: SpinePose, t_s: float) -> tuple[BodySurface, FloatArray, FloatArray]:
        """Surface, vertices (V, 3) and vertex normals (V, 3) at time ``t_s`` (pose ``pose``)."""
        ...


@dataclass(frozen=True, slots=True, eq=False)
class ProceduralBody:
    """The generalised-cylinder torso (:mod:`spinemocap.synth.body`)."""

    shape: BodyShape
    mesh: TorsoMesh
    name: str = "procedural"

    @property
    def faces(self) -> NDArray[np.int32]:
        return self.mesh.faces

    @property
    def material_sa(self) -> FloatArray:
        return np.stack([self.mesh.s, self.mesh.a], 1)

    @property
    def n_vertices(self) -> int:
        return self.mesh.n_vertices

    def rest_surface(self) -> BodySurface:
        return BackSurface(self.shape, rest_pose(self.shape))

    def frame(self, pose: SpinePose, t_s: float) -> tuple[BodySurface, FloatArray, FloatArray]:
        surface = BackSurface(self.shape, pose)
        vertices, normals = self.mesh.evaluate(surface)
        return surface, vertices, normals


def chart_axis_for(vertices: FloatArray) -> ChartAxis:
    """A back chart's axis from a standing body's rest vertices (Z up, back towards −Y).

    With ``H`` the body's height above its lowest vertex, s = 0 is at 52 % of ``H`` (about the
    iliac crests) and s = 1 at 87 % (about C7); the axis passes through the median ``x, y`` of
    the vertices between 55 % and 80 %.
    """
    v = np.asarray(vertices, dtype=float)
    z_lo, z_hi = float(v[:, 2].min()), float(v[:, 2].max())
    h = z_hi - z_lo
    band = v[(v[:, 2] > z_lo + 0.55 * h) & (v[:, 2] < z_lo + 0.80 * h)]
    return ChartAxis(x0_m=float(np.median(band[:, 0])), y0_m=float(np.median(band[:, 1])),
                     z0_m=z_lo + 0.52 * h, z1_m=z_lo + 0.87 * h)


class RefinedMesh:
    """A coarse mesh topology refined by ``levels`` Loop subdivisions, with its rest chart.

    ``shape`` is the procedural shape the motions are computed for (only its base height and
    length are used by mesh bodies).
    """

    def __init__(self, faces: NDArray[np.integer], rest_vertices: FloatArray, *, levels: int,
                 shape: BodyShape, axis: ChartAxis | None = None, a_limit: float = 1.1) -> None:
        rest = np.asarray(rest_vertices, dtype=float)
        tri = orient_outwards(rest, triangulate(faces))
        n = len(rest)
        mat: sp.csr_matrix = sp.identity(n, format="csr")
        for _ in range(levels):
            step, tri = loop_subdivision(tri, mat.shape[0])
            mat = (step @ mat).tocsr()
        self.subdivision = mat
        self.faces = tri
        self.shape = shape
        fine = mat @ rest
        self.axis = chart_axis_for(fine) if axis is None else axis
        self.chart = MeshChart(fine, tri, self.axis, a_limit=a_limit)
        self.material_sa = self.chart.sa
        self.length_m = self.axis.z1_m - self.axis.z0_m
        self._rest = fine

    @property
    def n_vertices(self) -> int:
        return int(self.subdivision.shape[0])

    def refine(self, coarse_vertices: FloatArray) -> tuple[MeshSurface, FloatArray, FloatArray]:
        v = np.asarray(self.subdivision @ np.asarray(coarse_vertices, dtype=float))
        n = vertex_normals(v, self.faces)
        return MeshSurface(self.chart, v, n, length_m=self.length_m), v, n

    def rest_surface(self) -> BodySurface:
        return MeshSurface(self.chart, self._rest, vertex_normals(self._rest, self.faces), length_m=self.length_m)


class MeshSequenceBody:
    """A user's mesh sequence (vertices ``(T, V, 3)`` in metres, Z up, back towards −Y).

    Capture frame ``f`` at ``rate_hz`` shows mesh frame ``f``; times between frames interpolate
    the vertices linearly. The tape is laid on frame 0.
    """

    name = "mesh-sequence"

    def __init__(self, vertices_m: FloatArray, faces: NDArray[np.integer], *, rate_hz: float,
                 levels: int = 1) -> None:
        v = np.asarray(vertices_m, dtype=float)
        if v.ndim != 3 or v.shape[2] != 3 or len(v) < 1:
            raise ValueError(f"mesh vertices must be (T, V, 3), got {v.shape}")
        self.vertices_m = v
        self.rate_hz = rate_hz
        z_lo = float(v[0, :, 2].min())
        h = float(v[0, :, 2].max()) - z_lo
        shape = BodyShape.from_seed(0)
        shape = BodyShape(length_m=0.35 * h, base_height_m=z_lo + 0.52 * h, half_width_m=shape.half_width_m,
                          half_depth_m=shape.half_depth_m, boxiness=shape.boxiness, lordosis_rad=shape.lordosis_rad)
        self._mesh = RefinedMesh(faces, v[0], levels=levels, shape=shape)
        self.shape = shape
        self.faces = self._mesh.faces
        self.material_sa = self._mesh.material_sa

    @property
    def n_frames(self) -> int:
        return len(self.vertices_m)

    @property
    def n_vertices(self) -> int:
        return self._mesh.n_vertices

    def rest_surface(self) -> BodySurface:
        return self._mesh.rest_surface()

    def frame(self, pose: SpinePose, t_s: float) -> tuple[BodySurface, FloatArray, FloatArray]:
        x = float(np.clip(t_s * self.rate_hz, 0.0, self.n_frames - 1))
        i = min(int(np.floor(x)), self.n_frames - 2) if self.n_frames > 1 else 0
        w = x - i if self.n_frames > 1 else 0.0
        coarse = self.vertices_m[i] if w == 0.0 else (1 - w) * self.vertices_m[i] + w * self.vertices_m[i + 1]
        return self._mesh.refine(coarse)


def make_body(kind: str, *, seed: int, build: str = "average", furrow_mm: float | None = None,
              mesh_sequence: str | Path | None = None, mesh_up: str = "+z", mesh_back: str = "-y",
              mesh_scale: float = 1.0, rate_hz: float, n_frames: int, rings: int, columns: int) -> SceneBody:
    """The body of a capture (raises :class:`UsageError` for bad choices).

    ``mesh_sequence`` wins over ``kind``; ``furrow_mm`` gives the procedural torso a relief
    (:meth:`BackRelief.typical`); ``build`` is the body build of the procedural torso or anny.
    """
    if build not in BUILDS:
        raise UsageError(f"unknown body build {build!r}; choose one of: {', '.join(BUILDS)}")
    if furrow_mm is not None and not 0.0 <= furrow_mm <= 20.0:
        raise UsageError(f"furrow depth must be in 0..20 mm, got {furrow_mm}")
    if mesh_sequence is not None:
        from spinemocap.io.mesh_sequence import load_mesh_sequence

        seq = load_mesh_sequence(mesh_sequence, up=mesh_up, back=mesh_back, scale=mesh_scale)
        if len(seq.vertices_m) < n_frames:
            raise UsageError(f"{mesh_sequence}: {len(seq.vertices_m)} mesh frames, {n_frames} requested")
        return MeshSequenceBody(seq.vertices_m, seq.faces, rate_hz=rate_hz)
    if kind == "procedural":
        relief = BackRelief() if furrow_mm is None else BackRelief.typical(furrow_mm)
        return ProceduralBody(BodyShape.from_seed(seed, build=build, relief=relief), TorsoMesh.build(rings, columns))
    if kind == "anny":
        if furrow_mm is not None:
            raise UsageError("--furrow-mm is for the procedural body; anny's furrow comes from the body model")
        from spinemocap.synth.anny_body import AnnyBody

        return AnnyBody.create(seed=seed, build=build)
    raise UsageError(f"unknown body {kind!r}; choose one of: {', '.join(BODIES)}")
