"""Measured dots: the dots whose blobs place them, and the local shape they measure (docs/model_fitting.md#measured-dots).

A dot is *measured* when at least ``measured_views`` cameras have a blob associated with it and
those blobs agree: their triangulation's reprojection residual, normalised by its degrees of
freedom (``χ_s = √(Σ_c r_cs² / (2 k_s − 3))`` for ``k_s`` blobs), is at most
``measured_residual_ratio`` times the frame's median ``χ`` (floored at ``measured_floor_px``).
The test needs no tuned pixel threshold: a blob off by a partly hidden hole, a ghost or a wrong
association raises its dot's ``χ`` far above the frame's typical measurement noise.

MRF2 starts measured dots from their triangulations, takes its local frames from that
configuration and gives its normal term θ6 a target: the step ``h_st`` along the normal that the
measured surface takes across each edge (:func:`relief_steps`, a median over neighbouring rows),
so ``θ6 (⟨p_st, n_st⟩ − h_st)²`` describes the surface the cameras saw (a spinal furrow,
paraspinal relief) instead of a flat tape. The priors still carry what the measurements do not
determine: dots seen by 0–1 cameras (which now follow the measured relief of their column) and
the labels; a single bad blob is outvoted by the rows around it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.geometry.projector import Projector
from spinemocap.geometry.triangulate import triangulate_dlt
from spinemocap.stages.fit.problem import EdgeGeometry, FitProblem
from spinemocap.stages.fit.weights import Mrf2Weights

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, slots=True, eq=False)
class MeasuredDots:
    """Per dot: ``measured (D,)``, triangulated ``positions_mm (D, 3)`` (NaN where < 2 blobs),
    ``chi_px (D,)`` the dof-normalised reprojection residual (NaN where < 2 blobs), ``n_blobs (D,)``
    and the frame's typical residual ``typical_px``."""

    measured: BoolArray
    positions_mm: FloatArray
    chi_px: FloatArray
    n_blobs: IntArray
    typical_px: float

    @classmethod
    def none(cls, n_dots: int) -> MeasuredDots:
        return cls(np.zeros(n_dots, dtype=bool), np.full((n_dots, 3), np.nan), np.full(n_dots, np.nan),
                   np.zeros(n_dots, dtype=np.int64), float("nan"))

    def start(self, positions_mm: FloatArray) -> FloatArray:
        """``positions (D, 3)`` with the measured dots moved to their triangulations."""
        return np.where(self.measured[:, None], self.positions_mm, positions_mm)


def _refine(projector: Projector, x: FloatArray, target: FloatArray, weight: FloatArray,
            iterations: int = 3) -> FloatArray:
    """Weighted Gauss–Newton on the reprojection error from ``x (N, 3)``; ``target (C, N, 2)``, ``weight (C, N)``."""
    for _ in range(iterations):
        px, jac = projector.project_jacobian(x)  # (C, N, 2), (C, N, 2, 3)
        r = np.nan_to_num(px - target) * weight[..., None]
        jw = jac * weight[..., None, None]
        h = np.einsum("cnki,cnkj->nij", jw, jac) + 1e-9 * np.eye(3)
        g = np.einsum("cnki,cnk->ni", jac, r)
        x = x - np.linalg.solve(h, g[..., None])[..., 0]
    return x


def measure_dots(problem: FitProblem, projector: Projector, blobs: IntArray, w: Mrf2Weights,
                 view_weight: FloatArray | None = None) -> MeasuredDots:
    """Triangulate each dot's associated blobs ``(C, D)`` (blob index, −1 none) and decide which are measured.

    The triangulation minimises the reprojection error weighted by each blob's quality score to
    the power ``blob_score_power`` (as MRF2's blob term) times ``view_weight (C, D)`` (the
    blobs' coverage weights; default 1), from the DLT of all its blobs.
    """
    n_c, n_d = blobs.shape
    target = np.full((n_c, n_d, 2), np.nan)
    score = np.zeros((n_c, n_d))
    for c, dots in enumerate(problem.detections.dots):
        have = blobs[c] >= 0
        target[c, have] = dots.centres_px[blobs[c, have]]
        score[c, have] = dots.score[blobs[c, have]]
    n_blobs = np.sum(blobs >= 0, axis=0).astype(np.int64)
    many = n_blobs >= max(2, w.measured_views)
    if not many.any() or w.measured_residual_ratio <= 0:
        return MeasuredDots.none(n_d)
    normalised = np.full((n_c, int(many.sum()), 2), np.nan)
    for c, centres in enumerate(problem.blobs_normalised()):
        have = blobs[c, many] >= 0
        normalised[c, have] = centres[blobs[c, many][have]]
    x = np.full((n_d, 3), np.nan)
    x[many] = triangulate_dlt(problem.rig.projections_normalised, normalised) * 1000.0
    ok = many & np.all(np.isfinite(x), axis=1)
    quality = np.clip(score, 0.0, 1.0) ** w.blob_score_power * (1.0 if view_weight is None else view_weight)
    weight = np.where(blobs >= 0, np.maximum(np.sqrt(quality), 1e-2), 0.0)[:, ok]
    x[ok] = _refine(projector, x[ok], target[:, ok], weight)
    r = projector.project(x[ok]) - target[:, ok]  # (C, K, 2)
    sq = np.nansum(np.sum(r * r, axis=-1), axis=0)
    chi = np.full(n_d, np.nan)
    chi[ok] = np.sqrt(sq / (2.0 * n_blobs[ok] - 3.0))
    typical = max(float(np.median(chi[ok])) if ok.any() else np.nan, w.measured_floor_px)
    measured = ok & (chi <= w.measured_residual_ratio * typical)
    x[~ok] = np.nan
    return MeasuredDots(measured, x, chi, n_blobs, typical)


def relief_steps(measured: MeasuredDots, geo: EdgeGeometry, xy_mm: FloatArray, normal_e: FloatArray,
                 window_mm: float) -> tuple[FloatArray, BoolArray]:
    """Per edge ``(E,)`` the step along the normal ``h_st`` the surface takes between its dots, and
    whether one was measured nearby.

    For every edge between two measured dots, ``⟨x_s − x_t, n_st⟩`` of their triangulations; each
    edge then takes the median of those of the *other* edges of its *class* (the same layout offset
    from the same across position, so the same place across the tape) within ``window_mm`` along
    the tape. The median over neighbouring rows keeps a furrow or a ridge, which every row shares;
    leaving the edge's own measurement out keeps one dot's bad blob from setting its own target. Edges with no measured edge of their class nearby get 0 (the flat tape).
    """
    e = geo.edges
    both = measured.measured[e[:, 0]] & measured.measured[e[:, 1]]
    steps = np.zeros(len(e))
    if not both.any() or window_mm <= 0:
        return steps, np.zeros(len(e), dtype=bool)
    p = measured.positions_mm[e[both, 0]] - measured.positions_mm[e[both, 1]]
    step_m = np.sum(p * normal_e[both], axis=1)  # (M,)
    key = np.concatenate([xy_mm[e[:, 0], 0:1], geo.offset_mm], axis=1)  # (E, 3) across position, offset
    y = 0.5 * (xy_mm[e[:, 0], 1] + xy_mm[e[:, 1], 1])
    same = np.all(np.abs(key[:, None, :] - key[None, both, :]) < 0.5, axis=2)  # (E, M)
    near = same & (np.abs(y[:, None] - y[None, both]) <= window_mm)
    near[np.flatnonzero(both), np.arange(int(both.sum()))] = False  # an edge never sets its own target
    have = near.any(axis=1)
    vals = np.where(near, step_m[None, :], np.nan)
    steps[have] = np.nanmedian(vals[have], axis=1)
    return steps, have


def trusted_normals(measured: MeasuredDots, edges: IntArray, normals: FloatArray,
                    agree_deg: float = 5.0) -> FloatArray:
    """``normals (D, 3)`` where a second estimate agrees with them within ``agree_deg``, NaN elsewhere.

    The second estimate is the normal of the plane through a dot's own and its edge neighbours'
    triangulations (the measured ones; at least three, not in a line). On a back with relief the
    tape frame's normal (one per row) is 20–30° off on a furrow's walls while that plane tilts
    with them; where the two agree (the furrow's floor, a smooth back) the normal is good to a few
    degrees — what judging a blob's coverage (:mod:`spinemocap.stages.fit.coverage`) needs."""
    n_d = len(normals)
    member = np.zeros((n_d, n_d), dtype=bool)
    member[np.arange(n_d), np.arange(n_d)] = True
    member[edges[:, 0], edges[:, 1]] = member[edges[:, 1], edges[:, 0]] = True
    member &= measured.measured[None, :]
    count = member.sum(axis=1)
    x = np.nan_to_num(measured.positions_mm)
    centre = (member @ x) / np.maximum(count, 1)[:, None]
    d = np.where(member[..., None], x[None, :, :] - centre[:, None, :], 0.0)  # (D, D, 3)
    values, vectors = np.linalg.eigh(np.einsum("dki,dkj->dij", d, d))
    planar = (count >= 3) & (values[:, 1] > 0.05 * values[:, 2])  # not three points in a line
    cos = np.abs(np.sum(vectors[:, :, 0] * normals, axis=1))
    agree = planar & (cos >= np.cos(np.deg2rad(agree_deg)))
    return np.where(agree[:, None], normals, np.nan)
