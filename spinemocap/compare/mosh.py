"""A MoSh-style baseline emulated on synthetic data: a smooth body fit to sparse markers.

The paper compares the tape with MoSh (a body model fitted to sparse Vicon markers, the tape
texture registered on the fitted body). Neither SMPL's licensed model files nor Vicon data can be
assumed here, so the experiment is emulated on a synthetic capture's own mesh sequence:

1. **Markers.** ``M`` "Vicon" markers (default 12) are mesh vertices of the reference frame,
   chosen by farthest-point sampling over the vertices that lie at least ``exclude_mm`` (default
   60 mm) from every tape dot (markers are not placed on the tape); the first is the vertex
   farthest from the tape. On every frame their positions are the true vertex positions plus
   isotropic Gaussian noise of ``noise_mm`` (default 1 mm, seeded).
2. **Body fit** (the stand-in for MoSh's body model): a smooth, low-dimensional deformation of
   the reference mesh ``V₀`` per frame,

       V_t = R_t (V₀ + C_t φ(V₀)) + t_t,

   a rigid motion ``(R_t, t_t)`` (Kabsch fit of the reference markers to the frame's markers)
   times a polynomial displacement field of total degree ``degree`` (default 2: 10 monomials,
   30 coefficients ``C_t``) in coordinates centred on and scaled by the reference markers; ``C_t``
   minimises ``Σ_m ‖C φ(m₀) − (R_tᵀ(m_t − t_t) − m₀)‖² + λ ‖C‖²`` (closed form, ``λ`` default
   1e-4 m², all frames at once).
3. **Tape.** The true dots of the reference frame are registered on ``V₀`` (closest point, face,
   barycentric coordinates, offset) and carried through the fitted meshes; the error is their
   distance to the true dots.

What it measures: how far a body surface explained by a few markers (and a smooth model) is
from the skin under the tape. It is *not* MoSh and does not reproduce its body model error
(shape space, pose blend shapes, soft tissue); the paper's 24.75 mm is a studio measurement
of the real MoSh.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations_with_replacement
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.compare.mesh_file import MeshSequence
from spinemocap.compare.mesh_registration import propagate, register_points
from spinemocap.evaluation.tracks import ErrorStats

FloatArray = NDArray[np.float64]


def choose_marker_vertices(vertices_m: FloatArray, faces: NDArray[np.int64], avoid_m: FloatArray, *,
                           n_markers: int = 12, exclude_mm: float = 60.0) -> NDArray[np.int64]:
    """``n_markers`` vertex ids by farthest-point sampling away from ``avoid_m (D, 3)``."""
    from scipy.spatial import cKDTree

    vertices = np.asarray(vertices_m, dtype=float)
    used = np.unique(faces)
    gap, _ = cKDTree(np.asarray(avoid_m, dtype=float)).query(vertices[used])
    pool = used[gap >= exclude_mm / 1000.0]
    if len(pool) < n_markers:
        raise ValueError(f"only {len(pool)} vertices lie {exclude_mm} mm from the tape; need {n_markers}")
    chosen = [int(pool[np.argmax(gap[gap >= exclude_mm / 1000.0])])]
    dist = np.linalg.norm(vertices[pool] - vertices[chosen[0]], axis=1)
    for _ in range(n_markers - 1):
        nxt = int(np.argmax(dist))
        chosen.append(int(pool[nxt]))
        dist = np.minimum(dist, np.linalg.norm(vertices[pool] - vertices[pool[nxt]], axis=1))
    return np.asarray(chosen, dtype=np.int64)


def _monomials(points: FloatArray, degree: int) -> FloatArray:
    """Monomials of total degree 1..degree of ``points (..., 3)`` → (..., K)."""
    cols = [np.prod(points[..., list(c)], axis=-1) for d in range(1, degree + 1)
            for c in combinations_with_replacement(range(3), d)]
    return np.stack([np.ones(points.shape[:-1]), *cols], axis=-1)


def kabsch(source_m: FloatArray, target_m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rigid motions mapping ``source (M, 3)`` onto ``target (T, M, 3)``: ``R (T, 3, 3)``, ``t (T, 3)``."""
    src = np.asarray(source_m, dtype=float)
    tgt = np.asarray(target_m, dtype=float)
    cs, ct = src.mean(axis=0), tgt.mean(axis=1)
    h = np.einsum("mi,tmj->tij", src - cs, tgt - ct[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("tij,tjk->tik", u, vt)))
    fix = np.stack([np.ones_like(d), np.ones_like(d), d], axis=-1)
    rot = np.einsum("tji,tj,tkj->tik", vt, fix, u)  # V diag(1, 1, d) Uᵀ
    return rot, ct - np.einsum("tij,j->ti", rot, cs)


def fit_smooth_deformation(reference_m: FloatArray, marker_ids: NDArray[np.int64], markers_m: FloatArray, *,
                           degree: int = 2, regularisation_m2: float = 1e-4) -> FloatArray:
    """Fitted meshes ``(T, V, 3)`` of the reference ``(V, 3)`` to markers ``(T, M, 3)`` (module docstring)."""
    ref = np.asarray(reference_m, dtype=float)
    m0 = ref[marker_ids]
    rot, trans = kabsch(m0, markers_m)
    centre = m0.mean(axis=0)
    scale = float(np.linalg.norm(m0 - centre, axis=1).max())
    basis_m = _monomials((m0 - centre) / scale, degree)  # (M, K)
    basis_v = _monomials((ref - centre) / scale, degree)  # (V, K)
    aligned = np.einsum("tji,tmj->tmi", rot, np.asarray(markers_m, dtype=float) - trans[:, None]) - m0  # Rᵀ(m − t) − m₀
    k = basis_m.shape[1]
    solve = np.linalg.solve(basis_m.T @ basis_m + regularisation_m2 * np.eye(k), basis_m.T)  # (K, M)
    coef = np.einsum("km,tmi->tki", solve, aligned)  # (T, K, 3)
    deformed = ref[None] + np.matmul(basis_v, coef)  # (T, V, 3)
    return np.asarray(np.matmul(deformed, np.swapaxes(rot, 1, 2)) + trans[:, None])


@dataclass(frozen=True, slots=True, eq=False)
class MoshStyleResult:
    """Errors of the tape carried by a body fitted to sparse markers.

    errors_mm : (T, D); marker_ids : (M,); marker_fit_rms_mm : (T,) RMS marker residual of the fit
    """

    frames: NDArray[np.int64]
    errors_mm: FloatArray
    marker_ids: NDArray[np.int64]
    marker_fit_rms_mm: FloatArray
    settings: dict[str, Any]

    @property
    def overall(self) -> ErrorStats:
        return ErrorStats.of(self.errors_mm)

    def per_frame_mean_mm(self) -> FloatArray:
        return np.asarray(np.nanmean(self.errors_mm, axis=1))

    def to_dict(self) -> dict[str, Any]:
        o = self.overall
        return {"mean_mm": o.mean_mm, "median_mm": o.median_mm, "p95_mm": o.p95_mm, "max_mm": o.max_mm,
                "frames": len(self.frames), "markers": len(self.marker_ids),
                "marker_fit_rms_mm": float(np.mean(self.marker_fit_rms_mm)), **self.settings}


def vertex_normals(vertices_m: FloatArray, faces: NDArray[np.int64]) -> FloatArray:
    """Area-weighted unit vertex normals, ``(..., V, 3)``."""
    from scipy.sparse import csr_matrix

    vertices = np.asarray(vertices_m, dtype=float)
    tri = vertices[..., faces, :]  # (..., F, 3, 3)
    face_n = np.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])  # (..., F, 3)
    n_faces, n_vertices = len(faces), vertices.shape[-2]
    incidence = csr_matrix((np.ones(3 * n_faces), (faces.T.ravel(), np.tile(np.arange(n_faces), 3))),
                           shape=(n_vertices, n_faces))  # (V, F)
    lead = face_n.shape[:-2]
    stacked = np.moveaxis(face_n, -2, 0).reshape(n_faces, -1)  # (F, …·3)
    summed = np.moveaxis(np.asarray(incidence @ stacked).reshape(n_vertices, *lead, 3), 0, -2)
    return np.asarray(summed / np.maximum(np.linalg.norm(summed, axis=-1, keepdims=True), 1e-300))


def simulated_markers(mesh: MeshSequence, marker_ids: NDArray[np.int64], *, noise_mm: float, soft_tissue_mm: float,
                      rate_hz: float, seed: int) -> FloatArray:
    """Marker trajectories ``(T, M, 3)``: vertices + soft-tissue sliding + noise (module docstring)."""
    rng = np.random.default_rng([seed, 0x305])
    t, m = mesh.n_frames, len(marker_ids)
    markers = mesh.vertices_m[:, marker_ids] + rng.normal(0.0, noise_mm / 1000.0, (t, m, 3))
    if soft_tissue_mm > 0:
        normals = vertex_normals(mesh.vertices_m, mesh.faces)[:, marker_ids]  # (T, M, 3)
        direction = rng.normal(size=(m, 3))
        tangent = direction[None] - np.sum(direction[None] * normals, axis=-1, keepdims=True) * normals
        tangent /= np.maximum(np.linalg.norm(tangent, axis=-1, keepdims=True), 1e-300)
        freq = rng.uniform(0.5, 1.5, m)
        phase = rng.uniform(0, 2 * np.pi, m)
        times = mesh.frames / rate_hz
        slide = soft_tissue_mm / 1000.0 * np.sin(2 * np.pi * freq[None] * times[:, None] + phase[None])
        markers = markers + slide[..., None] * tangent
    return np.asarray(markers)


def mosh_style_baseline(mesh: MeshSequence, true_dots_m: FloatArray, *, reference_row: int = 0,
                        n_markers: int = 12, noise_mm: float = 1.0, soft_tissue_mm: float = 0.0,
                        rate_hz: float = 100.0, degree: int = 2, regularisation_m2: float = 1e-4,
                        exclude_mm: float = 60.0, seed: int = 0) -> MoshStyleResult:
    """Run the emulated MoSh experiment on ``mesh`` with its true dots ``(T_mesh, D, 3)``."""
    truth = np.asarray(true_dots_m, dtype=float)
    ref = mesh.vertices_m[reference_row]
    ids = choose_marker_vertices(ref, mesh.faces, truth[reference_row], n_markers=n_markers, exclude_mm=exclude_mm)
    markers = simulated_markers(mesh, ids, noise_mm=noise_mm, soft_tissue_mm=soft_tissue_mm, rate_hz=rate_hz,
                                seed=seed)
    fitted = fit_smooth_deformation(ref, ids, markers, degree=degree, regularisation_m2=regularisation_m2)
    rms = np.sqrt(np.mean(np.sum((fitted[:, ids] - markers) ** 2, axis=-1), axis=1)) * 1000.0
    registration = register_points(truth[reference_row], ref, mesh.faces, reference_row=reference_row)
    dots = propagate(registration, fitted, mesh.faces)
    errors = np.linalg.norm(dots - truth, axis=-1) * 1000.0
    settings = {"noise_mm": noise_mm, "soft_tissue_mm": soft_tissue_mm, "degree": degree, "regularisation_m2": regularisation_m2,
                "exclude_mm": exclude_mm, "reference_row": reference_row, "seed": seed}
    return MoshStyleResult(mesh.frames.copy(), errors, ids, rms, settings)
