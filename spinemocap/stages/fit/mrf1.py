"""MRF1: template alignment in 3D (docs/model_fitting.md#mrf1-template-alignment), by particle BP (reference) or continuously.

Nodes are the layout's dots with state ``(x, y, z, d)`` (mm, and the local stretch factor ``d``),
edges all MRF edges (transverse, longitudinal and the long edges over two rows, which stop the
template from folding). The energy is :func:`spinemocap.stages.fit.mrf1_energy`:
``Σ_s w_u min(dist(x_s, F), τ) + Σ_st ψ_st``.

* :func:`mrf1_particle_bp` — the paper's optimiser: max-product particle belief propagation
  (:mod:`spinemocap.optim.pbp`) with slice-sampling proposals, augmented with the
  neighbours' states (their position, and their position plus the layout offset in the local
  frame: *mobility*) and the k nearest feasible points of each node's best state.
* :func:`mrf1_continuous` — the same energy by Levenberg–Marquardt with robust nearest-point
  assignment: each round assigns every dot its nearest feasible point (one point per dot, the
  closest dot wins, none beyond ``τ``), then minimises with that assignment fixed (the unary
  ``dist`` smoothed as ``√(dist² + ε²) − ε``); rounds repeat until the assignment is stable.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.layout import TapeLayout
from spinemocap.optim.lm import block_indices, minimise, scatter_gradient, scatter_hessian
from spinemocap.optim.pbp import ParticleBP, PbpSchedule
from spinemocap.stages.fit.problem import (
    EdgeGeometry,
    d_min_of,
    edge_geometry,
    edge_normals,
    handedness_vectors,
    mrf1_energy,
    mrf1_pairwise_outer,
    mrf1_unary,
    nearest_distance,
)
from spinemocap.stages.fit.template import TemplateInit
from spinemocap.stages.fit.weights import Mrf1Weights

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class Mrf1Params:
    """MRF1 parameters.

    weights : the energy's weights (:class:`Mrf1Weights`)
    particles : particles per node (particle BP). Default 30.
    k_nearest : nearest feasible points proposed per node and iteration. Default 5.
    schedule : particle BP schedule (:class:`PbpSchedule`): iterations (12), sweeps, slice steps, …
    rounds : assignment rounds of the continuous optimiser. Default 4.
    lm_iterations : LM iterations per round. Default 15.
    smooth_mm : ``ε`` of the smoothed distance. Default 0.05.
    seed : random seed of particle BP (results are deterministic for a seed). Default 0.
    """

    weights: Mrf1Weights = field(default_factory=Mrf1Weights)
    particles: int = 30
    k_nearest: int = 5
    schedule: PbpSchedule = field(default_factory=PbpSchedule)
    rounds: int = 4
    lm_iterations: int = 15
    smooth_mm: float = 0.05
    seed: int = 0

    def __post_init__(self) -> None:
        if self.particles < 2 or self.k_nearest < 0 or self.rounds < 1:
            raise ValueError("particles must be ≥ 2, k_nearest ≥ 0, rounds ≥ 1")


@dataclass(frozen=True, slots=True, eq=False)
class Mrf1Result:
    """MRF1 output: positions ``(D, 3)`` mm, local stretch ``(D,)``, node normals ``(D, 3)``, energies,
    and ``diagnostics`` (the optimiser and its settings: what the track records per frame)."""

    positions_mm: FloatArray
    stretch: FloatArray
    normals: FloatArray
    energies: dict[str, float]
    diagnostics: dict[str, Any] = field(default_factory=dict)


def _expected_offsets(init: TemplateInit, layout: TapeLayout, geo: EdgeGeometry) -> FloatArray:
    """Per edge the expected 3D vector ``x_t − x_s`` in the initial local frame, (E, 3)."""
    s, t = geo.edges[:, 0], geo.edges[:, 1]
    tang = 0.5 * (init.tangents[s] + init.tangents[t])
    cross = 0.5 * (init.crosses[s] + init.crosses[t])
    d = 0.5 * (init.stretch[s] + init.stretch[t])
    return d[:, None] * (geo.offset_mm[:, 1:2] * tang + geo.offset_mm[:, 0:1] * cross)


class _Mrf1Model:
    """MRF1 as a particle model: state ``(x, y, z, d)``."""

    def __init__(self, cloud_mm: FloatArray, init: TemplateInit, geo: EdgeGeometry, layout: TapeLayout,
                 params: Mrf1Params) -> None:
        self.cloud = cloud_mm
        self.w = params.weights
        self.d_min = d_min_of(layout, self.w)
        self.geo = geo
        self.edges = geo.edges
        self.n_nodes = layout.n_dots
        self.normals = edge_normals(init.normals, geo.edges)
        self.handed = handedness_vectors(geo, init.crosses)
        self.offsets = _expected_offsets(init, layout, geo)
        self.k = params.k_nearest
        self.scale = np.array([1.0, 1.0, 1.0, 0.02])
        # directed neighbour pairs (node ← source) with the expected offset x_node − x_source
        e = geo.edges
        self.mob_node = np.concatenate([e[:, 0], e[:, 1]])
        self.mob_src = np.concatenate([e[:, 1], e[:, 0]])
        self.mob_offset = np.concatenate([-self.offsets, self.offsets])
        order = np.argsort(self.mob_node, kind="stable")
        counts = np.bincount(self.mob_node, minlength=self.n_nodes)
        slot = np.empty(len(order), dtype=np.int64)
        slot[order] = np.arange(len(order)) - np.repeat(np.cumsum(counts) - counts, counts)
        self.mob_slot = slot
        self.mob_width = 2 * int(counts.max())

    def unary(self, x: FloatArray) -> FloatArray:
        return mrf1_unary(x[..., :3], self.cloud, self.w)

    def pairwise(self, edge_index: IntArray, xs: FloatArray, xt: FloatArray) -> FloatArray:
        g = self.geo
        return mrf1_pairwise_outer(xs[..., :3], xs[..., 3], xt[..., :3], xt[..., 3], g.length_mm[edge_index],
                                   g.target_mm[edge_index], self.normals[edge_index], self.w, self.d_min,
                                   handed=self.handed[edge_index], dtype=np.float32)

    def proposals(self, best: FloatArray, rng: np.random.Generator) -> FloatArray:
        n = self.n_nodes
        out = []
        if self.k and len(self.cloud):
            d2 = np.sum((best[:, None, :3] - self.cloud[None]) ** 2, axis=-1)  # (N, F)
            k = min(self.k, len(self.cloud))
            near = np.argsort(d2, axis=1)[:, :k]
            pts = self.cloud[near]  # (N, k, 3)
            out.append(np.concatenate([pts, np.broadcast_to(best[:, None, 3:], (n, k, 1))], axis=-1))
        # mobility: each neighbour's state, and the neighbour's state plus the layout offset
        mob = np.repeat(best[:, None, :], self.mob_width, axis=1)
        mob[..., :3] += rng.normal(0.0, 0.5, mob[..., :3].shape)
        moved = best[self.mob_src].copy()
        moved[:, :3] += self.mob_offset
        mob[self.mob_node, 2 * self.mob_slot] = moved
        mob[self.mob_node, 2 * self.mob_slot + 1] = best[self.mob_src]
        out.append(mob)
        return np.concatenate(out, axis=1)


def _initial_particles(init: TemplateInit, cloud: FloatArray, p: int, k: int, rng: np.random.Generator) -> FloatArray:
    n = len(init.positions_mm)
    base = np.concatenate([init.positions_mm, init.stretch[:, None]], axis=1)  # (N, 4)
    parts = np.repeat(base[:, None, :], p, axis=1).copy()
    parts[:, 1:, :3] += rng.normal(0.0, 2.0, (n, p - 1, 3))
    parts[:, 1:, 3] += rng.normal(0.0, 0.02, (n, p - 1))
    if k and len(cloud):
        d2 = np.sum((init.positions_mm[:, None] - cloud[None]) ** 2, axis=-1)
        kk = min(k, len(cloud), p - 1)
        near = np.argsort(d2, axis=1)[:, :kk]
        parts[:, 1:kk + 1, :3] = cloud[near]
    return parts


def mrf1_particle_bp(cloud_mm: FloatArray, init: TemplateInit, layout: TapeLayout,
                     params: Mrf1Params | None = None) -> Mrf1Result:
    """MRF1 by particle max-product BP from the template ``init`` on the feasible points ``(F, 3)`` mm."""
    params = Mrf1Params() if params is None else params
    w = params.weights
    geo = edge_geometry(layout, transverse_stretch=w.transverse_stretch,
                        longitudinal_stretch=w.longitudinal_stretch)
    model = _Mrf1Model(cloud_mm, init, geo, layout, params)
    rng = np.random.default_rng(params.seed)
    bp = ParticleBP(model, _initial_particles(init, cloud_mm, params.particles, params.k_nearest, rng),
                    params.schedule, rng)
    best, _ = bp.run()
    pos, stretch = best[:, :3], best[:, 3]
    energies = mrf1_energy(pos, stretch, cloud_mm, init.normals, geo, w, model.d_min, init.crosses)
    diagnostics = {"optimiser": "particle_bp", "particles": params.particles,
                   "iterations": params.schedule.iterations,
                   "proposals": {"slice": params.particles, "walk": params.schedule.walkers,
                                 "mobility": model.mob_width, "k_nearest": min(params.k_nearest, len(cloud_mm))}}
    return Mrf1Result(pos, stretch, init.normals, energies, diagnostics)


# --- continuous ------------------------------------------------------------------------------------


def _assign(pos: FloatArray, cloud: FloatArray, tau: float) -> IntArray:
    """Nearest feasible point per dot, one dot per point (the closest keeps it), none beyond ``tau``."""
    if len(cloud) == 0:
        return np.full(len(pos), -1, dtype=np.int64)
    dist, idx = nearest_distance(pos, cloud)
    idx = np.where(dist < tau, idx, -1)
    order = np.argsort(dist)
    claims = order[idx[order] >= 0]  # dots with a point, closest first
    _, first = np.unique(idx[claims], return_index=True)  # the closest claim of each point
    out = np.full(len(pos), -1, dtype=np.int64)
    out[claims[first]] = idx[claims[first]]
    return out


class _Mrf1Objective:
    """MRF1 energy with a fixed assignment, with gradient and PSD Hessian; variables ``(D, 4)``."""

    def __init__(self, cloud: FloatArray, assign: IntArray, normals_e: FloatArray, geo: EdgeGeometry,
                 w: Mrf1Weights, d_min: float, eps: float, handed: FloatArray | None = None) -> None:
        self.cloud, self.assign, self.normals_e, self.geo = cloud, assign, normals_e, geo
        self.handed = np.zeros((len(geo.edges), 3)) if handed is None else handed
        self.w, self.d_min, self.eps = w, d_min, eps
        self.n = len(assign) * 4
        self.has = np.flatnonzero(assign >= 0)
        e = geo.edges
        self.index = np.concatenate([block_indices(e[:, 0], 4), block_indices(e[:, 1], 4)], axis=1)  # (E, 8)
        self.unary_index = block_indices(self.has, 4)[:, :3]

    def __call__(self, z: FloatArray, derivatives: bool) -> tuple[float, FloatArray | None, FloatArray | None]:
        w, geo = self.w, self.geo
        x = z.reshape(-1, 4)
        pos, d = x[:, :3], x[:, 3]
        e = geo.edges
        # unary: smoothed distance to the assigned point
        r = pos[self.has] - self.cloud[self.assign[self.has]]
        dist = np.sqrt(np.sum(r * r, axis=1) + self.eps**2)
        energy = w.unary_weight * float(np.sum(dist - self.eps))
        # pairwise residuals
        p = pos[e[:, 0]] - pos[e[:, 1]]
        length = np.sqrt(np.sum(p * p, axis=1))
        unit = p / np.maximum(length, 1e-9)[:, None]
        dbar = 0.5 * (d[e[:, 0]] + d[e[:, 1]])
        r1 = length - dbar * geo.length_mm
        r2 = np.sum(p * self.normals_e, axis=1)
        r4 = length - geo.target_mm
        rs = d[e[:, 0]] - d[e[:, 1]]
        below = length < self.d_min
        z3 = np.where(below, np.minimum((self.d_min - length) / w.barrier_scale_mm, 30.0), 0.0)
        r3 = np.where(below, np.expm1(z3), 0.0)
        rh = np.maximum(np.sum(p * self.handed, axis=1), 0.0)
        energy += float(np.sum(w.theta1 * r1**2 + w.theta2 * r2**2 + w.theta3 * r3**2 + w.theta4 * r4**2
                               + w.theta_stretch * rs**2 + w.theta_hand * rh**2))
        if not derivatives:
            return energy, None, None
        n_e = len(e)
        zero = np.zeros((n_e, 1))
        half_l = 0.5 * geo.length_mm[:, None]
        # Jacobian rows over [x_s, d_s, x_t, d_t] (E, 8) per residual
        j1 = np.concatenate([unit, -half_l, -unit, -half_l], axis=1)
        j2 = np.concatenate([self.normals_e, zero, -self.normals_e, zero], axis=1)
        dr3 = np.where(below, -np.exp(z3) / w.barrier_scale_mm, 0.0)[:, None]
        j3 = np.concatenate([dr3 * unit, zero, -dr3 * unit, zero], axis=1)
        j4 = np.concatenate([unit, zero, -unit, zero], axis=1)
        one = np.ones((n_e, 1))
        z3v = np.zeros((n_e, 3))
        js = np.concatenate([z3v, one, z3v, -one], axis=1)
        hv = self.handed * (rh > 0)[:, None]
        jh = np.concatenate([hv, zero, -hv, zero], axis=1)
        terms = ((w.theta1, r1, j1), (w.theta2, r2, j2), (w.theta3, r3, j3), (w.theta4, r4, j4),
                 (w.theta_stretch, rs, js), (w.theta_hand, rh, jh))
        g_e = sum(2.0 * th * r[:, None] * j for th, r, j in terms)
        h_e = sum(2.0 * th * j[:, :, None] * j[:, None, :] for th, _, j in terms)
        grad = scatter_gradient(self.n, self.index, g_e)
        hess = scatter_hessian(self.n, self.index, h_e)
        # unary: gradient w r/dist, IRLS majoriser w/dist · I
        gu = w.unary_weight * r / dist[:, None]
        grad += scatter_gradient(self.n, self.unary_index, gu)
        hu = (w.unary_weight / dist)[:, None, None] * np.eye(3)[None]
        hess += scatter_hessian(self.n, self.unary_index, hu)
        return energy, grad, hess


def mrf1_continuous(cloud_mm: FloatArray, init: TemplateInit, layout: TapeLayout,
                    params: Mrf1Params | None = None) -> Mrf1Result:
    """MRF1 by Levenberg–Marquardt with robust nearest-point assignment, from the template ``init``."""
    params = Mrf1Params() if params is None else params
    w = params.weights
    geo = edge_geometry(layout, transverse_stretch=w.transverse_stretch,
                        longitudinal_stretch=w.longitudinal_stretch)
    d_min = d_min_of(layout, w)
    normals_e = edge_normals(init.normals, geo.edges)
    handed = handedness_vectors(geo, init.crosses)
    z = np.concatenate([init.positions_mm, init.stretch[:, None]], axis=1).ravel()
    assign = _assign(init.positions_mm, cloud_mm, w.truncation_mm)
    for _ in range(params.rounds):
        objective = _Mrf1Objective(cloud_mm, assign, normals_e, geo, w, d_min, params.smooth_mm, handed)
        z = minimise(z, objective, iterations=params.lm_iterations).x
        new = _assign(z.reshape(-1, 4)[:, :3], cloud_mm, w.truncation_mm)
        if np.array_equal(new, assign):
            break
        assign = new
    x = z.reshape(-1, 4)
    energies = mrf1_energy(x[:, :3], x[:, 3], cloud_mm, init.normals, geo, w, d_min, init.crosses)
    return Mrf1Result(x[:, :3].copy(), x[:, 3].copy(), init.normals, energies,
                      {"optimiser": "levenberg_marquardt", "rounds": params.rounds,
                       "lm_iterations": params.lm_iterations})
