"""Triangle-mesh bodies (a parametric body model or a user's scans) as tape-carrying surfaces.

A mesh body keeps one topology over time. Its coarse input mesh is refined by Loop subdivision
(a fixed sparse matrix ``S``, so every frame's refined vertices are ``S @ V``). The back gets a
*chart*: on the rest frame, each refined vertex has cylindrical coordinates about a vertical
axis through the torso,

    s = (z − z₀) / (z₁ − z₀),    a = atan2(x − x₀, −(y − y₀)),

(``a = 0`` faces −Y, the cameras; ``a > 0`` towards +X), and the back-facing triangles with
``|a| ≤ a_limit`` form a height field over ``(s, a)``. A point ``(s, a)`` is located once in
that triangulation (face and barycentric weights, the outermost triangle where several cover
it) and then follows the skin: in any frame it is the same barycentric combination of the
deformed triangle, so tape vertices and hole centres lie exactly on the rendered mesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def triangulate(faces: NDArray[np.integer]) -> NDArray[np.int32]:
    """Triangles (F', 3) from triangles or quads (F, 3|4) (quads split along 0–2)."""
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] not in (3, 4):
        raise ValueError(f"faces must be (F, 3) or (F, 4), got {f.shape}")
    if f.shape[1] == 3:
        return f.astype(np.int32)
    return np.concatenate([f[:, [0, 1, 2]], f[:, [0, 2, 3]]]).astype(np.int32)


def loop_subdivision(faces: NDArray[np.int32], n_vertices: int) -> tuple[sp.csr_matrix, NDArray[np.int32]]:
    """One step of Loop subdivision as a sparse map ``(V + E, V)`` and the new faces (4F, 3).

    Interior edges get ``3/8 (a + b) + 1/8 (c + d)``, boundary edges ``(a + b) / 2``; old interior
    vertices ``(1 − nβ) v + β Σ neighbours`` (Warren's β), boundary vertices ``3/4 v + 1/8 (p + q)``.
    """
    f = np.asarray(faces, dtype=np.int64)
    n_f = len(f)
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # (3F, 2), edge k of face i at k*F+i
    opposite = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    key = np.sort(half, axis=1)
    edges, edge_of_half, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    edge_of_half = edge_of_half.ravel()
    n_e = len(edges)
    boundary_edge = counts == 1
    rows, cols, vals = [], [], []
    # edge points
    e_ids = n_vertices + np.arange(n_e)
    w_end = np.where(boundary_edge, 0.5, 0.375)
    for end in (0, 1):
        rows.append(e_ids)
        cols.append(edges[:, end])
        vals.append(w_end)
    interior_half = ~boundary_edge[edge_of_half]
    rows.append(n_vertices + edge_of_half[interior_half])
    cols.append(opposite[interior_half])
    vals.append(np.full(int(interior_half.sum()), 0.125))
    # vertex points
    nb = sp.coo_matrix((np.ones(2 * n_e), (np.concatenate([edges[:, 0], edges[:, 1]]),
                                            np.concatenate([edges[:, 1], edges[:, 0]]))),
                       shape=(n_vertices, n_vertices)).tocsr()
    valence = np.asarray(nb.sum(axis=1)).ravel()
    on_boundary = np.zeros(n_vertices, bool)
    on_boundary[edges[boundary_edge].ravel()] = True
    beta = np.where(valence > 3, 3.0 / (8.0 * np.maximum(valence, 1)), 3.0 / 16.0)
    nb_coo = nb.tocoo()
    interior_pair = ~on_boundary[nb_coo.row]
    rows.append(nb_coo.row[interior_pair])
    cols.append(nb_coo.col[interior_pair])
    vals.append(beta[nb_coo.row[interior_pair]])
    be = edges[boundary_edge]
    rows += [be[:, 0], be[:, 1]]
    cols += [be[:, 1], be[:, 0]]
    vals += [np.full(len(be), 0.125), np.full(len(be), 0.125)]
    self_w = np.where(on_boundary, 0.75, 1.0 - valence * beta)
    self_w[valence == 0] = 1.0
    rows.append(np.arange(n_vertices))
    cols.append(np.arange(n_vertices))
    vals.append(self_w)
    mat = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                        shape=(n_vertices + n_e, n_vertices)).tocsr()
    m = (n_vertices + edge_of_half).reshape(3, n_f).T  # (F, 3): midpoints of edges 01, 12, 20
    new_faces = np.concatenate([np.stack([f[:, 0], m[:, 0], m[:, 2]], 1), np.stack([f[:, 1], m[:, 1], m[:, 0]], 1),
                                np.stack([f[:, 2], m[:, 2], m[:, 1]], 1), m]).astype(np.int32)
    return mat, new_faces


def vertex_normals(vertices: FloatArray, faces: NDArray[np.int32]) -> FloatArray:
    """Area-weighted unit vertex normals (V, 3) (faces counter-clockwise seen from outside)."""
    v = np.asarray(vertices, dtype=float)
    tri = v[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)


def orient_outwards(vertices: FloatArray, faces: NDArray[np.int32]) -> NDArray[np.int32]:
    """``faces`` flipped if the mesh's signed volume is negative (inward winding)."""
    tri = np.asarray(vertices, dtype=float)[faces]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    return faces if volume >= 0 else faces[:, ::-1].copy()


@dataclass(frozen=True, slots=True)
class ChartAxis:
    """The vertical axis of a back chart: ``x₀, y₀`` (m) and the levels ``z₀, z₁`` of s = 0, 1."""

    x0_m: float
    y0_m: float
    z0_m: float
    z1_m: float

    def coords(self, vertices: FloatArray) -> FloatArray:
        """Chart coordinates ``(s, a)`` (V, 2) of points (V, 3)."""
        v = np.asarray(vertices, dtype=float)
        s = (v[:, 2] - self.z0_m) / (self.z1_m - self.z0_m)
        a = np.arctan2(v[:, 0] - self.x0_m, -(v[:, 1] - self.y0_m))
        return np.stack([s, a], axis=1)


class MeshChart:
    """Point location in the back's ``(s, a)`` chart of a rest mesh (see the module docstring).

    Parameters
    ----------
    rest_vertices : (V, 3) ndarray
        Refined rest-frame vertices.
    faces : (F, 3) int32
    axis : ChartAxis
    a_limit : float
        Half-range of ``a`` covered (rad).
    """

    def __init__(self, rest_vertices: FloatArray, faces: NDArray[np.int32], axis: ChartAxis, *,
                 a_limit: float = 1.1, cell: tuple[float, float] = (0.01, 0.02)) -> None:
        self.axis = axis
        self.a_limit = a_limit
        self.faces = faces
        v = np.asarray(rest_vertices, dtype=float)
        self.sa = axis.coords(v)  # (V, 2)
        tri_sa = self.sa[faces]  # (F, 3, 2)
        tri = v[faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        centre = tri.mean(axis=1)
        radial = centre - np.array([axis.x0_m, axis.y0_m, 0.0])
        radial[:, 2] = 0.0
        facing = np.einsum("ij,ij->i", fn, radial) > 0
        span_a = np.ptp(tri_sa[:, :, 1], axis=1)
        keep = facing & (span_a < 0.5) & (np.abs(tri_sa[:, :, 1]).min(axis=1) <= a_limit + 0.05) \
            & (tri_sa[:, :, 0].max(axis=1) >= -0.05) & (tri_sa[:, :, 0].min(axis=1) <= 1.05)
        self._faces_idx = np.flatnonzero(keep)
        self._tri_sa = tri_sa[keep]
        self._radius = np.linalg.norm(radial[keep, :2], axis=1)
        self._cell = np.asarray(cell, dtype=float)
        lo = self._tri_sa.min(axis=1)
        hi = self._tri_sa.max(axis=1)
        self._origin = lo.min(axis=0)
        i0 = np.floor((lo - self._origin) / self._cell).astype(np.int64)
        i1 = np.floor((hi - self._origin) / self._cell).astype(np.int64)
        self._shape = i1.max(axis=0) + 1
        span = i1 - i0
        pairs_cell, pairs_tri = [], []
        for di in range(int(span[:, 0].max()) + 1):
            for dj in range(int(span[:, 1].max()) + 1):
                ok = (span[:, 0] >= di) & (span[:, 1] >= dj)
                idx = np.flatnonzero(ok)
                pairs_cell.append((i0[idx, 0] + di) * self._shape[1] + i0[idx, 1] + dj)
                pairs_tri.append(idx)
        cells = np.concatenate(pairs_cell)
        tris = np.concatenate(pairs_tri)
        order = np.argsort(cells, kind="stable")
        self._bucket_tris = tris[order]
        n_cells = int(self._shape[0] * self._shape[1])
        self._start = np.searchsorted(cells[order], np.arange(n_cells))
        self._end = np.searchsorted(cells[order], np.arange(n_cells), side="right")
        self._cache: dict[bytes, tuple[IntArray, FloatArray]] = {}

    def locate(self, s: FloatArray, a: FloatArray) -> tuple[IntArray, FloatArray]:
        """Face ids (N,) (−1 where off the chart) and barycentric weights (N, 3) of points ``(s, a)``."""
        q = np.stack(np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(a, dtype=float)), -1).reshape(-1, 2)
        key = q.tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        result = self._locate(q)
        if len(self._cache) < 64:
            self._cache[key] = result
        return result

    def _locate(self, q: FloatArray) -> tuple[IntArray, FloatArray]:
        n = len(q)
        faces = np.full(n, -1, np.int64)
        bary = np.full((n, 3), np.nan)
        ij = np.floor((q - self._origin) / self._cell).astype(np.int64)
        inside = (ij >= 0).all(axis=1) & (ij < self._shape).all(axis=1)
        for chunk in np.array_split(np.flatnonzero(inside), max(1, int(inside.sum()) // 20000)):
            if not len(chunk):
                continue
            cell = ij[chunk, 0] * self._shape[1] + ij[chunk, 1]
            start, count = self._start[cell], self._end[cell] - self._start[cell]
            m = int(count.max()) if len(count) else 0
            if m == 0:
                continue
            slot = np.arange(m)[None, :]
            valid = slot < count[:, None]
            cand = self._bucket_tris[np.minimum(start[:, None] + slot, len(self._bucket_tris) - 1)]  # (Q, M)
            t = self._tri_sa[cand]  # (Q, M, 3, 2)
            p = q[chunk][:, None, :]
            e1, e2, d = t[:, :, 1] - t[:, :, 0], t[:, :, 2] - t[:, :, 0], p - t[:, :, 0]
            det = e1[..., 0] * e2[..., 1] - e1[..., 1] * e2[..., 0]
            det = np.where(np.abs(det) > 1e-18, det, np.nan)
            b1 = (d[..., 0] * e2[..., 1] - d[..., 1] * e2[..., 0]) / det
            b2 = (e1[..., 0] * d[..., 1] - e1[..., 1] * d[..., 0]) / det
            b0 = 1.0 - b1 - b2
            worst = np.minimum(np.minimum(b0, b1), b2)
            worst = np.where(valid & np.isfinite(worst), worst, -np.inf)
            contains = worst >= -1e-9
            # outermost containing triangle; otherwise the least-outside candidate (chart edges)
            score = np.where(contains, 1.0 + self._radius[cand], worst)
            best = np.argmax(score, axis=1)
            rows = np.arange(len(chunk))
            ok = np.isfinite(worst[rows, best]) & (worst[rows, best] > -0.05)
            sel = chunk[ok]
            faces[sel] = self._faces_idx[cand[rows, best]][ok]
            bary[sel] = np.stack([b0, b1, b2], -1)[rows, best][ok]
        return faces, bary


class MeshSurface:
    """One frame of a mesh body as a :class:`~spinemocap.synth.tape.BodySurface`.

    ``vertices``/``normals`` (V, 3) are the refined mesh of that frame; points ``(s, a)`` are
    located in the rest chart and follow the skin (the same barycentric weights).
    """

    def __init__(self, chart: MeshChart, vertices: FloatArray, normals: FloatArray, *, length_m: float) -> None:
        self.chart = chart
        self.vertices = vertices
        self.vertex_normals = normals
        self.length_m = length_m
        self.a_limit = chart.a_limit

    def _interp(self, values: FloatArray, s: FloatArray, a: FloatArray) -> FloatArray:
        shape = np.broadcast_shapes(np.shape(s), np.shape(a))
        faces, bary = self.chart.locate(s, a)
        out = np.full((len(faces), 3), np.nan)
        ok = faces >= 0
        tri = self.chart.faces[faces[ok]]  # (N, 3)
        out[ok] = np.einsum("nk,nkj->nj", bary[ok], values[tri])
        return out.reshape(*shape, 3)

    def points(self, s: FloatArray, a: FloatArray) -> FloatArray:
        """Surface points (..., 3) at chart coordinates (NaN off the chart)."""
        return self._interp(self.vertices, s, a)

    def normals(self, s: FloatArray, a: FloatArray) -> FloatArray:
        """Interpolated unit vertex normals (..., 3)."""
        n = self._interp(self.vertex_normals, s, a)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)
