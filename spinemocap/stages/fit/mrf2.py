"""MRF2: refinement of every dot against all images (docs/model_fitting.md#mrf2-image-refinement).

Nodes are the dots' 3D positions (mm), edges only the solid ones (transverse and longitudinal).
With ``Φ_c`` the projection into camera ``c``, ``V_cs`` whether dot ``s`` faces camera ``c`` (within
``max_view_angle_deg`` of its normal, in the image), ``K_cs`` whether the tape mask covers the hole
and a ring around it in that camera (:func:`clean_views`; an occluder or the tape's edge next to
the hole would bias the image terms) and ``I_c`` the image cost of :mod:`spinemocap.stages.fit.image_cost`::

    E = Σ_s Σ_c [ V_cs K_cs θ_I I_c(Φ_c(x_s)) + V_cs θ_b ρ(‖Φ_c(x_s) − b_cs‖) ]
      + Σ_st [ θ5 Σ_c U_cst (I_c(Φ_c(x_s)) + I_c(Φ_c(x_t)) − 2 I_c(Φ_c(m_st)))
               + θ6 (⟨p_st, n_st⟩ − h_st)² + θ7 ⟨p_st, α_st⟩² + θ8 (‖p_st‖ − d_st)² ]

* ``b_cs`` is the 2D blob of camera ``c`` nearest to ``Φ_c(x_s)``, its term weighted by the blob's
  quality score to the power ``blob_score_power`` and by its coverage weight (a blob that shows
  only part of its hole: :mod:`spinemocap.stages.fit.coverage`); ``ρ`` is the Huber function
  (px) truncated at the gate, so a dot with no blob near it costs a constant: the blob term is
  what makes a measured dot sit on its triangulation and a dot seen once sit on its ray;
* ``m_st`` the edge midpoint (on dark tape: the θ5 term), ``U_cst = V_cs K_cs V_ct K_ct``; its pixel is
  taken as the mean of the endpoints' pixels (the perspective difference is < 0.05 px for the
  tape's edges at the rig's distances);
* ``n_st`` the local normal, ``α_st = n_st × q̂_st`` with ``q_st`` the layout vector of the edge
  mapped into the current local frame (``Δy T + Δx B``), so θ7 penalises a turn of the edge
  within the tape plane; ``d_st = ½ (d_s + d_t) L_st`` the local distance from MRF1.

* ``h_st`` the step along the normal that the measured dots' relief takes across the edge
  (:mod:`spinemocap.stages.fit.measured`; 0 where nothing nearby is measured: the flat tape).

Measured dots (≥ 2 blobs whose triangulation agrees with them) start at their triangulations.
Frames (``T``, ``B``, ``n``) and visibilities are taken from the starting configuration (MRF1's
result with the measured dots moved) and refreshed between rounds. Two optimisers minimise it:

* :func:`mrf2_continuous` — Levenberg–Marquardt (image terms with their Hessian's positive part,
  Gauss–Newton elsewhere); the blob association is one blob per dot and camera (Hungarian) inside
  the gate, refreshed each round;
* :func:`mrf2_particle_bp` — particle max-product BP (the reference), particles proposed by slice
  sampling and a random walk, augmented (``Mrf2Params``) with the points of the nearest blobs'
  rays closest to each dot (``blob_rays``, on by default; not in the paper) and with the paper's
  augmentation: the neighbours' states, as they are and moved by the expected edge vector
  (``mobility``), and the ``k_nearest`` feasible points of ``F`` nearest each dot.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from spinemocap.geometry.projector import Projector, focal_px
from spinemocap.optim.lm import (
    block_indices,
    minimise,
    psd_2x2,
    scatter_gradient,
    scatter_hessian,
)
from spinemocap.optim.pbp import ParticleBP, PbpSchedule
from spinemocap.stages.fit.coverage import (
    blob_diameters,
    coverage_weights,
    hole_coverage,
    tolerated_coverage,
)
from spinemocap.stages.fit.frames import local_frames
from spinemocap.stages.fit.image_cost import ImageCost, build_image_cost, values_at
from spinemocap.stages.fit.measured import MeasuredDots, measure_dots, relief_steps, trusted_normals
from spinemocap.stages.fit.problem import EdgeGeometry, FitProblem, edge_geometry, edge_normals
from spinemocap.stages.fit.weights import Mrf2Weights

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class Mrf2Params:
    """MRF2 parameters.

    weights : :class:`Mrf2Weights`
    rounds : association/frame rounds (continuous; stops when the refined positions associate
        the same blobs as the round did; rounds after the first re-measure the dots from the
        refined positions and run half the LM iterations). Default 2: where MRF1 leaves dots
        outside their blobs' gate — the ends of a strongly bent tape — the second round
        associates them (with the measurement's wider gate, :func:`measure`: 70° forward bend
        2.13 → 0.60 mm mean, max 8.8 → 1.0 mm; golf swing 1.30 → 0.51 mm; conditions benchmark,
        5 frames).
    lm_iterations : LM iterations per round. Default 4.
    particles : particles per node (particle BP). Default 12.
    schedule : particle BP schedule. Default 8 iterations, 3 slice steps, walk 1.0 → 0.05 mm.
    seed : random seed of particle BP. Default 0.
    blob_rays : particle BP proposes, per camera, the points of the nearest blobs' rays closest to
        each dot's best state (default True; not in the paper).
    mobility : particle BP proposes each neighbour's state, as it is and moved by the expected
        edge vector (the layout vector in the current local frame, at MRF1's local stretch): the
        paper's *mobility* (default False).
    k_nearest : particle BP proposes the k feasible points (``F``) nearest each dot's best state,
        the paper's other augmentation (default 0: none).
    """

    weights: Mrf2Weights = field(default_factory=Mrf2Weights)
    rounds: int = 2
    lm_iterations: int = 4
    particles: int = 12
    schedule: PbpSchedule = field(default_factory=lambda: PbpSchedule(
        iterations=8, sweeps=2, slice_steps=3, temperature=(0.5, 0.05), walk_sigma=(1.0, 0.05), walkers=6))
    seed: int = 0
    blob_rays: bool = True
    mobility: bool = False
    k_nearest: int = 0

    def __post_init__(self) -> None:
        if self.particles < 2 or self.k_nearest < 0 or self.rounds < 1:
            raise ValueError("particles must be ≥ 2, k_nearest ≥ 0, rounds ≥ 1")


@dataclass(frozen=True, slots=True, eq=False)
class Mrf2Result:
    """Refined positions ``(D, 3)`` mm, node normals ``(D, 3)``, visibility ``(C, D)``, energies and
    ``diagnostics`` (the optimiser and its settings: what the track records per frame)."""

    positions_mm: FloatArray
    normals: FloatArray
    visible: BoolArray
    energies: dict[str, float]
    diagnostics: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True, eq=False)
class _Setup:
    """Everything fixed within one round."""

    geo: EdgeGeometry
    visible: BoolArray  # (C, D) faces the camera, in the image (the blob term)
    vis_edge: BoolArray  # (C, E) both ends visible and clean (the image terms)
    prior_e: FloatArray  # (E,) weight of the edge's shape terms θ5–θ8 (measured_prior_scale if both ends measured)
    image_w: FloatArray  # (C, D) image weight per dot and camera (θ_I + θ5 · visible incident edges)
    normal_e: FloatArray  # (E, 3)
    step_e: FloatArray  # (E,) θ6's target h_st: the measured relief's step along n_st (0 = flat tape)
    alpha_e: FloatArray  # (E, 3)
    local_e: FloatArray  # (E,) d_st
    offset_e: FloatArray  # (E, 3) expected x_t − x_s: the layout vector in the local frame, length d_st
    gate_px: FloatArray  # (C, D)
    normals: FloatArray  # (D, 3)
    positions: FloatArray  # (D, 3) mm: the configuration the frames and visibilities were taken from
    trusted_normals: FloatArray  # (D, 3) normals good enough to judge a blob's coverage (NaN: not)


def clean_views(image: ImageCost, projector: Projector, positions: FloatArray, dot_diameter_mm: float) -> BoolArray:
    """Per camera and dot ``(C, D)``: the tape mask covers the hole and a ring around it.

    The image unary is trusted only there: an occluder (or the tape's border) near a hole removes
    mask around it, and its distance transform or bright pixels would pull the dot sideways.
    Cameras without a map, or with an image but no mask, count as clean.
    """
    px = projector.project(positions)  # (C, D, 2)
    depth = np.maximum(projector.depth_mm(positions), 1.0)
    radius = 0.5 * focal_px(projector)[:, None] * dot_diameter_mm / depth + 2.0  # (C, D) px
    ang = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
    ring = np.concatenate([np.zeros((1, 2)), np.stack([np.cos(ang), np.sin(ang)], axis=1)])  # (9, 2)
    pts = px[:, :, None, :] + radius[..., None, None] * ring[None, None]
    value, valid = image.sample(pts)
    clean = np.all(valid.astype(bool) & (value <= 1.0 + 1e-3), axis=2)
    return clean | ~image.usable[:, None]


def _views(problem: FitProblem, projector: Projector, positions: FloatArray,
           w: Mrf2Weights) -> tuple[tuple[FloatArray, FloatArray, FloatArray], BoolArray, FloatArray]:
    """Local frames ``(T, B, n)``, visibility ``(C, D)`` and blob gate ``(C, D)`` px of ``positions``."""
    towards = np.mean(projector.centres_mm, axis=0) - positions.mean(axis=0)
    frames = local_frames(positions, problem.layout, towards / np.linalg.norm(towards))
    px = projector.project(positions)
    cos = projector.view_cosines(positions, frames[2])
    visible = (cos > np.cos(np.deg2rad(w.max_view_angle_deg))) & projector.in_image(px, 2.0)
    spacing = float(edge_geometry(problem.layout, solid_only=True).length_mm.min())
    depth = np.maximum(projector.depth_mm(positions), 1.0)
    gate = w.gate_fraction * spacing * focal_px(projector)[:, None] / depth
    return frames, visible, gate


def measure(problem: FitProblem, projector: Projector, positions: FloatArray, w: Mrf2Weights) -> MeasuredDots:
    """The measured dots (:func:`~spinemocap.stages.fit.measured.measure_dots`) of the blobs
    associated with ``positions (D, 3)`` mm (MRF1's result, or the previous round's).

    The association gate is twice the blob term's: MRF1 can leave a strongly bent tape's ends
    several millimetres off, and a wrong association this wide lets in (a neighbour's blob) fails
    the residual test that makes a dot measured."""
    if w.measured_residual_ratio <= 0:
        return MeasuredDots.none(len(positions))
    frames, visible, gate = _views(problem, projector, positions, w)
    blobs = associate_blobs(problem, projector.project(positions), visible, 2.0 * gate)
    measured = measure_dots(problem, projector, blobs, w)
    if not w.coverage_weighting or not measured.measured.any():
        return measured
    # again, each blob weighted by how much of its hole it shows, judged on the measured surface
    edges = edge_geometry(problem.layout, solid_only=True).edges
    at = measured.start(positions)
    normals = trusted_normals(measured, edges, frames[2])
    weights = blob_coverage(problem, projector, at, normals, blobs, w)
    if np.all(weights[blobs >= 0] == 1.0):  # every blob shows its whole hole: the same triangulation
        return measured
    return measure_dots(problem, projector, blobs, w, weights)


def blob_coverage(problem: FitProblem, projector: Projector, positions: FloatArray, normals: FloatArray,
                  blobs: IntArray, w: Mrf2Weights) -> FloatArray:
    """Per camera and dot ``(C, D)`` the associated blob's coverage weight
    (:func:`~spinemocap.stages.fit.coverage.coverage_weights`; 1 without ``coverage_weighting``)."""
    if not w.coverage_weighting:
        return np.ones(blobs.shape)
    coverage, radius = hole_coverage(projector, positions, normals, problem.layout.dot_diameter_mm,
                                     blob_diameters(problem.detections.dots, blobs))
    return coverage_weights(tolerated_coverage(coverage), radius, w.measured_floor_px)


def _setup(problem: FitProblem, projector: Projector, positions: FloatArray, stretch: FloatArray,
           w: Mrf2Weights, image: ImageCost | None = None, measured: MeasuredDots | None = None,
           views: tuple[tuple[FloatArray, FloatArray, FloatArray], BoolArray, FloatArray] | None = None) -> _Setup:
    """Everything a round needs at ``positions``; ``views``: their :func:`_views`, when already computed."""
    layout = problem.layout
    geo = edge_geometry(layout, solid_only=True)
    (tangent, cross, normal), visible, gate = _views(problem, projector, positions, w) if views is None else views
    e = geo.edges
    seen = visible if image is None else visible & clean_views(image, projector, positions,
                                                               layout.dot_diameter_mm)
    vis_edge = seen[:, e[:, 0]] & seen[:, e[:, 1]]
    normal_e = edge_normals(normal, e)
    q = (geo.offset_mm[:, 1:2] * 0.5 * (tangent[e[:, 0]] + tangent[e[:, 1]])
         + geo.offset_mm[:, 0:1] * 0.5 * (cross[e[:, 0]] + cross[e[:, 1]]))
    alpha = np.cross(normal_e, q)
    alpha /= np.maximum(np.linalg.norm(alpha, axis=1, keepdims=True), 1e-12)
    local = 0.5 * (stretch[e[:, 0]] + stretch[e[:, 1]]) * geo.length_mm
    offset = q * (local / np.maximum(np.linalg.norm(q, axis=1), 1e-12))[:, None]
    prior_e = np.ones(len(e))
    step = np.zeros(len(e))
    if measured is not None:
        step, _ = relief_steps(measured, geo, layout.xy_mm, normal_e, w.relief_window_mm)
        prior_e[measured.measured[e[:, 0]] & measured.measured[e[:, 1]]] = w.measured_prior_scale
    image_w = w.image_weight * seen.astype(float)
    np.add.at(image_w.T, e[:, 0], (w.theta5 * vis_edge * prior_e).T)
    np.add.at(image_w.T, e[:, 1], (w.theta5 * vis_edge * prior_e).T)
    trusted = (trusted_normals(measured, e, normal) if measured is not None and w.coverage_weighting
               else np.full_like(normal, np.nan))
    return _Setup(geo, visible, vis_edge, prior_e, image_w, normal_e, step, alpha, local, offset, gate, normal,
                  positions, trusted)


def _huber(d: FloatArray, delta: float) -> FloatArray:
    return np.where(d <= delta, d * d, 2.0 * delta * d - delta * delta)


def associate_blobs(problem: FitProblem, px: FloatArray, visible: BoolArray, gate_px: FloatArray) -> IntArray:
    """One blob per dot and camera: Hungarian on pixel distances inside the gate → ``(C, D)`` (−1 none)."""
    n_c, n_d = visible.shape
    out = np.full((n_c, n_d), -1, dtype=np.int64)
    for c, dots in enumerate(problem.detections.dots):
        rows = np.flatnonzero(visible[c] & np.all(np.isfinite(px[c]), axis=1))
        if len(dots) == 0 or len(rows) == 0:
            continue
        d = np.linalg.norm(px[c, rows, None, :] - dots.centres_px[None], axis=-1)  # (R, B)
        ok = d < gate_px[c, rows, None]
        if not ok.any():
            continue
        cols = np.flatnonzero(ok.any(axis=0))
        cost = np.where(ok[:, cols], d[:, cols], 1e6)
        r, k = linear_sum_assignment(cost)
        good = cost[r, k] < 1e6
        out[c, rows[r[good]]] = cols[k[good]]
    return out


class _Mrf2Objective:
    """MRF2 energy (fixed association and frames), gradient and PSD Hessian over ``(D, 3)``."""

    def __init__(self, problem: FitProblem, projector: Projector, image: ImageCost, setup: _Setup, blobs: IntArray,
                 w: Mrf2Weights) -> None:
        self.projector, self.image, self.s, self.w = projector, image, setup, w
        n_c, n_d = setup.visible.shape
        self.n = 3 * n_d
        target = np.full((n_c, n_d, 2), np.nan)
        score = np.zeros((n_c, n_d))
        for c, dots in enumerate(problem.detections.dots):
            have = blobs[c] >= 0
            target[c, have] = dots.centres_px[blobs[c, have]]
            score[c, have] = dots.score[blobs[c, have]]
        self.target = target
        self.has_blob = np.isfinite(target[..., 0]) & setup.visible
        self.blob_w = (w.blob_weight * np.clip(score, 0.0, 1.0) ** w.blob_score_power * self.has_blob
                       * blob_coverage(problem, projector, setup.positions, setup.trusted_normals, blobs, w))
        e = setup.geo.edges
        self.index_e = np.concatenate([block_indices(e[:, 0], 3), block_indices(e[:, 1], 3)], axis=1)  # (E, 6)
        self.index_d = block_indices(np.arange(n_d), 3)

    def __call__(self, z: FloatArray, derivatives: bool) -> tuple[float, FloatArray | None, FloatArray | None]:
        s, w = self.s, self.w
        x = z.reshape(-1, 3)
        e = s.geo.edges
        n_d = len(x)
        # midpoints: the mean of the endpoints' pixels (and Jacobians) — the projection of the 3D
        # midpoint differs by the perspective term ≈ (Δdepth / depth) · (Δpx / 2), < 0.05 px here
        if derivatives:
            px_d, jac_d = self.projector.project_jacobian(x)
            jac = np.concatenate([jac_d, 0.5 * (jac_d[:, e[:, 0]] + jac_d[:, e[:, 1]])], axis=1)
        else:
            px_d = self.projector.project(x)
        px = np.concatenate([px_d, 0.5 * (px_d[:, e[:, 0]] + px_d[:, e[:, 1]])], axis=1)
        if derivatives:
            value, valid, grad_i, hess_i = self.image.sample(px, derivatives=2)
        else:
            value, valid = self.image.sample(px)
        # image unary (θ_I and the θ5 dot parts) and the θ5 midpoint part
        wd = s.image_w * valid[:, :n_d]
        wm = -2.0 * w.theta5 * s.vis_edge * s.prior_e * valid[:, n_d:]
        energy = float(np.sum(wd * value[:, :n_d]) + np.sum(wm * value[:, n_d:]))
        # blobs
        r = px[:, :n_d] - np.nan_to_num(self.target)
        dist = np.sqrt(np.sum(r * r, axis=-1))
        hb = self.has_blob
        gate = s.gate_px
        delta = w.blob_huber_px
        inside = hb & (dist < gate)
        rho = np.where(inside, _huber(dist, delta), np.where(hb, _huber(gate, delta), 0.0))
        energy += float(np.sum(self.blob_w * rho))
        # geometry
        p = x[e[:, 0]] - x[e[:, 1]]
        length = np.sqrt(np.sum(p * p, axis=1))
        r6 = np.sum(p * s.normal_e, axis=1) - s.step_e
        r7 = np.sum(p * s.alpha_e, axis=1)
        r8 = length - s.local_e
        energy += float(np.sum(s.prior_e * (w.theta6 * r6**2 + w.theta7 * r7**2 + w.theta8 * r8**2)))
        if not derivatives:
            return energy, None, None
        jt = np.swapaxes(jac, -1, -2)  # (C, P, 3, 2)
        # blobs: Huber with the IRLS majoriser; image: w Jᵀ∇I and w Jᵀ[∇²I]₊J; midpoints: −2θ5 I(m)
        wb = np.where(inside, np.where(dist <= delta, 2.0, 2.0 * delta / np.maximum(dist, 1e-9)), 0.0) * self.blob_w
        g2 = np.concatenate([wd[..., None] * grad_i[:, :n_d] + wb[..., None] * r,
                             wm[..., None] * grad_i[:, n_d:]], axis=1)  # (C, P, 2) pixel gradients
        h2 = np.concatenate([wd[..., None, None] * psd_2x2(hess_i[:, :n_d]) + wb[..., None, None] * np.eye(2),
                             -wm[..., None, None] * psd_2x2(-hess_i[:, n_d:])], axis=1)  # (C, P, 2, 2)
        g3 = np.sum(jt @ g2[..., None], axis=0)[..., 0]  # (P, 3)
        h3 = np.sum(jt @ h2 @ jac, axis=0)  # (P, 3, 3)
        grad = scatter_gradient(self.n, self.index_d, g3[:n_d])
        hess = scatter_hessian(self.n, self.index_d, h3[:n_d])
        gm = 0.5 * g3[n_d:]  # d/dx_s = d/dx_t of −2θ5 I(m), m = (x_s + x_t)/2
        hm = 0.25 * h3[n_d:]
        unit = p / np.maximum(length, 1e-9)[:, None]
        g_e = np.concatenate([gm, gm], axis=1)
        h_e = np.zeros((len(e), 6, 6))
        h_e[:, :3, :3] = h_e[:, :3, 3:] = h_e[:, 3:, :3] = h_e[:, 3:, 3:] = hm
        for th, res, jv in ((w.theta6, r6, s.normal_e), (w.theta7, r7, s.alpha_e), (w.theta8, r8, unit)):
            j = np.concatenate([jv, -jv], axis=1)  # (E, 6)
            th_e = th * s.prior_e
            g_e += 2.0 * (th_e * res)[:, None] * j
            h_e += 2.0 * th_e[:, None, None] * j[:, :, None] * j[:, None, :]
        grad += scatter_gradient(self.n, self.index_e, g_e)
        hess += scatter_hessian(self.n, self.index_e, h_e)
        return energy, grad, hess


def mrf2_energy(problem: FitProblem, projector: Projector, image: ImageCost, positions: FloatArray,
                stretch: FloatArray, w: Mrf2Weights, setup: _Setup | None = None) -> dict[str, float]:
    """The MRF2 energy of positions ``(D, 3)`` mm (blob association: nearest blob inside the gate)."""
    s = _setup(problem, projector, positions, stretch, w, image) if setup is None else setup
    blobs = associate_blobs(problem, projector.project(positions), s.visible, s.gate_px)
    value, _, _ = _Mrf2Objective(problem, projector, image, s, blobs, w)(positions.ravel(), False)
    return {"mrf2": value}


def mrf2_continuous(problem: FitProblem, positions_mm: FloatArray, stretch: FloatArray,
                    params: Mrf2Params | None = None, *, projector: Projector | None = None,
                    image: ImageCost | None = None) -> Mrf2Result:
    """MRF2 by Levenberg–Marquardt from ``positions (D, 3)`` mm (MRF1's result) and its local stretch."""
    params = Mrf2Params() if params is None else params
    w = params.weights
    projector = Projector.of(problem.rig) if projector is None else projector
    x = np.asarray(positions_mm, dtype=float).copy()
    measured = measure(problem, projector, x, w)
    x = measured.start(x)
    views = _views(problem, projector, x, w)
    image = build_image_cost(problem, projector, x, views[1]) if image is None else image
    s = _setup(problem, projector, x, stretch, w, image, measured, views)
    energy = float("nan")
    normals = s.normals
    blobs = associate_blobs(problem, projector.project(x), s.visible, s.gate_px)
    for round_no in range(params.rounds):
        objective = _Mrf2Objective(problem, projector, image, s, blobs, w)
        iterations = params.lm_iterations if round_no == 0 else max(1, params.lm_iterations // 2)
        result = minimise(x.ravel(), objective, iterations=iterations)
        x, energy, normals = result.x.reshape(-1, 3), result.energy, s.normals
        if round_no + 1 == params.rounds:
            break
        # the association at the refined positions: the same blobs → the same problem, done
        views = _views(problem, projector, x, w)
        after = associate_blobs(problem, projector.project(x), views[1], views[2])
        if np.array_equal(after, blobs):
            break
        # re-measure from the refined positions: dots that MRF1 left outside their blobs' gate (a
        # strongly bent tape's ends) are associated now
        measured = measure(problem, projector, x, w)
        s = _setup(problem, projector, x, stretch, w, image, measured, views)
        blobs = after  # the association of s's visibility and gate (those of views)
    # the energy of the final state under the last round's association and frames
    return Mrf2Result(x, normals, s.visible, {"mrf2": energy},
                      {"optimiser": "levenberg_marquardt", "rounds": params.rounds,
                       "lm_iterations": params.lm_iterations})


# --- particle BP -------------------------------------------------------------------------------------


class _Mrf2Model:
    """MRF2 as a particle model on 3D positions."""

    def __init__(self, problem: FitProblem, projector: Projector, image: ImageCost, setup: _Setup,
                 start: FloatArray, w: Mrf2Weights, k_blobs: int = 3, *, blob_rays: bool = True,
                 mobility: bool = False, cloud_mm: FloatArray | None = None, k_nearest: int = 0) -> None:
        self.projector, self.image, self.s, self.w = projector, image, setup, w
        self.blob_rays = blob_rays
        self.cloud = np.zeros((0, 3)) if cloud_mm is None else np.asarray(cloud_mm, dtype=float).reshape(-1, 3)
        self.k = min(int(k_nearest), len(self.cloud))
        self.mobility = mobility
        # directed neighbour pairs (node ← source) and the expected offset x_node − x_source
        e = setup.geo.edges
        self.mob_node = np.concatenate([e[:, 0], e[:, 1]])
        self.mob_src = np.concatenate([e[:, 1], e[:, 0]])
        self.mob_offset = np.concatenate([-setup.offset_e, setup.offset_e])
        order = np.argsort(self.mob_node, kind="stable")
        counts = np.bincount(self.mob_node, minlength=len(start))
        slot = np.empty(len(order), dtype=np.int64)
        slot[order] = np.arange(len(order)) - np.repeat(np.cumsum(counts) - counts, counts)
        self.mob_slot = slot
        self.mob_width = 2 * int(counts.max(initial=0)) if mobility else 0
        self.edges = setup.geo.edges
        self.n_nodes = len(start)
        self.scale = np.ones(3)
        self.start = start
        # per edge only the cameras that see it: (K, E) camera indices, −1 padding
        vis = setup.vis_edge
        k_max = max(int(vis.sum(axis=0).max(initial=0)), 1)
        order = np.argsort(~vis, axis=0, kind="stable")[:k_max]  # visible cameras first
        self.mid_cam = np.where(np.take_along_axis(vis, order, axis=0), order, -1)
        # per dot and camera the nearest few blobs (for the truncated blob unary and ray proposals)
        px0 = projector.project(start)
        n_c = projector.n_cams
        self.blob_px = np.full((n_c, self.n_nodes, k_blobs, 2), np.nan)
        score = np.zeros((n_c, self.n_nodes))
        nearest = np.full((n_c, self.n_nodes), -1, dtype=np.int64)
        for c, dots in enumerate(problem.detections.dots):
            if len(dots) == 0:
                continue
            d = np.linalg.norm(px0[c, :, None, :] - dots.centres_px[None], axis=-1)
            k = min(k_blobs, len(dots))
            near = np.argsort(d, axis=1)[:, :k]
            close = np.take_along_axis(d, near, axis=1) < 3.0 * setup.gate_px[c][:, None]
            self.blob_px[c, :, :k] = np.where(close[..., None], dots.centres_px[near], np.nan)
            score[c] = np.where(close[:, 0], dots.score[near[:, 0]], 0.0)
            nearest[c] = np.where(close[:, 0], near[:, 0], -1)
        # the nearest blob's quality and coverage weigh the camera's blob term (as in the continuous objective)
        self.blob_w = (w.blob_weight * np.clip(score, 0.0, 1.0) ** w.blob_score_power
                       * blob_coverage(problem, projector, setup.positions, setup.trusted_normals, nearest, w))
        self.rays = _blob_rays(problem, projector, self.blob_px)  # (C, D, k, 2, 3) origin, direction

    def unary(self, x: FloatArray) -> FloatArray:
        s, w = self.s, self.w
        px = self.projector.project(x)  # (C, N, Q, 2)
        value, valid = self.image.sample(px)
        e = np.sum(s.image_w[:, :, None] * valid * value, axis=0)
        d = np.linalg.norm(px[:, :, :, None, :] - self.blob_px[:, :, None, :, :], axis=-1)  # (C, N, Q, k)
        d = np.where(np.isfinite(d), d, np.inf)
        dmin = np.minimum(np.min(d, axis=3), s.gate_px[:, :, None])
        has = np.isfinite(self.blob_px[..., 0]).any(axis=2) & s.visible  # (C, N)
        e += np.sum(np.where(has[:, :, None], self.blob_w[:, :, None] * _huber(dmin, w.blob_huber_px), 0.0), axis=0)
        return e

    def pairwise(self, edge_index: IntArray, xs: FloatArray, xt: FloatArray) -> FloatArray:
        s, w = self.s, self.w
        ref = xs.mean(axis=1, keepdims=True)
        a, b = xs - ref, xt - ref
        sq = np.sum(a * a, axis=2)[:, :, None] + np.sum(b * b, axis=2)[:, None, :] - 2.0 * (a @ np.swapaxes(b, 1, 2))
        length = np.sqrt(np.maximum(sq, 0.0))
        out = w.theta8 * (length - s.local_e[edge_index, None, None]) ** 2
        for th, vec, target in ((w.theta6, s.normal_e[edge_index], s.step_e[edge_index]),
                                (w.theta7, s.alpha_e[edge_index], 0.0 * s.step_e[edge_index])):
            proj = np.sum(a * vec[:, None], axis=2)[:, :, None] - np.sum(b * vec[:, None], axis=2)[:, None, :]
            proj -= target[:, None, None]
            out += th * proj * proj
        if w.theta5 > 0:
            # midpoint pixel: the mean of the endpoints' pixels (as in the continuous objective),
            # in the cameras that see the edge only
            cams = self.mid_cam[:, edge_index]  # (K, M)
            ps_all = self.projector.project(xs).astype(np.float32)  # (C, M, P, 2)
            pt_all = self.projector.project(xt).astype(np.float32)
            mid = np.zeros(out.shape, dtype=np.float32)
            for k in range(len(cams)):  # the k-th camera that sees each edge (≤ 6)
                on = np.flatnonzero(cams[k] >= 0)
                if len(on) == 0:
                    continue
                c = cams[k, on]
                px = 0.5 * (ps_all[c, on][:, :, None, :] + pt_all[c, on][:, None, :, :])  # (M', P, Q, 2)
                mid[on] += values_at(self.image, np.broadcast_to(c[:, None, None], px.shape[:-1]), px)
            out -= 2.0 * w.theta5 * mid
        return out * s.prior_e[edge_index, None, None]

    def proposal_counts(self) -> dict[str, int]:
        """Candidates per node and iteration of each model proposal (0 = not used)."""
        n_rays = self.rays.shape[0] * self.rays.shape[2] if self.blob_rays else 0  # cameras × blobs
        return {"blob_rays": n_rays, "mobility": self.mob_width, "k_nearest": self.k}

    def proposals(self, best: FloatArray, rng: np.random.Generator) -> FloatArray:
        out = [np.zeros((self.n_nodes, 0, 3))]
        if self.blob_rays:
            # the point of each nearby blob's ray closest to the current best state
            origin, direction = self.rays[..., 0, :], self.rays[..., 1, :]  # (C, D, k, 3)
            t = np.sum((best[None, :, None, :] - origin) * direction, axis=-1)
            pts = origin + t[..., None] * direction  # (C, D, k, 3)
            pts = np.where(np.isfinite(pts), pts, best[None, :, None, :] + rng.normal(0, 0.3, pts.shape))
            out.append(np.moveaxis(pts, 1, 0).reshape(self.n_nodes, -1, 3))
        if self.mobility:
            # each neighbour's state as it is and moved by the expected edge vector; nodes with
            # fewer neighbours fill their slots with jitter around their own best state
            mob = np.repeat(best[:, None, :], self.mob_width, axis=1)
            mob += rng.normal(0.0, 0.3, mob.shape)
            mob[self.mob_node, 2 * self.mob_slot] = best[self.mob_src] + self.mob_offset
            mob[self.mob_node, 2 * self.mob_slot + 1] = best[self.mob_src]
            out.append(mob)
        if self.k:
            d2 = np.sum((best[:, None, :] - self.cloud[None]) ** 2, axis=-1)  # (N, F)
            near = np.argsort(d2, axis=1)[:, : self.k]
            out.append(self.cloud[near])
        return np.concatenate(out, axis=1)


def _blob_rays(problem: FitProblem, projector: Projector, blob_px: FloatArray) -> FloatArray:
    """World rays ``(C, D, k, 2, 3)`` (origin mm, unit direction) through blob pixels (NaN where none)."""
    out = np.full((*blob_px.shape[:3], 2, 3), np.nan)
    for c, cam in enumerate(problem.rig):
        ok = np.isfinite(blob_px[c, ..., 0])
        if ok.any():
            out[c][ok, 1] = cam.rays(blob_px[c][ok])
            out[c][ok, 0] = projector.centres_mm[c]
    return out


def mrf2_particle_bp(problem: FitProblem, positions_mm: FloatArray, stretch: FloatArray,
                     params: Mrf2Params | None = None, *, projector: Projector | None = None,
                     image: ImageCost | None = None) -> Mrf2Result:
    """MRF2 by particle max-product BP from ``positions (D, 3)`` mm (MRF1's result)."""
    params = Mrf2Params() if params is None else params
    w = params.weights
    projector = Projector.of(problem.rig) if projector is None else projector
    start = np.asarray(positions_mm, dtype=float)
    measured = measure(problem, projector, start, w)
    start = measured.start(start)
    views = _views(problem, projector, start, w)
    image = build_image_cost(problem, projector, start, views[1]) if image is None else image
    s = _setup(problem, projector, start, stretch, w, image, measured, views)
    cloud = problem.feasible().positions_mm if params.k_nearest else None
    model = _Mrf2Model(problem, projector, image, s, start, w, blob_rays=params.blob_rays,
                       mobility=params.mobility, cloud_mm=cloud, k_nearest=params.k_nearest)
    rng = np.random.default_rng(params.seed)
    n, p = len(start), params.particles
    parts = np.repeat(start[:, None, :], p, axis=1)
    parts[:, 1:] += rng.normal(0.0, 0.7, (n, p - 1, 3))
    bp = ParticleBP(model, parts, params.schedule, rng)
    best, _ = bp.run()
    s = _setup(problem, projector, best, stretch, w, image, measured)
    energies = mrf2_energy(problem, projector, image, best, stretch, w, s)
    diagnostics = {"optimiser": "particle_bp", "particles": p, "iterations": params.schedule.iterations,
                   "proposals": {"slice": p, "walk": params.schedule.walkers, **model.proposal_counts()}}
    return Mrf2Result(best, s.normals, s.visible, energies, diagnostics)
