"""The tape-model fitting problem (docs/model_fitting.md) and the energy terms every MRF variant shares.

Everything inside the fitting modules works in **millimetres** in the world frame (positions are
converted once from metres); energies are in mm² (geometric terms) and px² (reprojection terms).

:class:`FitProblem` is what a pipeline hands to an MRF variant's ``fit``. The energy terms here are
written for arbitrary broadcast shapes, so particle belief propagation evaluates them for every
edge and particle pair at once and the continuous optimisers evaluate them per edge; both therefore
minimise literally the same functions.

MRF1 pairwise energy of an edge ``(s, t)`` with ``p = x_s − x_t`` (docs/model_fitting.md#mrf1-template-alignment)::

    ψ_st = Θ1 (‖p‖ − d_st)² + Θ2 ⟨p, n_st⟩² + Θ3 β(‖p‖) + Θ4 (‖p‖ − L*_st)²

with ``d_st = ½ (d_s + d_t) · L_st`` the *local distance* (``d_s`` is each node's local stretch
factor, the fourth coordinate of its state; ``L_st`` the layout length), ``n_st`` the smoothed
normal field at the edge, ``L*_st`` the target length (the layout edge stretched by the nominal
transverse / longitudinal stretch), and the barrier
``β(ℓ) = (exp((d_min − ℓ) / λ) − 1)² [ℓ < d_min]`` (the paper's ``exp(d_min − ‖p‖)²`` made
continuous at ``d_min``, with a length scale ``λ``). The unary is
``ψ_s = w_u · min(dist(x_s, F), τ)``: the distance to the nearest feasible point, truncated so an
occluded dot is not dragged onto a neighbour's point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from spinemocap._arrays import set_frozen
from spinemocap.errors import InputError
from spinemocap.geometry import Rig
from spinemocap.layout import EDGE_KINDS, TapeLayout
from spinemocap.stages.fit.weights import Mrf1Weights
from spinemocap.types import EdgeSelection, FrameDetections

FloatArray = NDArray[np.float64]

_AXES = {"x": 0, "y": 1, "z": 2}


def up_vector(up_axis: str) -> FloatArray:
    """``"z"``, ``"-y"``, … → unit world vector (3,)."""
    text = up_axis.strip().lower()
    sign = -1.0 if text.startswith("-") else 1.0
    name = text.lstrip("+-")
    if name not in _AXES:
        raise InputError(f"up axis must be one of x, y, z with an optional sign, got {up_axis!r}")
    v = np.zeros(3)
    v[_AXES[name]] = sign
    return v


@dataclass(frozen=True, slots=True, eq=False)
class FitProblem:
    """One frame's tape-fitting problem.

    Parameters
    ----------
    layout : the tape layout (labels, rows, MRF graph)
    rig : the calibrated cameras
    selection : candidate points and the edges the LP selected (the feasible set ``F``)
    detections : per camera the 2D blobs (and tape masks) of this frame
    images_gray : per camera a float ``(H, W)`` grey image (any range; normalised inside the tape
        region), or None; None for all = no images (MRF2 then uses blobs and masks only)
    masks : per camera a bool ``(H, W)`` tape mask or None; default: ``detections.masks``
    up_axis : world up axis, ``"z"`` (default), ``"-y"``, …: row 1 is the caudal (lowest) end and
        the subject's left is ``n × up`` with ``n`` the tape's outward normal
    """

    layout: TapeLayout
    rig: Rig
    selection: EdgeSelection
    detections: FrameDetections
    images_gray: tuple[NDArray[np.float32] | None, ...] | None = None
    masks: tuple[NDArray[np.bool_] | None, ...] | None = None
    up_axis: str = "z"
    up: FloatArray = field(init=False, repr=False)
    _normalised: tuple[FloatArray, ...] | None = field(init=False, repr=False, default=None)

    def __post_init__(self) -> None:
        n_cams = len(self.rig)
        if len(self.detections.dots) != n_cams:
            raise InputError(f"detections have {len(self.detections.dots)} cameras, the rig has {n_cams}")
        if self.selection.points.blob_ids.shape[1] not in (0, n_cams) and len(self.selection.points):
            raise InputError(f"candidate blob ids have {self.selection.points.blob_ids.shape[1]} cameras, "
                             f"the rig has {n_cams}")
        masks = self.detections.masks if self.masks is None else tuple(self.masks)
        images = (None,) * n_cams if self.images_gray is None else tuple(self.images_gray)
        for what, items in (("masks", masks), ("images_gray", images)):
            if len(items) != n_cams:
                raise InputError(f"{what}: {len(items)} entries for {n_cams} cameras")
            for cam, item in zip(self.rig, items, strict=True):
                w, h = cam.size_px
                if item is not None and np.shape(item) != (h, w):
                    raise InputError(f"{what} of camera {cam.name!r}: shape {np.shape(item)}, expected ({h}, {w})")
        object.__setattr__(self, "masks", masks)
        object.__setattr__(self, "images_gray", images)
        object.__setattr__(self, "up", up_vector(self.up_axis))

    @property
    def n_cams(self) -> int:
        return len(self.rig)

    def blobs_normalised(self) -> tuple[FloatArray, ...]:
        """Per camera the blob centres undistorted to normalised coordinates ``(N_c, 2)``, computed once."""
        if self._normalised is None:
            counts = [len(dots) for dots in self.detections.dots]
            table = np.full((self.n_cams, max(counts, default=0), 2), np.nan)
            for c, dots in enumerate(self.detections.dots):
                table[c, : counts[c]] = dots.centres_px
            undistorted = self.rig.undistort_points(table)
            object.__setattr__(self, "_normalised", tuple(undistorted[c, :n] for c, n in enumerate(counts)))
        assert self._normalised is not None
        return self._normalised

    def feasible(self) -> FeasiblePoints:
        """The feasible set ``F``: candidate points used by at least one selected edge."""
        idx = self.selection.selected_points
        pts = self.selection.points
        return FeasiblePoints(index=idx, positions_mm=pts.positions_m[idx] * 1000.0, normals=pts.normals[idx],
                              n_views=pts.n_views[idx], blob_ids=pts.blob_ids[idx])


@dataclass(frozen=True, slots=True, eq=False)
class FeasiblePoints:
    """The feasible set ``F`` in millimetres.

    index : (F,) indices into the candidate points
    positions_mm : (F, 3)
    normals : (F, 3) unit normals (towards the cameras)
    n_views : (F,) supporting cameras
    blob_ids : (F, C) supporting blob per camera (−1 none)
    """

    index: NDArray[np.int64]
    positions_mm: FloatArray
    normals: FloatArray
    n_views: NDArray[np.int64]
    blob_ids: NDArray[np.int32]

    def __post_init__(self) -> None:
        set_frozen(self, "index", self.index, dtype=np.int64)
        set_frozen(self, "positions_mm", np.reshape(np.asarray(self.positions_mm, dtype=float), (-1, 3)))
        set_frozen(self, "normals", np.reshape(self.normals, (-1, 3)))
        set_frozen(self, "n_views", self.n_views, dtype=np.int64)
        set_frozen(self, "blob_ids", self.blob_ids, dtype=np.int32)

    def __len__(self) -> int:
        return len(self.positions_mm)


# --- MRF1 ------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class EdgeGeometry:
    """Per MRF edge the layout facts the energies need.

    edges : (E, 2) dot indices; kinds : (E,) index into ``EDGE_KINDS``
    length_mm : (E,) layout length ``L_st``; target_mm : (E,) stretched target ``L*_st``
    offset_mm : (E, 2) layout vector ``xy[t] − xy[s]`` (across, along)
    """

    edges: NDArray[np.int64]
    kinds: NDArray[np.int8]
    length_mm: FloatArray
    target_mm: FloatArray
    offset_mm: FloatArray

    def subset(self, keep: NDArray[np.bool_]) -> EdgeGeometry:
        return EdgeGeometry(self.edges[keep], self.kinds[keep], self.length_mm[keep], self.target_mm[keep],
                            self.offset_mm[keep])


def edge_geometry(layout: TapeLayout, *, transverse_stretch: float = 0.0, longitudinal_stretch: float = 0.0,
                  solid_only: bool = False) -> EdgeGeometry:
    """The layout's MRF edges with lengths and stretched target lengths (``solid_only``: no long edges)."""
    e = layout.edges
    offset = layout.xy_mm[e[:, 1]] - layout.xy_mm[e[:, 0]]
    stretched = offset * np.array([1.0 + transverse_stretch, 1.0 + longitudinal_stretch])
    geo = EdgeGeometry(e, layout.edge_kinds, np.linalg.norm(offset, axis=1), np.linalg.norm(stretched, axis=1),
                       offset)
    if solid_only:
        return geo.subset(layout.edge_kinds != EDGE_KINDS.index("long"))
    return geo


def barrier(length_mm: FloatArray, d_min_mm: float, scale_mm: float) -> FloatArray:
    """``(exp((d_min − ℓ)/λ) − 1)²`` below ``d_min``, 0 above; elementwise."""
    z = np.clip((d_min_mm - length_mm) / scale_mm, 0.0, 30.0)
    return np.expm1(z) ** 2


def mrf1_pairwise(p_mm: FloatArray, d_s: FloatArray, d_t: FloatArray, length_mm: FloatArray, target_mm: FloatArray,
                  normal: FloatArray, w: Mrf1Weights, d_min_mm: float, handed: FloatArray | None = None) -> FloatArray:
    """MRF1 pairwise energy for difference vectors ``p = x_s − x_t (..., 3)``; the rest broadcast to ``(...)``.

    ``d_s, d_t`` are the nodes' local stretch factors, ``length_mm`` the layout length ``L_st``,
    ``target_mm`` the target ``L*_st``, ``normal (..., 3)`` the edge's unit normal, ``handed (..., 3)``
    the handedness vector (zero for non-transverse edges; None = no handedness term).
    """
    length = np.sqrt(np.sum(p_mm * p_mm, axis=-1))
    along_n = np.sum(p_mm * normal, axis=-1)
    local = 0.5 * (d_s + d_t) * length_mm
    e = w.theta1 * (length - local) ** 2 + w.theta2 * along_n**2 + w.theta4 * (length - target_mm) ** 2
    if w.theta3 > 0:
        e = e + w.theta3 * barrier(length, d_min_mm, w.barrier_scale_mm)
    if w.theta_stretch > 0:
        e = e + w.theta_stretch * (d_s - d_t) ** 2
    if handed is not None and w.theta_hand > 0:
        e = e + w.theta_hand * np.maximum(np.sum(p_mm * handed, axis=-1), 0.0) ** 2
    return e


def mrf1_pairwise_outer(xs_mm: FloatArray, ds: FloatArray, xt_mm: FloatArray, dt: FloatArray,
                        length_mm: FloatArray, target_mm: FloatArray, normal: FloatArray, w: Mrf1Weights,
                        d_min_mm: float, *, handed: FloatArray | None = None,
                        dtype: type = np.float64) -> FloatArray:
    """:func:`mrf1_pairwise` for all particle pairs of ``M`` edges at once.

    ``xs (M, P, 3)``, ``ds (M, P)``, ``xt (M, Q, 3)``, ``dt (M, Q)``; ``length, target (M,)``,
    ``normal (M, 3)`` → ``(M, P, Q)``. Same function, computed through ``‖p‖² = |a|² + |b|² − 2ab``
    and ``⟨p, n⟩ = ⟨x_s, n⟩ − ⟨x_t, n⟩`` on edge-centred coordinates instead of ``(M, P, Q, 3)`` arrays.
    ``dtype=np.float32`` halves the memory traffic (particle BP uses it; energies agree to ~1e-4).
    """
    ref = xs_mm.mean(axis=1, keepdims=True)
    a = (xs_mm - ref).astype(dtype)
    b = (xt_mm - ref).astype(dtype)
    ds = ds.astype(dtype)
    dt = dt.astype(dtype)
    normal = normal.astype(dtype)
    length_mm = length_mm.astype(dtype)
    target_mm = target_mm.astype(dtype)
    sq = np.sum(a * a, axis=2)[:, :, None] + np.sum(b * b, axis=2)[:, None, :] - 2.0 * (a @ np.swapaxes(b, 1, 2))
    length = np.sqrt(np.maximum(sq, 0.0))
    along_n = np.sum(a * normal[:, None, :], axis=2)[:, :, None] - np.sum(b * normal[:, None, :], axis=2)[:, None, :]
    half = 0.5 * length_mm[:, None, None]
    r1 = length - (ds * half[:, :, 0])[:, :, None] - (dt * half[:, 0, :])[:, None, :]
    r4 = length - target_mm[:, None, None]
    e = w.theta1 * r1 * r1
    e += w.theta4 * r4 * r4
    e += w.theta2 * along_n * along_n
    if w.theta_stretch > 0:
        rs = ds[:, :, None] - dt[:, None, :]
        e += w.theta_stretch * rs * rs
    if w.theta3 > 0:
        close = length < d_min_mm
        if close.any():
            e[close] += w.theta3 * barrier(length[close], d_min_mm, w.barrier_scale_mm)
    if handed is not None and w.theta_hand > 0:
        hv: FloatArray = handed.astype(dtype)[:, None, :]
        along_h = np.sum(a * hv, axis=2)[:, :, None] - np.sum(b * hv, axis=2)[:, None, :]
        e += w.theta_hand * np.maximum(along_h, 0) ** 2
    return e


def nearest_distance(points_mm: FloatArray, cloud_mm: FloatArray) -> tuple[FloatArray, NDArray[np.int64]]:
    """Distance from each of ``points (..., 3)`` to its nearest point of ``cloud (F, 3)``, and its index.

    Brute force for small clouds (the feasible set has tens of points), a KD-tree otherwise.
    Empty cloud: infinite distances, index −1.
    """
    points_mm = np.asarray(points_mm, dtype=float)
    shape = points_mm.shape[:-1]
    flat = points_mm.reshape(-1, 3)
    if len(cloud_mm) == 0:
        return np.full(shape, np.inf), np.full(shape, -1, dtype=np.int64)
    if len(cloud_mm) * len(flat) <= 400_000:
        d2 = np.sum((flat[:, None, :] - cloud_mm[None, :, :]) ** 2, axis=-1)
        idx = np.argmin(d2, axis=1)
        dist = np.sqrt(d2[np.arange(len(flat)), idx])
    else:
        from scipy.spatial import cKDTree

        dist, idx = cKDTree(cloud_mm).query(flat)
    return dist.reshape(shape), np.asarray(idx, dtype=np.int64).reshape(shape)


def mrf1_unary(points_mm: FloatArray, cloud_mm: FloatArray, w: Mrf1Weights) -> FloatArray:
    """``w_u · min(dist(x, F), τ)`` for points ``(..., 3)``."""
    dist, _ = nearest_distance(points_mm, cloud_mm)
    return w.unary_weight * np.minimum(dist, w.truncation_mm)


def edge_normals(node_normals: FloatArray, edges: NDArray[np.int64]) -> FloatArray:
    """Unit edge normals ``normalize(n_s + n_t)``, (E, 3)."""
    n = node_normals[edges[:, 0]] + node_normals[edges[:, 1]]
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def handedness_vectors(geo: EdgeGeometry, node_crosses: FloatArray) -> FloatArray:
    """Per edge ``(E, 3)``: for transverse edges ``sign(Δx) · normalize(B_s + B_t)``, else 0.

    With ``p = x_s − x_t`` a correctly ordered row has ``⟨p, h⟩ = −|Δx| < 0``; mirrored, ``+|Δx|``.
    """
    b = edge_normals(node_crosses, geo.edges)
    transverse = (geo.kinds == EDGE_KINDS.index("transverse"))[:, None]
    return np.where(transverse, np.sign(geo.offset_mm[:, 0:1]) * b, 0.0)


def mrf1_energy(positions_mm: FloatArray, stretch: FloatArray, cloud_mm: FloatArray, node_normals: FloatArray,
                geo: EdgeGeometry, w: Mrf1Weights, d_min_mm: float,
                node_crosses: FloatArray | None = None) -> dict[str, float]:
    """The MRF1 energy of a labelling: positions ``(D, 3)`` mm and local stretch ``(D,)``.

    ``node_crosses (D, 3)``: the template's across directions for the handedness term (None: no term).
    """
    e = geo.edges
    p = positions_mm[e[:, 0]] - positions_mm[e[:, 1]]
    handed = None if node_crosses is None else handedness_vectors(geo, node_crosses)
    pair = mrf1_pairwise(p, stretch[e[:, 0]], stretch[e[:, 1]], geo.length_mm, geo.target_mm,
                         edge_normals(node_normals, e), w, d_min_mm, handed)
    unary = mrf1_unary(positions_mm, cloud_mm, w)
    return {"mrf1_unary": float(unary.sum()), "mrf1_pairwise": float(pair.sum()),
            "mrf1": float(unary.sum() + pair.sum())}


def d_min_of(layout: TapeLayout, w: Mrf1Weights) -> float:
    return float(layout.dot_diameter_mm if w.min_distance_mm is None else w.min_distance_mm)
