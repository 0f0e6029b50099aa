"""Template initialisation: the whole layout laid along the feasible points, rows labelled (docs/model_fitting.md#template-initialisation).

Correspondence is decided here, before any continuous optimisation, with every cue a frame offers:

1. **Curve and frame.** A cubic centre curve with its frame field is fitted to the feasible set
   ``F`` (:mod:`spinemocap.stages.fit.curve`); its arc length grows along the up axis (row 1 caudal)
   and its across direction is ``T × n`` with ``n`` towards the cameras (the subject's left is
   ``n × up``). Each point gets tape coordinates ``(s, u, v)``.
2. **Rows.** Points are grouped into row clusters along ``s`` (gaps wider than half the closest
   row pitch, allowing for stretch); points far off the surface or beside the tape are ghosts.
3. **Sequence alignment.** A dynamic programme assigns the clusters, in order, to layout rows
   (strictly increasing), or declares them ghosts. Costs: the across pattern of each cluster
   against the row's dot positions (the 2/3 pattern; a small per-row shift allowed), the spacing of
   consecutive assigned clusters against the layout's row spacing times a global stretch ``λ``
   (a grid; a prior keeps it near 1), a cost per layout row with no points and per ghost point.
   A row count that leaves observed rows outside the template is therefore impossible.
   Hypotheses are the best alignments with the largest cluster (the *anchor*) on each layout row.
   The alignment runs twice: after the first pass the curve is refitted through the dots moved
   onto the centre line by their assigned across offsets (which removes the bias of one-sided
   occlusion), and the second pass uses a tighter across tolerance.
4. **Image cues.** Each hypothesis places the full template in 3D (unassigned rows interpolated,
   or extrapolated with ``λ`` along the curve's straight continuation — the template is never
   stretched over the visible part) and is projected into every camera: for every dot and camera
   that faces it, a 2D blob within a gate and the tape mask under the projection count as hits.
   This decides between alignments that ``F`` alone cannot (rows seen by one camera only, the
   strip's visible end beyond its last holes, shifts by two rows that keep the 2/3 pattern).
5. **Previous frame.** In temporal mode the distance of each hypothesis from the previous fit is a
   cost, and when the previous fit explains ``F`` (rigid ICP from it matches most points) it is
   used directly (``source = "warm"``) and the search is skipped.

The chosen hypothesis's cost and the margin to the runner-up are reported (a small margin = an
ambiguous frame). ``search=False`` gives the paper's plain initialisation instead: row 1 on the
lowest cluster, the template laid along the curve without any search.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from spinemocap.geometry.projector import Projector, focal_px
from spinemocap.layout import TapeLayout, closest_pair
from spinemocap.stages.fit.curve import TapeCurve, fit_curve
from spinemocap.stages.fit.problem import FeasiblePoints, FitProblem
from spinemocap.types import DotStatus, TapeFit

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
_INF = 1e18


@dataclass(frozen=True, slots=True)
class TemplateParams:
    """Parameters of the template initialisation (costs are dimensionless, per point or row).

    Attributes
    ----------
    search : discrete row-offset search with every cue (True) or the paper's plain laying (False)
    ghost_cost : per feasible point left unexplained. Default 6.0.
    missing_row_cost : per layout row without feasible points. Default 1.0.
    across_sigma_mm : across-tape tolerance of a point on its dot. Default 2.0.
    across_gate_mm : beyond this a point does not belong to the dot. Default 5.0.
    shift_sigma_mm : (first pass, second pass) prior on a row's across shift. Default (4.0, 1.5).
    spacing_sigma : relative tolerance of consecutive row spacings against ``λ``. Default 0.07.
    stretch_sigma : prior on the global stretch ``λ`` (log scale). Default 0.12.
    stretch_range : grid range of ``λ``. Default (0.75, 1.35); stretch_step : 0.05.
    off_surface_mm : a point farther than this from the curve's surface is a ghost. Default 8.0.
    blob_weight : reward per (dot, camera) with a 2D blob within the gate. Default 1.0.
    mask_weight : reward per (dot, camera) projecting onto the tape mask. Default 0.5.
    gate_fraction : blob gate as a fraction of the closest dot spacing. Default 0.4.
    max_view_angle_deg : a dot counts in cameras within this angle of its normal. Default 75.
    previous_weight, previous_scale_mm : cost ``w · min(Δ/scale, 3)²`` of the mean distance ``Δ``
        from the previous fit. Defaults 4.0, 12.0.
    warm_start : use the previous fit directly when it explains ``F``. Default True.
    warm_gate_mm : ICP match distance for the warm start. Default 5.0.
    warm_min_fraction : fraction of ``F`` the previous fit must explain. Default 0.7.
    max_hypotheses : hypotheses scored with the image cues. Default 6.
    hypothesis_window : alignment cost above the best still scored. Default 30.
    """

    search: bool = True
    ghost_cost: float = 6.0
    missing_row_cost: float = 1.0
    across_sigma_mm: float = 2.0
    across_gate_mm: float = 5.0
    shift_sigma_mm: tuple[float, float] = (4.0, 1.5)
    spacing_sigma: float = 0.07
    stretch_sigma: float = 0.12
    stretch_range: tuple[float, float] = (0.75, 1.35)
    stretch_step: float = 0.05
    off_surface_mm: float = 8.0
    blob_weight: float = 1.0
    mask_weight: float = 0.5
    gate_fraction: float = 0.4
    max_view_angle_deg: float = 75.0
    previous_weight: float = 4.0
    previous_scale_mm: float = 12.0
    warm_start: bool = True
    warm_gate_mm: float = 5.0
    warm_min_fraction: float = 0.7
    max_hypotheses: int = 6
    hypothesis_window: float = 30.0

    def __post_init__(self) -> None:
        if self.stretch_range[0] <= 0 or self.stretch_range[1] < self.stretch_range[0]:
            raise ValueError(f"stretch_range must be 0 < lo ≤ hi, got {self.stretch_range}")
        if self.max_hypotheses < 1:
            raise ValueError("max_hypotheses must be ≥ 1")


@dataclass(frozen=True, slots=True, eq=False)
class TemplateInit:
    """The initial template: every layout dot placed in 3D (mm) with its frame.

    positions_mm, normals, tangents, crosses : (D, 3); stretch : (D,) local stretch factor
    assigned : (D,) index into the feasible set of the point taken for each dot, −1 if none
    cost : total cost of the chosen hypothesis; margin : runner-up's cost minus it (inf if none)
    source : "search", "plain" or "warm"; anchor_row : layout row of the anchor cluster (0 if warm)
    """

    positions_mm: FloatArray
    normals: FloatArray
    tangents: FloatArray
    crosses: FloatArray
    stretch: FloatArray
    assigned: IntArray
    cost: float
    margin: float
    source: str
    anchor_row: int = 0
    n_hypotheses: int = 1
    diagnostics: dict[str, float] = field(default_factory=dict)


# --- rows and alignment -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class _RowModel:
    """Layout rows: ``y (R,)``, per row the dot indices sorted by x, and the x values."""

    y: FloatArray
    dots: tuple[IntArray, ...]
    xs: tuple[FloatArray, ...]
    min_pitch: float
    min_spacing: float
    padded_xs: FloatArray  # (R, X) NaN padded
    padded_dots: IntArray  # (R, X) −1 padded

    @classmethod
    def of(cls, layout: TapeLayout) -> _RowModel:
        cached = _ROW_MODELS.get(id(layout))
        if cached is not None and cached[0] is layout:
            return cached[1]
        model = cls._build(layout)
        if len(_ROW_MODELS) > 32:
            _ROW_MODELS.clear()
        _ROW_MODELS[id(layout)] = (layout, model)
        return model

    @classmethod
    def _build(cls, layout: TapeLayout) -> _RowModel:
        dots, xs, ys = [], [], []
        for r in range(1, layout.n_rows + 1):
            idx = np.flatnonzero(layout.rows == r)
            idx = idx[np.argsort(layout.xy_mm[idx, 0])]
            dots.append(idx)
            xs.append(layout.xy_mm[idx, 0])
            ys.append(float(layout.xy_mm[idx, 1].mean()))
        y = np.array(ys)
        pitch = float(np.diff(y).min()) if len(y) > 1 else 1.0
        spacing = closest_pair(layout.xy_mm)[2]
        width = max(len(x) for x in xs)
        pxs = np.full((len(xs), width), np.nan)
        pdots = np.full((len(xs), width), -1, dtype=np.int64)
        for r, (x, d) in enumerate(zip(xs, dots, strict=True)):
            pxs[r, : len(x)] = x
            pdots[r, : len(d)] = d
        return cls(y, tuple(dots), tuple(xs), pitch, spacing, pxs, pdots)


_ROW_MODELS: dict[int, tuple[TapeLayout, _RowModel]] = {}


def _clusters(s: FloatArray, gap: float) -> IntArray:
    """Cluster labels of sorted-by-``s`` groups separated by more than ``gap``."""
    order = np.argsort(s)
    breaks = np.concatenate([[0], (np.diff(s[order]) > gap).astype(np.int64)])
    labels = np.empty(len(s), dtype=np.int64)
    labels[order] = np.cumsum(breaks)
    return labels


@dataclass(frozen=True, slots=True, eq=False)
class _Pattern:
    cost: FloatArray  # (K, R) best cost of cluster k on row r
    shift: FloatArray  # (K, R) its across shift
    u: FloatArray  # (P,) across coordinate of each (good) point
    labels: IntArray  # (P,) cluster of each point


def _pattern_costs(u: FloatArray, labels: IntArray, n_clusters: int, rows: _RowModel, p: TemplateParams,
                   shift_sigma: float) -> _Pattern:
    """Across-pattern cost of every cluster on every row, vectorised over clusters, rows and shifts."""
    step = 0.5 if shift_sigma < 2.5 else 1.0
    shifts = np.arange(-2.5 * shift_sigma, 2.5 * shift_sigma + 1e-9, step)
    types, type_of_row = np.unique(np.array([np.round(x, 3) for x in _padded(rows.xs)]), axis=0,
                                   return_inverse=True)
    order = np.argsort(labels, kind="stable")
    counts = np.bincount(labels, minlength=n_clusters)
    n_m = int(counts.max())
    slot = np.arange(len(labels)) - np.repeat(np.cumsum(counts) - counts, counts)
    um = np.full((n_clusters, n_m), np.nan)
    um[labels[order], slot] = u[order]
    # (S, K, M, T, X): member to every dot of every row type under every shift
    diff = um[None, :, :, None, None] - shifts[:, None, None, None, None] - types[None, None, None, :, :]
    d2 = np.where(np.isfinite(diff), diff * diff, np.inf)
    near = np.argmin(d2, axis=4)
    dmin = np.min(d2, axis=4)
    member = np.isfinite(um)[None, :, :, None]
    inside = member & (dmin < p.across_gate_mm**2)
    c = np.where(inside, dmin / p.across_sigma_mm**2, np.where(member, p.ghost_cost, 0.0)).sum(axis=2)  # (S, K, T)
    for x in range(types.shape[1]):
        on = np.sum(inside & (near == x), axis=2)
        c = c + p.ghost_cost * np.maximum(on - 1, 0)
    c = c + ((shifts / shift_sigma) ** 2)[:, None, None]
    best = np.argmin(c, axis=0)  # (K, T)
    cost_t = np.min(c, axis=0)
    return _Pattern(cost_t[:, type_of_row], shifts[best][:, type_of_row], u, labels)


def _padded(xs: tuple[FloatArray, ...]) -> list[FloatArray]:
    n = max(len(x) for x in xs)
    return [np.concatenate([x, np.full(n - len(x), np.nan)]) for x in xs]


def _point_dots(pattern: _Pattern, rows_of_cluster: IntArray, rows: _RowModel, p: TemplateParams) -> IntArray:
    """Per point its dot under an assignment of clusters to rows (−1: ghost); one point per dot
    within a cluster (clusters share rows only in the first pass, which keeps each on its best row)."""
    r = rows_of_cluster[pattern.labels]  # (P,)
    out = np.full(len(r), -1, dtype=np.int64)
    on = np.flatnonzero(r >= 0)
    if len(on) == 0:
        return out
    xs = rows.padded_xs[r[on]]  # (P', X)
    d = np.abs(pattern.u[on, None] - pattern.shift[pattern.labels[on], r[on]][:, None] - xs)
    d = np.where(np.isfinite(d), d, np.inf)
    near = np.argmin(d, axis=1)
    dist = d[np.arange(len(on)), near]
    dots = np.where(dist < p.across_gate_mm, rows.padded_dots[r[on], near], -1)
    # one point per dot and cluster: the closest keeps it
    lab = pattern.labels[on]
    order = np.lexsort((dist, dots, lab))
    first = np.ones(len(order), dtype=bool)
    first[1:] = (dots[order][1:] != dots[order][:-1]) | (lab[order][1:] != lab[order][:-1])
    keep = np.zeros(len(on), dtype=bool)
    keep[order[first]] = True
    out[on] = np.where(keep, dots, -1)
    return out


@dataclass(frozen=True, slots=True, eq=False)
class _Alignment:
    cost: float
    rows_of_cluster: IntArray  # (K,) layout row index (0-based) or −1 ghost
    stretch: float
    anchor_row: int


def _align(centres: FloatArray, sizes: FloatArray, pattern: _Pattern, rows: _RowModel, anchor: int,
           p: TemplateParams, max_skip: int = 3) -> list[_Alignment]:
    """Sequence alignment of clusters (sorted by ``centres``) to rows; best per anchor row.

    ``fwd[l, k, r]``: best cost of clusters ``0..k`` with cluster ``k`` on row ``r`` under stretch
    ``λ_l``; ``bwd`` the same for ``k..K−1``; a step may skip up to ``max_skip`` clusters (ghosts)
    and any number of rows (missing rows). ``tf[k, l, j, r', r]`` is the cost of the step from
    cluster ``k − 1 − j`` on row ``r'`` to cluster ``k`` on row ``r``.
    """
    n_k, n_r = pattern.cost.shape
    lam = np.arange(p.stretch_range[0], p.stretch_range[1] + 1e-9, p.stretch_step)
    n_l = len(lam)
    y = rows.y
    dy = y[None, :] - y[:, None]  # (R', R): y_r − y_r'
    valid = dy > 1e-9
    skip_rows = (np.arange(n_r)[None, :] - np.arange(n_r)[:, None] - 1) * p.missing_row_cost  # (R', R)
    cum_ghost = np.concatenate([[0.0], np.cumsum(sizes * p.ghost_cost)])
    n_s = max_skip + 1
    kk = np.arange(n_k)[:, None]
    jj = np.arange(n_s)[None, :]
    k_from = kk - 1 - jj  # (K, S): step j goes from cluster k − 1 − j to cluster k
    has = k_from >= 0
    ds = np.where(has, centres[:, None] - centres[np.maximum(k_from, 0)], np.nan)
    between = np.where(has, cum_ghost[kk] - cum_ghost[np.maximum(k_from + 1, 0)], 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = (ds[:, None, :, None, None] / np.where(valid, dy, 1.0)[None, None, None]
                 / lam[None, :, None, None, None])  # (K, L, S, R', R)
        lr = np.log(np.where(ratio > 1e-9, ratio, 1e-9))
    ok = has[:, None, :, None, None] & valid[None, None, None] & (np.abs(lr) < 0.35)
    tf = np.where(ok, (lr / p.spacing_sigma) ** 2 + skip_rows + between[:, None, :, None, None], _INF)
    rows_idx = np.arange(n_r)
    fwd = np.full((n_l, n_k, n_r), _INF)
    fwd_ptr = np.full((n_l, n_k, n_r), -1, dtype=np.int64)  # flat (k', r') or −1 = start
    for k in range(n_k):
        start = cum_ghost[k] + rows_idx * p.missing_row_cost
        m = min(k, n_s)
        if m:
            prev = fwd[:, k - 1 - np.arange(m)]  # (L, m, R')
            cand = (prev[..., None] + tf[k, :, :m]).reshape(n_l, m * n_r, n_r)
            arg = np.argmin(cand, axis=1)
            val = np.min(cand, axis=1)
            better = val < start
            kp = k - 1 - arg // n_r
            fwd[:, k] = np.where(better, val, start) + pattern.cost[k][None]
            fwd_ptr[:, k] = np.where(better, kp * n_r + arg % n_r, -1)
        else:
            fwd[:, k] = start[None] + pattern.cost[k][None]
    bwd = np.full((n_l, n_k, n_r), _INF)
    bwd_ptr = np.full((n_l, n_k, n_r), -1, dtype=np.int64)  # flat (k'', r'') or −1 = end
    for k in range(n_k - 1, -1, -1):
        end = (cum_ghost[n_k] - cum_ghost[k + 1]) + (n_r - 1 - rows_idx) * p.missing_row_cost
        m = min(n_k - 1 - k, n_s)
        if m:
            succ = k + 1 + np.arange(m)
            tr = tf[succ, :, np.arange(m)]  # (m, L, R(k), R(k''))
            cand = tr + np.moveaxis(bwd[:, succ], 0, 1)[:, :, None, :]  # (m, L, R, R'')
            cand = np.moveaxis(cand, 0, 2).reshape(n_l, n_r, m * n_r)  # (L, R, m·R'')
            arg = np.argmin(cand, axis=2)
            val = np.min(cand, axis=2)
            better = val < end
            kn = k + 1 + arg // n_r
            bwd[:, k] = np.where(better, val, end) + pattern.cost[k][None]
            bwd_ptr[:, k] = np.where(better, kn * n_r + arg % n_r, -1)
        else:
            bwd[:, k] = end[None] + pattern.cost[k][None]
    prior = (np.log(lam) / p.stretch_sigma) ** 2
    total = fwd[:, anchor] + bwd[:, anchor] - pattern.cost[anchor][None] + prior[:, None]  # (L, R)
    out: list[_Alignment] = []
    for r in range(n_r):
        li = int(np.argmin(total[:, r]))
        if total[li, r] >= _INF / 2:
            continue
        assign = np.full(n_k, -1, dtype=np.int64)
        assign[anchor] = r
        k, rr = anchor, r
        while fwd_ptr[li, k, rr] >= 0:
            k, rr = divmod(int(fwd_ptr[li, k, rr]), n_r)
            assign[k] = rr
        k, rr = anchor, r
        while bwd_ptr[li, k, rr] >= 0:
            k, rr = divmod(int(bwd_ptr[li, k, rr]), n_r)
            assign[k] = rr
        out.append(_Alignment(float(total[li, r]), assign, float(lam[li]), r))
    return out


# --- placing hypotheses --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class _Hypothesis:
    alignment: _Alignment
    positions_mm: FloatArray
    normals: FloatArray
    tangents: FloatArray
    crosses: FloatArray
    assigned: IntArray
    row_s: FloatArray


def _place(curve: TapeCurve, coords: FloatArray, pattern: _Pattern, al: _Alignment, rows: _RowModel,
           layout: TapeLayout, point_index: IntArray, p: TemplateParams) -> _Hypothesis:
    n_r = len(rows.y)
    s_pts = coords[:, 0]
    row_s = np.full(n_r, np.nan)
    row_shift = np.zeros(n_r)
    assigned = np.full(layout.n_dots, -1, dtype=np.int64)
    dots = _point_dots(pattern, al.rows_of_cluster, rows, p)
    ok = dots >= 0
    assigned[dots[ok]] = point_index[ok]
    r_pts = al.rows_of_cluster[pattern.labels]
    use = ok | ~np.isin(pattern.labels, pattern.labels[ok])  # a cluster without any dot: all its points
    use &= r_pts >= 0
    sums = np.bincount(r_pts[use], weights=s_pts[use], minlength=n_r)
    counts = np.bincount(r_pts[use], minlength=n_r)
    row_s = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    assigned_rows = al.rows_of_cluster >= 0
    row_shift[al.rows_of_cluster[assigned_rows]] = pattern.shift[np.flatnonzero(assigned_rows),
                                                                 al.rows_of_cluster[assigned_rows]]
    have = np.flatnonzero(np.isfinite(row_s))
    if len(have) == 0:
        raise ValueError("alignment assigns no rows")
    ys = rows.y
    if len(have) == 1:
        row_s = row_s[have[0]] + al.stretch * (ys - ys[have[0]])
    else:
        inner = np.interp(ys, ys[have], row_s[have])
        lo, hi = have[0], have[-1]
        inner = np.where(ys < ys[lo], row_s[lo] + al.stretch * (ys - ys[lo]), inner)
        row_s = np.where(ys > ys[hi], row_s[hi] + al.stretch * (ys - ys[hi]), inner)
    row_shift = np.interp(ys, ys[have], row_shift[have]) if len(have) else row_shift
    dot_row = layout.rows - 1
    s = row_s[dot_row]
    u = layout.xy_mm[:, 0] + row_shift[dot_row]
    t, b, n = curve.frame(s)
    return _Hypothesis(al, curve.place(s, u), n, t, b, assigned, row_s)


def _image_scores(hyps: list[_Hypothesis], problem: FitProblem, projector: Projector, rows: _RowModel,
                  p: TemplateParams) -> FloatArray:
    """Blob and mask hits of each hypothesis, (H,)."""
    pos = np.stack([h.positions_mm for h in hyps])  # (H, D, 3)
    nrm = np.stack([h.normals for h in hyps])
    n_h, n_d = pos.shape[:2]
    px = projector.project(pos)  # (C, H, D, 2)
    cos = projector.view_cosines(pos, nrm)  # (C, H, D)
    vis = (cos > np.cos(np.deg2rad(p.max_view_angle_deg))) & projector.in_image(px, 1.0)
    depth = projector.depth_mm(pos)
    gate = p.gate_fraction * rows.min_spacing * focal_px(projector)[:, None, None] / np.maximum(depth, 1.0)
    score = np.zeros(n_h)
    for c, dots in enumerate(problem.detections.dots):
        if len(dots) and vis[c].any():
            d2 = np.sum((px[c][:, :, None, :] - dots.centres_px[None, None]) ** 2, axis=-1)  # (H, D, B)
            hit = vis[c] & (np.sqrt(np.nanmin(np.where(np.isfinite(d2), d2, np.inf), axis=2)) < gate[c])
            score += p.blob_weight * hit.sum(axis=1)
        mask = problem.masks[c] if problem.masks is not None else None
        if mask is not None and vis[c].any():
            h, w = mask.shape
            uv = np.round(np.nan_to_num(px[c], nan=-1.0)).astype(np.int64)
            inside = vis[c] & (uv[..., 0] >= 0) & (uv[..., 0] < w) & (uv[..., 1] >= 0) & (uv[..., 1] < h)
            on = np.zeros((n_h, n_d), dtype=bool)
            on[inside] = mask[uv[..., 1][inside], uv[..., 0][inside]]
            score += p.mask_weight * on.sum(axis=1)
    return score


def _previous_costs(hyps: list[_Hypothesis], previous_mm: FloatArray | None, p: TemplateParams) -> FloatArray:
    if previous_mm is None:
        return np.zeros(len(hyps))
    ok = np.all(np.isfinite(previous_mm), axis=1)
    if not ok.any():
        return np.zeros(len(hyps))
    pos = np.stack([h.positions_mm for h in hyps])
    dist = np.linalg.norm(pos[:, ok] - previous_mm[None, ok], axis=-1).mean(axis=1)
    return p.previous_weight * np.minimum(dist / p.previous_scale_mm, 3.0) ** 2


# --- the entry point -------------------------------------------------------------------------------


def previous_positions_mm(previous: TapeFit | None, n_dots: int) -> FloatArray | None:
    """The previous fit's positions in mm with NaN for missing dots, or None."""
    if previous is None or len(previous.positions_m) != n_dots:
        return None
    pos = np.where((previous.status != DotStatus.MISSING)[:, None], previous.positions_m * 1000.0, np.nan)
    return pos if np.isfinite(pos).all(axis=1).sum() >= 3 else None


def initialise_template(problem: FitProblem, params: TemplateParams | None = None, *,
                        previous: TapeFit | None = None, projector: Projector | None = None) -> TemplateInit | None:
    """Lay the layout's template onto the frame's feasible points; None if there is nothing to fit.

    Parameters
    ----------
    problem : the frame
    params : search parameters (defaults: :class:`TemplateParams`)
    previous : the previous frame's fit (temporal mode): warm start and a cost on jumping from it
    projector : the rig's :class:`Projector` (built if not given)
    """
    p = TemplateParams() if params is None else params
    layout = problem.layout
    projector = Projector.of(problem.rig) if projector is None else projector
    feasible = problem.feasible()
    prev_mm = previous_positions_mm(previous, layout.n_dots)
    if prev_mm is not None and p.warm_start:
        warm = _warm_start(feasible, prev_mm, layout, p)
        if warm is not None:
            return warm
    if len(feasible) < 3:
        return None
    rows = _RowModel.of(layout)
    axes: list[FloatArray | None] = [None]
    c = feasible.positions_mm - feasible.positions_mm.mean(axis=0)
    _, sv, vt = np.linalg.svd(c, full_matrices=False)
    if len(sv) > 1 and sv[0] < 1.3 * sv[1]:  # too short to tell along from across: try both
        axes.append(vt[1])
    best: tuple[float, TemplateInit] | None = None
    for axis in axes:
        result = _search(problem, feasible, rows, axis, prev_mm, projector, p)
        if result is not None and (best is None or result.cost < best[0]):
            best = (result.cost, result)
    return None if best is None else best[1]


def _search(problem: FitProblem, feasible: FeasiblePoints, rows: _RowModel, axis: FloatArray | None,
            prev_mm: FloatArray | None, projector: Projector, p: TemplateParams) -> TemplateInit | None:
    layout = problem.layout
    pts = feasible.positions_mm
    # support: points with more selected edges and more views are less likely ghosts
    sel = problem.selection.selected_edges
    degree = np.zeros(len(problem.selection.points), dtype=np.int64)
    np.add.at(degree, sel.ravel(), 1)
    support = np.minimum(degree[feasible.index] / 3.0, 1.0) * np.where(feasible.n_views >= 3, 1.0, 0.5)
    try:
        curve = fit_curve(pts, feasible.normals, problem.up, axis=axis, weights=support)
        for limit in (1.5 * p.off_surface_mm,):  # a robust refit: drop ghosts
            co = curve.coordinates(pts)
            w = support * ((np.abs(co[:, 2]) < limit) & (np.abs(co[:, 1]) < layout.tape_width_mm / 2 + 5))
            if (w > 0).sum() < 3 or np.array_equal(w > 0, support > 0):
                break
            curve = fit_curve(pts, feasible.normals, problem.up, axis=axis, weights=w)
    except (ValueError, np.linalg.LinAlgError):
        return None
    gap = 0.5 * rows.min_pitch * (1.0 - layout.stretch)
    point_index = np.arange(len(pts))
    hyps: list[_Hypothesis] = []
    align: list[_Alignment] = []
    for pass_no, shift_sigma in enumerate(p.shift_sigma_mm):
        coords = curve.coordinates(pts)
        good = (np.abs(coords[:, 2]) < p.off_surface_mm) & (np.abs(coords[:, 1]) < layout.tape_width_mm / 2 + 5)
        if good.sum() == 0:
            return None
        labels_good = _clusters(coords[good, 0], gap)
        n_k = int(labels_good.max()) + 1
        centres = np.array([coords[good, 0][labels_good == k].mean() for k in range(n_k)])
        sizes = np.bincount(labels_good, minlength=n_k).astype(float)
        pattern = _pattern_costs(coords[good, 1], labels_good, n_k, rows, p, shift_sigma)
        mid = np.median(centres)
        anchor = int(np.lexsort((np.abs(centres - mid), -sizes))[0])
        ghosts_out = float((~good).sum()) * p.ghost_cost
        if pass_no == 0 and len(p.shift_sigma_mm) > 1 and p.search:
            # first pass: every cluster on its best-fitting row (pattern only); enough to move the
            # dots onto the centre line for the refit below
            align = [_Alignment(0.0, np.argmin(pattern.cost, axis=1), 1.0, 0)]
        elif not p.search:
            first = np.zeros(n_k, dtype=np.int64) - 1
            order = np.argsort(centres)
            # the paper's laying: row 1 on the lowest cluster, λ = 1, clusters to the nearest rows
            rel = (centres[order] - centres[order[0]]) + rows.y[0]
            first[order] = np.clip(np.searchsorted(rows.y, rel - rows.min_pitch / 2), 0, len(rows.y) - 1)
            align = [_Alignment(0.0, first, 1.0, int(first[anchor]))]
        else:
            align = _align(centres, sizes, pattern, rows, anchor, p)
            align = [_Alignment(a.cost + ghosts_out, a.rows_of_cluster, a.stretch, a.anchor_row) for a in align]
        if not align:
            return None
        align.sort(key=lambda a: a.cost)
        gi = point_index[good]
        if pass_no == 0 and len(p.shift_sigma_mm) > 1:
            # refit the centre line through the dots moved by their assigned across offsets
            x_of = np.full(len(pts), np.nan)
            weight = np.zeros(len(pts))
            dots = _point_dots(pattern, align[0].rows_of_cluster, rows, p)
            ok = dots >= 0
            x_of[gi[ok]] = layout.xy_mm[dots[ok], 0]
            # rows with one point cannot say where the centre is: they barely count
            per_cluster = np.bincount(pattern.labels[ok], minlength=n_k)
            weight[gi[ok]] = np.where(per_cluster[pattern.labels[ok]] >= 2, 1.0, 0.05)
            have = np.flatnonzero(np.isfinite(x_of))
            if len(have) >= 3:
                _, b_dir, _ = curve.frame(coords[have, 0])
                centre_pts = pts.copy()
                centre_pts[have] = pts[have] - x_of[have, None] * b_dir
                try:
                    curve = fit_curve(pts, feasible.normals, problem.up, axis=axis, weights=weight,
                                      centre_points_mm=centre_pts)
                except (ValueError, np.linalg.LinAlgError):
                    pass
            continue
        window = [a for a in align if a.cost <= align[0].cost + p.hypothesis_window][: p.max_hypotheses]
        hyps = [_place(curve, coords[good], pattern, a, rows, layout, gi, p) for a in window]
    if not hyps:
        return None
    costs = np.array([h.alignment.cost for h in hyps])
    if len(hyps) > 1 and p.search:
        costs = costs - _image_scores(hyps, problem, projector, rows, p) + _previous_costs(hyps, prev_mm, p)
    order = np.argsort(costs)
    h = hyps[int(order[0])]
    margin = float(costs[order[1]] - costs[order[0]]) if len(order) > 1 else float("inf")
    stretch = np.full(layout.n_dots, h.alignment.stretch)
    return TemplateInit(h.positions_mm, h.normals, h.tangents, h.crosses, stretch, h.assigned, float(costs[order[0]]),
                        margin, "search" if p.search else "plain", h.alignment.anchor_row + 1, len(hyps),
                        {"alignment_cost": h.alignment.cost, "stretch": h.alignment.stretch})


# --- warm start --------------------------------------------------------------------------------------


def _kabsch(src: FloatArray, dst: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rotation ``R`` and translation ``t`` with ``dst ≈ src @ R.T + t``."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    u, _, vt = np.linalg.svd((src - cs).T @ (dst - cd))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, cd - cs @ rot.T


def _warm_start(feasible: FeasiblePoints, prev_mm: FloatArray, layout: TapeLayout,
                p: TemplateParams) -> TemplateInit | None:
    """Rigid ICP of the previous fit onto ``F``; the previous labels if it explains most points."""
    pts = feasible.positions_mm
    if len(pts) < 4:
        return None
    ok = np.all(np.isfinite(prev_mm), axis=1)
    src_all = np.where(ok[:, None], prev_mm, 0.0)
    rot, trans = np.eye(3), np.zeros(3)
    matched = np.zeros(0, dtype=bool)
    near = np.zeros(0, dtype=np.int64)
    for it in range(8):
        moved = src_all @ rot.T + trans
        d2 = np.sum((pts[:, None, :] - moved[None, ok]) ** 2, axis=-1)  # (F, D_ok)
        near = np.flatnonzero(ok)[np.argmin(d2, axis=1)]
        dist = np.sqrt(d2.min(axis=1))
        gate = max(p.warm_gate_mm, 12.0 - 2.0 * it)  # start wide (fast motion), tighten
        matched = dist < gate
        if matched.sum() < 3:
            return None
        rot, trans = _kabsch(prev_mm[near[matched]], pts[matched])
    moved = src_all @ rot.T + trans
    dist = np.linalg.norm(pts - moved[near], axis=1)
    matched = dist < p.warm_gate_mm
    # one point per dot
    unique = len(np.unique(near[matched])) == int(matched.sum())
    if matched.mean() < p.warm_min_fraction or not unique or matched.sum() < 4:
        return None
    positions = np.where(ok[:, None], moved, np.nan)
    if not ok.all():  # dots the previous fit did not have: not a complete warm start
        return None
    assigned = np.full(layout.n_dots, -1, dtype=np.int64)
    assigned[near[matched]] = np.flatnonzero(matched)
    from spinemocap.stages.fit.frames import local_frames

    t, b, n = local_frames(positions, layout, np.mean(feasible.normals, axis=0))
    return TemplateInit(positions, n, t, b, np.ones(layout.n_dots), assigned, 0.0, float("inf"), "warm", 0, 1,
                        {"warm_matched": float(matched.mean())})


def supporting_cloud(problem: FitProblem, init: TemplateInit, *, gate_mm: float = 7.0) -> FloatArray:
    """MRF1's point cloud: the feasible set plus candidate points the LP left out near unmatched dots.

    An edge selection loses a lone end row beyond a fully hidden row (its dots have too few edges to
    meet the neighbour bounds); their candidate points are still there. For every template dot
    without a feasible point, the nearest unselected candidate (≥ 2 views) within ``gate_mm`` is
    added, one per dot. Returns ``(F', 3)`` mm.
    """
    feasible = problem.feasible()
    cloud = feasible.positions_mm
    pts = problem.selection.points
    if len(pts) == 0:
        return cloud
    others = np.ones(len(pts), dtype=bool)
    others[feasible.index] = False
    others &= pts.n_views >= 2
    if not others.any():
        return cloud
    cand = pts.positions_m[others] * 1000.0
    lonely = init.positions_mm
    if len(cloud):
        d_f = np.min(np.linalg.norm(lonely[:, None] - cloud[None], axis=-1), axis=1)
        lonely = lonely[d_f > gate_mm]
    if len(lonely) == 0:
        return cloud
    d = np.linalg.norm(lonely[:, None] - cand[None], axis=-1)  # (D', K)
    near = np.argmin(d, axis=1)
    ok = d[np.arange(len(lonely)), near] < gate_mm
    extra = np.unique(near[ok])
    return np.concatenate([cloud, cand[extra]]) if len(extra) else cloud

