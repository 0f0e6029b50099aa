"""The edge-selection program as solver-agnostic data (docs/edge_selection.md#3-the-binary-program).

Columns: ``x_e ∈ {0, 1}`` per candidate edge, ``y_p ∈ {0, 1}`` per point that ends some candidate
edge, and ``d_p ∈ [0, D]`` (continuous, integral at every integral ``x``), the selected degree of
``p``. Rows, in this order:

* degree    ``d_p − Σ_{e ∋ p} x_e = 0``                                               (U rows)
* cover     ``y_p − d_p ≤ 0``: a point counts only if a selected edge uses it          (U rows)
* cap       ``d_p − D · y_p ≤ 0``: at most ``D`` selected edges per point, none at a point
            that is off (so ``x_e ≤ y_i, y_j`` holds without a row per edge)       (U rows)
* lower     ``d_i + d_j − (lo + 2) · x_e ≥ 0``, i.e. ``Σ_{f ∈ Ω_e} x_f ≥ lo`` if ``x_e = 1``
* upper     ``d_i + d_j + (S_e − hi − 2) · x_e ≤ S_e``, i.e. ``Σ_{f ∈ Ω_e} x_f ≤ hi`` if
            ``x_e = 1``, where ``S_e = min(D, deg_i − 1) + min(D, deg_j − 1)`` bounds the
            neighbours of an unselected ``e``; only rows with ``S_e > hi``
* blob      ``Σ_{p uses blob (c, b)} y_p ≤ 1`` for blobs used by ≥ 2 points
* close     ``y_i + y_j ≤ 1`` for points closer than the exclusion distance (no two dots of the
            layout are that close)
* count     ``Σ_e x_e ≤ n_e`` (single solve) or ``= n`` (the paper's decreasing loop)   (1 row)

``Ω_e`` are the candidate edges sharing an endpoint with ``e`` (``Σ_{f ∈ Ω_e} x_f = d_i + d_j −
2 x_e``), ``deg_p`` the candidate degree. Objective (minimised)::

    Σ_e (−edge_reward + cost_weight · c_e) x_e + Σ_p (point_cost − support_weight · v_p^k) · y_p,
    c_e = 1 / max(|Ω_e|, 1),  v_p = number of cameras supporting p,  k = support_exponent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from spinemocap.optim.lp import BinaryProgram

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class EdgeProgram:
    """A built program and how its columns and rows map back to edges and points.

    program : the MIP; its last row is the edge-count row
    edges : (E, 2) candidate edges (point indices)
    points_used : (U,) point index of each ``y`` column
    omega : (E,) ``|Ω_e|``, candidate edges sharing an endpoint with each edge
    count_row : index of the edge-count row
    edge_reward : the per-edge reward the program was built with
    """

    program: BinaryProgram
    edges: IntArray
    points_used: IntArray
    omega: IntArray
    count_row: int
    edge_reward: float

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    def with_count(self, lower: float, upper: float, *, edge_reward: float | None = None) -> BinaryProgram:
        """The same program with the edge-count row bounded by ``[lower, upper]`` and, optionally, a
        different per-edge reward (used by the decreasing-``n_e`` loop, where it is a constant)."""
        p = self.program
        row_lower = p.row_lower.copy()
        row_upper = p.row_upper.copy()
        row_lower[self.count_row] = lower
        row_upper[self.count_row] = upper
        cost = p.cost
        if edge_reward is not None:
            cost = cost.copy()
            cost[: self.n_edges] += self.edge_reward - edge_reward
        return BinaryProgram(cost, p.matrix, row_lower, row_upper, p.col_lower, p.col_upper, p.integrality)


def build_edge_program(edges: IntArray, blob_ids: NDArray[np.int32], n_views: NDArray[np.floating] | IntArray,
                       close_pairs: IntArray, *,
                       neighbour_bounds: tuple[int, int], degree_bound: int, n_e: int,
                       edge_reward: float, cost_weight: float, support_weight: float,
                       support_exponent: float, point_cost: float) -> EdgeProgram:
    """Build the program for candidate ``edges (E, 2)`` over points with ``blob_ids (P, C)``.

    Parameters
    ----------
    edges : (E, 2) ndarray of point indices, no edge whose endpoints share a blob
    blob_ids : (P, C) ndarray, blob per camera of every point (−1 none)
    n_views : (P,) ndarray, supporting cameras per point (counted against what the frame offers:
        :func:`spinemocap.stages.edges.support_views`)
    close_pairs : (K, 2) ndarray, point pairs too close to be two dots (at most one is selected)
    neighbour_bounds : (lo, hi), selected neighbours required of every selected edge
    degree_bound : most selected edges at one point
    n_e : upper bound of the edge-count row
    edge_reward, cost_weight, support_weight, support_exponent, point_cost : objective weights
        (module doc)
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    n_edges = len(edges)
    points_used, inverse = np.unique(edges.ravel(), return_inverse=True)
    ends = inverse.reshape(-1, 2)  # (E, 2) endpoints as point-column indices
    n_used = len(points_used)
    lo, hi = neighbour_bounds
    cap = int(degree_bound)
    # Columns: x (E) | y (U) | d (U).
    xs, ys, ds = 0, n_edges, n_edges + n_used
    n_cols = n_edges + 2 * n_used
    e_idx = np.arange(n_edges)
    p_idx = np.arange(n_used)
    degree = np.bincount(ends.ravel(), minlength=n_used).astype(np.int64)  # candidate degree (U,)
    omega = degree[ends[:, 0]] + degree[ends[:, 1]] - 2  # |Ω_e| (E,)

    rows: list[tuple[FloatArray, IntArray, IntArray]] = []  # (values, row offsets, columns) per block
    lower: list[FloatArray] = []
    upper: list[FloatArray] = []
    n_rows = 0

    def block(n: int, values: FloatArray, row: IntArray, col: IntArray, lo_b: FloatArray,
              hi_b: FloatArray) -> int:
        nonlocal n_rows
        rows.append((values, row + n_rows, col))
        lower.append(lo_b)
        upper.append(hi_b)
        first = n_rows
        n_rows += n
        return first

    ones_e, ones_u = np.ones(n_edges), np.ones(n_used)
    # degree: d_p − Σ_{e∋p} x_e = 0
    block(n_used, np.concatenate([ones_u, -np.ones(2 * n_edges)]),
          np.concatenate([p_idx, ends.ravel()]), np.concatenate([ds + p_idx, np.repeat(xs + e_idx, 2)]),
          np.zeros(n_used), np.zeros(n_used))
    # cover: y_p − d_p ≤ 0; degree cap: d_p − cap · y_p ≤ 0
    block(n_used, np.concatenate([ones_u, -ones_u]), np.concatenate([p_idx, p_idx]),
          np.concatenate([ys + p_idx, ds + p_idx]), np.full(n_used, -np.inf), np.zeros(n_used))
    block(n_used, np.concatenate([ones_u, np.full(n_used, -float(cap))]), np.concatenate([p_idx, p_idx]),
          np.concatenate([ds + p_idx, ys + p_idx]), np.full(n_used, -np.inf), np.zeros(n_used))
    # lower neighbour bound: d_i + d_j − (lo + 2) x_e ≥ 0
    if lo > 0:
        block(n_edges, np.concatenate([ones_e, ones_e, np.full(n_edges, -(lo + 2.0))]),
              np.concatenate([e_idx, e_idx, e_idx]),
              np.concatenate([ds + ends[:, 0], ds + ends[:, 1], xs + e_idx]),
              np.zeros(n_edges), np.full(n_edges, np.inf))
    # upper neighbour bound: d_i + d_j + (S_e − hi − 2) x_e ≤ S_e where it can bind, with
    # S_e = min(cap, deg_i − 1) + min(cap, deg_j − 1), the most neighbours e can have when off.
    reach = np.minimum(cap, degree[ends[:, 0]] - 1) + np.minimum(cap, degree[ends[:, 1]] - 1)
    binding = np.flatnonzero(reach > hi)
    if len(binding):
        k = np.arange(len(binding))
        block(len(binding),
              np.concatenate([np.ones(2 * len(binding)), (reach[binding] - hi - 2).astype(float)]),
              np.concatenate([k, k, k]),
              np.concatenate([ds + ends[binding, 0], ds + ends[binding, 1], xs + binding]),
              np.full(len(binding), -np.inf), reach[binding].astype(float))
    # blob exclusion: Σ_{p uses (c, b)} y_p ≤ 1
    blob_row, blob_point = _blob_rows(np.asarray(blob_ids)[points_used])
    n_blob = int(blob_row.max()) + 1 if len(blob_row) else 0
    if n_blob:
        block(n_blob, np.ones(len(blob_row)), blob_row, ys + blob_point, np.full(n_blob, -np.inf),
              np.ones(n_blob))
    # proximity exclusion: y_i + y_j ≤ 1 for points too close to be two dots
    column = np.full(len(blob_ids), -1, dtype=np.int64)
    column[points_used] = p_idx
    close = column[np.asarray(close_pairs, dtype=np.int64).reshape(-1, 2)]
    close = close[np.all(close >= 0, axis=1)]
    if len(close):
        k = np.arange(len(close))
        block(len(close), np.ones(2 * len(close)), np.concatenate([k, k]), ys + close.T.ravel(),
              np.full(len(close), -np.inf), np.ones(len(close)))
    # edge count: Σ x_e ≤ n_e
    count_row = block(1, ones_e, np.zeros(n_edges, dtype=np.int64), xs + e_idx, np.array([-np.inf]),
                      np.array([float(n_e)]))

    values = np.concatenate([r[0] for r in rows])
    row_index = np.concatenate([r[1] for r in rows])
    col_index = np.concatenate([r[2] for r in rows])
    matrix = sp.csr_matrix((values, (row_index, col_index)), shape=(n_rows, n_cols))
    matrix.eliminate_zeros()

    paper_cost = 1.0 / np.maximum(omega, 1)
    support = np.asarray(n_views, dtype=float)[points_used] ** support_exponent
    cost = np.concatenate([-edge_reward + cost_weight * paper_cost, point_cost - support_weight * support,
                           np.zeros(n_used)])
    col_upper = np.concatenate([np.ones(n_edges + n_used), np.full(n_used, float(cap))])
    integrality = np.concatenate([np.ones(n_edges + n_used, dtype=bool), np.zeros(n_used, dtype=bool)])
    program = BinaryProgram(cost=cost, matrix=matrix, row_lower=np.concatenate(lower),
                            row_upper=np.concatenate(upper), col_lower=np.zeros(n_cols),
                            col_upper=col_upper, integrality=integrality)
    return EdgeProgram(program, edges, points_used, omega, count_row, float(edge_reward))


def _blob_rows(blob_ids: NDArray[np.int32]) -> tuple[IntArray, IntArray]:
    """Blobs (camera, index) used by at least two of the points ``blob_ids (U, C)``: one row per
    such blob; returns ``(row, point)`` of every nonzero."""
    point, cam = np.nonzero(blob_ids >= 0)
    if len(point) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    key = cam.astype(np.int64) * (int(blob_ids.max()) + 1) + blob_ids[point, cam]
    _, row, count = np.unique(key, return_inverse=True, return_counts=True)
    shared = count[row] >= 2
    _, new_row = np.unique(row[shared], return_inverse=True)
    return new_row.astype(np.int64), point[shared].astype(np.int64)
