"""Partly hidden holes: known-shape ellipses fitted to the arcs of hole outline that border tape.

A hole cut by an occluder (a ball, a finger) is a bay of skin-coloured pixels that runs into the
occluder: no connected component, and often not even the tape mask, separates the two. What stays
reliable is the hole's outline *against tape* — the tape/skin contrast is strong — and the hole's
size and shape, which its whole neighbours show. So:

1. **Edge points.** Sub-pixel points where the coverage ``α`` crosses ½ between two 4-neighbours
   whose darker pixel is tape (inside the mask, dilated by 1 px), outside the windows of the holes
   already accepted. Each gets the outward normal ``n = −∇α/|∇α|`` (Sobel).
2. **Reference shape.** Every accepted whole hole ``k`` gives an ellipse ``xᵀ M_k⁻¹ x = 1`` (its
   second moments, scaled so that its own edge points lie on it on average); a point takes the
   shape of its nearest whole hole.
3. **Votes.** A point on that ellipse with outward normal ``n`` lies at ``M n / √(nᵀ M n)`` from
   the centre: each edge point votes for ``p − M n / √(nᵀ M n)``. Votes of a hole's arc pile up at
   its centre; a larger occluder's outline spreads its votes along a curve. Peaks: 3×3 vote sums
   ≥ ``min_votes`` × the typical number of edge points of a whole hole, local maxima in 5×5.
4. **Fit.** Per peak, Gauss–Newton on the centre (shape fixed) over the edge points within
   ``inlier_px`` of the ellipse whose normals agree with it (three rounds, inliers re-selected).
5. **Judge.** ``arc`` — share of 16 sectors of the ellipse (in its affine-normalised frame, i.e.
   the hole's own circle) that hold inliers; the centre of a disc cut by a convex occluder is
   visible only if more than half of its outline is (≥ 180°); ``residual`` — RMS distance of the
   inliers; ``interior`` — samples inside the ellipse (up to 0.7 of its size): the share coloured
   like the tape (a ghost fitted across tape) and the share coloured like the local hole colour
   (a hole shows flat skin; a ball lying on the tape is shaded), and the coverage at the centre;
   ``sharpness`` — the coverage slope across the inliers against that across whole holes' edges
   (a falling ball's outline is motion-blurred); ``scale`` — the size of a free-scale fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

SECTORS = 16
# interior samples in the unit disc: rings of radius 0 … 0.8
_RHO = np.repeat([0.0, 0.3, 0.5, 0.7], [1, 8, 12, 16])
_PHI = np.concatenate([[0.0], *(2 * np.pi * (np.arange(k) + 0.5) / k for k in (8, 12, 16))])
_UNIT = np.stack([_RHO * np.cos(_PHI), _RHO * np.sin(_PHI)], axis=1)  # (S, 2)


@dataclass(frozen=True, slots=True, eq=False)
class ArcHoles:
    """Ellipses fitted to arcs, one row per vote peak (Q).

    centres_px : (Q, 2) fitted centres, ROI pixels ``(x, y)``
    area_px : (Q,) area of the reference ellipse
    arc : (Q,) share of sectors of the outline holding inliers
    residual_px : (Q,) RMS distance of the inliers from the ellipse
    n_inliers : (Q,) inlier edge points
    tape_inside : (Q,) share of interior samples that are tape
    skin_inside : (Q,) share of interior samples coloured like the local hole colour
    centre_alpha : (Q,) coverage at the centre
    scale : (Q,) size of the ellipse fitted with a free scale, relative to the reference
    scale_residual_px : (Q,) RMS distance of that fit
    spread : (Q,) standard deviation of the coverage of the interior samples
    sharpness : (Q,) median coverage slope of the inliers over that of the whole holes' edges
    centre_step : (Q,) colour difference between the centre (mean of its 3×3 pixels) and
        the skin just inside the seen arc (0.6 of the way from the centre to it), over |hole − tape|
    """

    centres_px: FloatArray
    area_px: FloatArray
    arc: FloatArray
    residual_px: FloatArray
    n_inliers: FloatArray
    tape_inside: FloatArray
    skin_inside: FloatArray
    centre_alpha: FloatArray
    scale: FloatArray
    scale_residual_px: FloatArray
    spread: FloatArray
    sharpness: FloatArray
    centre_step: FloatArray

    def __len__(self) -> int:
        return len(self.centres_px)


def _empty() -> ArcHoles:
    z = np.zeros(0)
    return ArcHoles(np.zeros((0, 2)), z, z, z, z, z, z, z, z, z, z, z, z)


def edge_points(alpha: NDArray[np.float32], tape: BoolArray,
                exclude: BoolArray) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
    """½-crossings of ``alpha (h, w)`` whose darker pixel is ``tape``.

    Returns the points (P, 2) ``(x, y)``, their outward unit normals (P, 2), the coverage slope
    |∇α| (P,) (per px) and whether they touch ``exclude`` (P,).
    """
    gx = cv2.Sobel(alpha, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(alpha, cv2.CV_32F, 0, 1, ksize=3)
    points, normals, excluded = [], [], []
    for horizontal in (True, False):
        if horizontal:
            a, b = alpha[:, :-1], alpha[:, 1:]
            ta, tb, ea, eb = tape[:, :-1], tape[:, 1:], exclude[:, :-1], exclude[:, 1:]
        else:
            a, b = alpha[:-1, :], alpha[1:, :]
            ta, tb, ea, eb = tape[:-1, :], tape[1:, :], exclude[:-1, :], exclude[1:, :]
        hit = ((a - 0.5) * (b - 0.5) < 0) & np.where(a < b, ta, tb)
        ys, xs = np.nonzero(hit)
        va, vb = a[ys, xs].astype(np.float64), b[ys, xs].astype(np.float64)
        t = (va - 0.5) / (va - vb)
        ys2, xs2 = (ys, xs + 1) if horizontal else (ys + 1, xs)
        g = np.stack([gx[ys, xs] + gx[ys2, xs2], gy[ys, xs] + gy[ys2, xs2]], axis=1).astype(np.float64)
        points.append(np.stack([xs + t, ys.astype(np.float64)] if horizontal else [xs.astype(np.float64), ys + t],
                               axis=1))
        normals.append(-g)
        excluded.append(ea[ys, xs] | eb[ys, xs])
    p, n, x = np.concatenate(points), np.concatenate(normals), np.concatenate(excluded)
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-3
    return p[good], n[good] / norm[good, None], norm[good] / 16.0, x[good]


def reference_shapes(centres: FloatArray, moments: FloatArray, points: FloatArray,
                     labels: NDArray[np.int64]) -> FloatArray:
    """Ellipse matrices ``M`` (K, 2, 2) of whole holes: ``4 Σ`` scaled so their edge points fit.

    centres : (K, 2); moments : (K, 3) ``(cxx, cyy, cxy)``; points, labels : edge points (P, 2)
    and their hole 0..K−1 (−1 = none).
    """
    m = 4.0 * np.stack([moments[:, 0], moments[:, 2], moments[:, 2], moments[:, 1]], axis=1).reshape(-1, 2, 2)
    m += np.eye(2) * 1e-6
    inv = np.linalg.inv(m)
    own = labels >= 0
    d = points[own] - centres[labels[own]]
    r2 = np.einsum("pi,pij,pj->p", d, inv[labels[own]], d)
    k = len(centres)
    count = np.bincount(labels[own], minlength=k)
    scale = np.where(count >= 8, np.bincount(labels[own], weights=r2, minlength=k) / np.maximum(count, 1), 1.0)
    return m * scale[:, None, None]


def _residuals(p: FloatArray, n: FloatArray, c: FloatArray, s: FloatArray, inv: FloatArray, radius: FloatArray,
               tol: float) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Distances of edge points ``p`` (K, 2) from ellipses ``c``, ``s² M`` (``inv`` = M⁻¹), their
    Jacobian (K, 3) with respect to ``(cx, cy, s)`` and the inliers (closer than ``tol``, normals
    within ~45° of the ellipse's)."""
    d = p - c
    u = np.einsum("kij,kj->ki", inv, d)
    rho = np.sqrt(np.maximum(np.sum(d * u, axis=1), 1e-12))
    e = (rho - s) * radius
    unit_u = u / np.maximum(np.linalg.norm(u, axis=1), 1e-12)[:, None]
    inlier = (np.abs(e) < tol) & (np.sum(unit_u * n, axis=1) > 0.7)
    jac = np.concatenate([-(radius / rho)[:, None] * u, -radius[:, None]], axis=1)
    return e, jac, inlier


def group_medians(keys: NDArray[np.int64], values: FloatArray) -> tuple[NDArray[np.int64], FloatArray]:
    """The distinct ``keys`` (sorted) and the median of the ``values`` of each (as ``np.median``)."""
    if len(keys) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    order = np.lexsort((values, keys))
    k, v = keys[order], values[order]
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    counts = np.diff(np.r_[starts, len(k)])
    low = starts + (counts - 1) // 2
    high = starts + counts // 2
    return k[starts], (v[low] + v[high]) / 2.0


def find_arc_holes(alpha: NDArray[np.float32], colours: NDArray[np.float32], tape: BoolArray,
                   exclude: BoolArray, ref_centres: FloatArray, ref_shapes: FloatArray,
                   ref_colours: FloatArray, ref_edge_count: float, tape_colour: FloatArray, *, min_votes: float = 0.25,
                   inlier_px: float = 0.7, colour_tol: float = 0.25) -> ArcHoles:
    """Fit reference-shaped ellipses to the tape-bordered arcs of holes (see the module docstring).

    Parameters
    ----------
    alpha : (h, w) coverage, 0 tape … 1 skin
    colours : (h, w, 3) RGB
    tape : (h, w) pixels that may be the tape side of an edge
    exclude : (h, w) pixels of holes already accepted
    ref_centres, ref_shapes, ref_colours : (K, 2), (K, 2, 2), (K, 3) whole holes: centre, ellipse
        matrix, hole (skin) colour
    ref_edge_count : typical number of edge points of a whole hole
    tape_colour : (3,) RGB of the tape
    min_votes : a peak needs this share of ``ref_edge_count`` votes within ±1 px
    inlier_px : inlier distance from the ellipse
    colour_tol : a sample is hole-coloured if within this share of |hole − tape colour| of the hole
        colour
    """
    h, w = alpha.shape
    if len(ref_centres) == 0:
        return _empty()
    pts, nrm, slope, excluded = edge_points(alpha, tape, exclude)
    ref_slope = float(np.median(slope[excluded])) if excluded.any() else 1.0
    pts, nrm, slope = pts[~excluded], nrm[~excluded], slope[~excluded]
    if len(pts) < 8:
        return _empty()
    nearest = np.argmin(np.sum((pts[:, None] - ref_centres[None]) ** 2, axis=2), axis=1)  # (P,)
    m = ref_shapes[nearest]  # (P, 2, 2)
    mn = np.einsum("pij,pj->pi", m, nrm)
    votes = pts - mn / np.sqrt(np.maximum(np.sum(nrm * mn, axis=1), 1e-9))[:, None]
    ix, iy = np.rint(votes[:, 0]).astype(np.int64), np.rint(votes[:, 1]).astype(np.int64)
    ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    acc = np.bincount(iy[ok] * w + ix[ok], minlength=h * w).astype(np.float32).reshape(h, w)
    acc3 = cv2.boxFilter(acc, -1, (3, 3), normalize=False, borderType=cv2.BORDER_CONSTANT)
    peak = (acc3 >= min_votes * ref_edge_count) & (acc3 >= cv2.dilate(acc3, np.ones((5, 5), np.uint8)))
    py, px = np.nonzero(peak)
    if not len(px):
        return _empty()
    strength = acc3[py, px]
    order = np.argsort(-strength, kind="stable")
    cand = np.stack([px, py], axis=1)[order].astype(np.float64)
    keep: list[int] = []  # plateaus give several maxima: keep the strongest within 2 px
    near = cKDTree(cand).query_ball_point(cand, r=2.0)  # greedy, strongest first: O(n log n)
    taken = np.zeros(len(cand), dtype=bool)
    for i in range(len(cand)):
        if not taken[i]:
            keep.append(i)
            taken[near[i]] = True
    centres = cand[keep]  # (Q, 2)
    q = len(centres)
    shape_idx = np.argmin(np.sum((centres[:, None] - ref_centres[None]) ** 2, axis=2), axis=1)
    mq = ref_shapes[shape_idx]  # (Q, 2, 2)
    inv = np.linalg.inv(mq)
    radius = np.sqrt(np.sqrt(np.linalg.det(mq)))  # geometric-mean semi-axis, px
    reach = np.sqrt(np.linalg.eigvalsh(mq)[:, 1]) + 2.0
    d2 = np.sum((pts[:, None] - centres[None]) ** 2, axis=2)  # (P, Q)
    pi, qi = np.nonzero(d2 < (reach**2)[None])
    scale = np.ones(q)
    inlier = np.zeros(len(pi), dtype=bool)
    n_in = residual = np.zeros(q)
    rounds = ((2.0, False), (1.4, False), (1.0, False), (1.0, False), (1.0, True), (1.0, True), (1.0, True))
    fixed_centres, fixed_inlier, fixed_n, fixed_res = centres, inlier, n_in, residual
    for k, (tol_factor, free) in enumerate(rounds):
        if free and k and not rounds[k - 1][1]:
            fixed_centres, fixed_inlier, fixed_n, fixed_res = centres, inlier, n_in, residual
        e, jac, inlier = _residuals(pts[pi], nrm[pi], centres[qi], scale[qi], inv[qi], radius[qi],
                                    tol_factor * inlier_px)
        wgt = inlier.astype(np.float64)
        n_in = np.bincount(qi, weights=wgt, minlength=q).astype(np.float64)
        residual = np.sqrt(np.bincount(qi, weights=wgt * e * e, minlength=q) / np.maximum(n_in, 1))
        n_par = 3 if free else 2
        jtj = np.zeros((q, n_par, n_par))
        jte = np.zeros((q, n_par))
        for a in range(n_par):
            jte[:, a] = np.bincount(qi, weights=wgt * jac[:, a] * e, minlength=q)
            for b in range(a, n_par):
                jtj[:, a, b] = jtj[:, b, a] = np.bincount(qi, weights=wgt * jac[:, a] * jac[:, b], minlength=q)
        good = (n_in >= 6) & (np.linalg.det(jtj) > 1e-9)
        step = np.zeros((q, n_par))
        if good.any():
            step[good] = -np.linalg.solve(jtj[good], jte[good][..., None])[..., 0]
        centres = centres + np.clip(step[:, :2], -2.0, 2.0)
        if free:
            scale = np.clip(scale + np.clip(step[:, 2], -0.2, 0.2), 0.3, 3.0)
    free_scale, free_residual = scale, residual
    centres, inlier, n_in, residual = fixed_centres, fixed_inlier, fixed_n, fixed_res
    # arc coverage in the ellipse's normalised frame (z = Lᵀ d with M⁻¹ = L Lᵀ)
    chol = np.linalg.cholesky(inv)  # (Q, 2, 2) lower
    d = pts[pi] - centres[qi]
    z = np.einsum("kji,kj->ki", chol[qi], d)
    sector = ((np.arctan2(z[:, 1], z[:, 0]) + np.pi) / (2 * np.pi) * SECTORS).astype(np.int64) % SECTORS
    hits = np.unique(qi[inlier] * SECTORS + sector[inlier])
    groups, medians = group_medians(qi[inlier], slope[pi[inlier]])
    sharp = np.zeros(q)
    sharp[groups] = medians / max(ref_slope, 1e-6)
    arc = np.bincount(hits // SECTORS, minlength=q)[:q] / SECTORS
    # interior samples: d = L⁻ᵀ z
    linv_t = np.linalg.inv(np.transpose(chol, (0, 2, 1)))  # (Q, 2, 2)
    sample = centres[:, None] + np.einsum("qij,sj->qsi", linv_t, _UNIT)  # (Q, S, 2)
    sx = np.clip(np.rint(sample[..., 0]).astype(np.int64), 0, w - 1)
    sy = np.clip(np.rint(sample[..., 1]).astype(np.int64), 0, h - 1)
    a_s = alpha[sy, sx]  # (Q, S)
    spread = np.std(a_s, axis=1).astype(np.float64)
    skin = ref_colours[shape_idx]  # (Q, 3)
    c_s = colours[sy, sx].astype(np.float64)  # (Q, S, 3)
    contrast = np.maximum(np.linalg.norm(skin - tape_colour, axis=1), 1.0)[:, None]  # (Q, 1)
    tape_inside = np.mean(np.linalg.norm(c_s - tape_colour, axis=2) < colour_tol * contrast, axis=1)
    skin_inside = np.mean(np.linalg.norm(c_s - skin[:, None], axis=2) < colour_tol * contrast, axis=1)
    # the colour just inside the seen arc against the colour around the centre
    inner = centres[qi[inlier]] + 0.6 * (pts[pi[inlier]] - centres[qi[inlier]])
    ix2 = np.clip(np.rint(inner[:, 0]).astype(np.int64), 0, w - 1)
    iy2 = np.clip(np.rint(inner[:, 1]).astype(np.int64), 0, h - 1)
    near_arc = np.stack([np.bincount(qi[inlier], weights=colours[iy2, ix2, k].astype(np.float64), minlength=q)
                         for k in range(3)], axis=1) / np.maximum(n_in, 1)[:, None]
    cx = np.clip(np.rint(centres[:, 0]).astype(np.int64)[:, None] + [-1, 0, 1], 0, w - 1)  # (Q, 3)
    cy = np.clip(np.rint(centres[:, 1]).astype(np.int64)[:, None] + [-1, 0, 1], 0, h - 1)
    centre_colour = colours[cy[:, :, None], cx[:, None, :]].reshape(q, 9, 3).astype(np.float64).mean(axis=1)
    centre_step = np.linalg.norm(centre_colour - near_arc, axis=1) / contrast[:, 0]
    return ArcHoles(centres, np.pi * np.sqrt(np.linalg.det(mq)), arc, residual, n_in, tape_inside,
                    skin_inside, a_s[:, 0].astype(np.float64), free_scale, free_residual, spread, sharp, centre_step)
