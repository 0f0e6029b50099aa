"""The tape's centre curve and its frame field, from 3D points (docs/model_fitting.md#template-initialisation).

A polynomial curve (cubic when the points span enough of the tape) is fitted to the points as a
graph over their principal axis, oriented so that its arc length ``s`` grows along the up axis
(row 1 caudal). Beyond the points it continues straight, along a line fitted to the points near
each end, so a template laid along it is never stretched over the visible part. At every sample the curve carries a frame:

* ``T`` the unit tangent (cranial),
* ``B`` the across direction, the layout's ``+x`` (the subject's right); estimated from the
  points' offsets from the curve (the rows' left–right spread) and, where that is weak, from
  ``T × n_view`` with ``n_view`` the smoothed normals of the points (towards the cameras),
* ``n = B × T`` the outward normal (towards the cameras); the subject's left is ``−B = n × T``.

Tape coordinates of a point: ``s`` (arc length, mm), ``u`` (across, along ``B``), ``v`` (along ``n``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap._arrays import set_frozen

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class TapeCurve:
    """A sampled centre curve with its frame field (mm).

    s_mm : (G,) increasing arc length; points_mm, tangent, cross, normal : (G, 3)
    data_s_mm : (2,) arc-length range covered by the points the curve was fitted to
    """

    s_mm: FloatArray
    points_mm: FloatArray
    tangent: FloatArray
    cross: FloatArray
    normal: FloatArray
    data_s_mm: FloatArray

    def __post_init__(self) -> None:
        set_frozen(self, "s_mm", self.s_mm)
        g = len(self.s_mm)
        for name in ("points_mm", "tangent", "cross", "normal"):
            set_frozen(self, name, getattr(self, name), shape=(g, 3))
        set_frozen(self, "data_s_mm", self.data_s_mm, shape=(2,))

    def _lookup(self, s_mm: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Point, T, B, n at ``s (...)``: linear interpolation on the (uniform) samples, the point
        continued straight along the end tangents beyond them."""
        s = np.asarray(s_mm, dtype=float)
        s0, step = self.s_mm[0], self.s_mm[1] - self.s_mm[0]
        g = len(self.s_mm)
        f = np.clip((s - s0) / step, 0.0, g - 1.000001)
        i = f.astype(np.int64)
        w = (f - i)[..., None]
        table = self._table
        row = table[i] * (1 - w) + table[i + 1] * w  # (..., 12)
        t = _unit(row[..., 3:6])
        b = row[..., 6:9]
        b = _unit(b - np.sum(b * t, axis=-1, keepdims=True) * t)
        n = cross3(b, t)
        beyond = (s - s0 - (f * step))[..., None]  # nonzero only outside the samples
        point = row[..., 0:3] + beyond * t
        return point, t, b, n

    @property
    def _table(self) -> FloatArray:
        return np.concatenate([self.points_mm, self.tangent, self.cross, self.normal], axis=1)

    def point(self, s_mm: FloatArray) -> FloatArray:
        return self._lookup(s_mm)[0]

    def frame(self, s_mm: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Unit ``(T, B, n)`` at arc lengths ``s (...)``, each ``(..., 3)``."""
        _, t, b, n = self._lookup(s_mm)
        return t, b, n

    def place(self, s_mm: FloatArray, u_mm: FloatArray, v_mm: FloatArray | float = 0.0) -> FloatArray:
        """Points at tape coordinates ``(s, u, v)`` (broadcast) → ``(..., 3)``."""
        point, _, b, n = self._lookup(s_mm)
        return point + np.asarray(u_mm)[..., None] * b + np.asarray(v_mm)[..., None] * n

    def coordinates(self, points_mm: FloatArray) -> FloatArray:
        """Tape coordinates ``(s, u, v)`` of points ``(N, 3)`` → ``(N, 3)``."""
        pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
        d2 = np.sum((pts[:, None, :] - self.points_mm[None]) ** 2, axis=-1)  # (N, G)
        g = np.argmin(d2, axis=1)
        s = self.s_mm[g] + np.sum((pts - self.points_mm[g]) * self.tangent[g], axis=1)
        for _ in range(2):  # refine on the interpolated curve
            point, t, _, _ = self._lookup(s)
            s = s + np.sum((pts - point) * t, axis=1)
        point, _, b, n = self._lookup(s)
        r = pts - point
        return np.stack([s, np.sum(r * b, axis=1), np.sum(r * n, axis=1)], axis=1)


def _unit(v: FloatArray) -> FloatArray:
    return v / np.maximum(np.sqrt(np.sum(v * v, axis=-1, keepdims=True)), 1e-12)


def cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    """Cross product over the last axis (``np.cross`` without its overhead), broadcasting."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def principal_axis(points_mm: FloatArray, up: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centroid, principal axis (oriented along ``up``) and singular values of a point set."""
    c = points_mm.mean(axis=0)
    _, sv, vt = np.linalg.svd(points_mm - c, full_matrices=False)
    axis = vt[0]
    if axis @ up < 0:
        axis = -axis
    return c, axis, sv


def fit_curve(points_mm: FloatArray, normals: FloatArray, up: FloatArray, *, axis: FloatArray | None = None,
              weights: FloatArray | None = None, centre_points_mm: FloatArray | None = None,
              extend_mm: float = 100.0, step_mm: float = 3.0, smooth_mm: float = 25.0,
              end_window_mm: float = 50.0) -> TapeCurve:
    """Fit the centre curve and frame field to points ``(N, 3)`` with normals ``(N, 3)``.

    Parameters
    ----------
    points_mm : (N, 3) points on the tape (dots); their offsets from the curve give ``B``
    normals : (N, 3) unit normals towards the cameras
    up : (3,) world up; the curve's arc length grows along it
    axis : (3,) principal direction to use instead of the points' own
    weights : (N,) robust weights (0 drops a point)
    centre_points_mm : (N, 3) points to fit the centre line through instead of ``points_mm`` (e.g.
        dots moved onto the centre line by their known across offsets); ``B`` still uses ``points_mm``
    extend_mm : sampled length beyond the data at each end (straight on)
    end_window_mm : the straight continuation follows a line fitted to the points this close to
        each end
    """
    pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    w = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=float)
    centre_pts = pts if centre_points_mm is None else np.asarray(centre_points_mm, dtype=float).reshape(-1, 3)
    keep = w > 0
    if keep.sum() < 2:
        raise ValueError("fit_curve needs at least two points")
    c, a, _ = principal_axis(centre_pts[keep], up)
    if axis is not None:
        a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
        if a @ up < 0:
            a = -a
    # an orthonormal basis (a, e1, e2)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _unit(cross3(a, helper))
    e2 = cross3(a, e1)
    rel = centre_pts - c
    t = rel @ a
    tk, wk = t[keep], w[keep]
    span = float(np.ptp(tk))
    n_unique = len(np.unique(np.round(tk / 5.0)))
    degree = 3 if (span > 70.0 and n_unique >= 6) else 2 if (span > 40.0 and n_unique >= 4) else 1
    scale = max(span / 2.0, 1.0)
    t0 = float(0.5 * (tk.min() + tk.max()))
    vander = np.vander((tk - t0) / scale, degree + 1)  # (K, deg+1)
    sw = np.sqrt(wk)[:, None]
    # a weak ridge on the non-linear coefficients keeps short or sparse spans from wiggling
    ridge = np.diag([1e-3] * (degree - 1) + [0.0, 0.0]) * max(wk.sum(), 1.0)
    lhs = (vander * sw).T @ (vander * sw) + ridge
    rhs = (vander * sw).T @ (np.stack([rel[keep] @ e1, rel[keep] @ e2], axis=1) * sw)
    coef = np.linalg.solve(lhs, rhs)  # (deg+1, 2)
    lo, hi = float(tk.min()), float(tk.max())
    grid_t = np.arange(lo - extend_mm, hi + extend_mm + step_mm, step_mm)
    inside = np.clip(grid_t, lo, hi)
    vin = np.vander((inside - t0) / scale, degree + 1)
    off = vin @ coef  # (G, 2)
    dvan = np.zeros_like(vin)
    for k in range(degree):  # derivative of the Vandermonde columns
        dvan[:, k] = (degree - k) * ((inside - t0) / scale) ** (degree - k - 1) / scale
    doff = dvan @ coef
    # beyond the data: straight on, along the slope of a weighted line through the points within
    # ``end_window_mm`` of each end (a cubic's end derivative swings with sparse end rows)
    offs_k = np.stack([rel[keep] @ e1, rel[keep] @ e2], axis=1)
    for end, side in ((lo, grid_t < lo), (hi, grid_t > hi)):
        near = np.abs(tk - end) <= end_window_mm
        if side.any() and len(np.unique(np.round(tk[near] / 5.0))) >= 2:
            wn = wk[near]
            tc = tk[near] - np.average(tk[near], weights=wn)
            slope = (wn * tc) @ (offs_k[near] - np.average(offs_k[near], axis=0, weights=wn)) / max(float(wn @ tc**2), 1e-9)
            doff[side] = slope
    off = off + (grid_t - inside)[:, None] * doff  # straight beyond the data
    pts_grid = c + grid_t[:, None] * a + off[:, :1] * e1 + off[:, 1:] * e2
    tangent = _unit(a + doff[:, :1] * e1 + doff[:, 1:] * e2)
    seg = np.linalg.norm(np.diff(pts_grid, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    # arc length of each point, and the frame field from the points' offsets and normals
    s_pts = np.interp(t, grid_t, s)
    data_s = np.array([np.interp(lo, grid_t, s), np.interp(hi, grid_t, s)])
    # the frame on every 4th sample (the kernel is much wider than that), interpolated after
    coarse = np.unique(np.concatenate([np.arange(0, len(s), 4), [len(s) - 1]]))
    sc, tc = s[coarse], tangent[coarse]
    kern = np.exp(-0.5 * ((sc[:, None] - s_pts[None, keep]) / smooth_mm) ** 2) * wk[None] + 1e-9  # (G', K)
    n_view = _unit(kern @ normals[keep])
    n_view = _unit(n_view - np.sum(n_view * tc, axis=1, keepdims=True) * tc)
    b_view = _unit(cross3(tc, n_view))
    r = pts[keep] - np.stack([np.interp(s_pts[keep], s, pts_grid[:, k]) for k in range(3)], axis=1)  # (K, 3)
    scatter = (kern @ (r[:, :, None] * r[:, None, :]).reshape(-1, 9)).reshape(-1, 3, 3)
    prior = (4.0**2) * 0.25 * kern.sum(axis=1)[:, None, None] * b_view[:, :, None] * b_view[:, None, :]
    m = scatter + prior
    proj = np.eye(3)[None] - tc[:, :, None] * tc[:, None, :]
    m = proj @ m @ proj
    _, vecs = np.linalg.eigh(m)
    cross_c = vecs[:, :, -1]
    cross_c = np.where((np.sum(cross_c * b_view, axis=1) < 0)[:, None], -cross_c, cross_c)
    cross = np.stack([np.interp(s, sc, cross_c[:, k]) for k in range(3)], axis=1)
    cross = _unit(cross - np.sum(cross * tangent, axis=1, keepdims=True) * tangent)
    normal = cross3(cross, tangent)
    # resample on a uniform arc-length grid (fast lookups)
    su = np.arange(s[0], s[-1] + 1e-9, step_mm)
    packed = np.concatenate([pts_grid, tangent, cross, normal], axis=1)
    table = np.stack([np.interp(su, s, packed[:, k]) for k in range(12)], axis=1)
    return TapeCurve(su, table[:, 0:3], table[:, 3:6], table[:, 6:9], table[:, 9:12], data_s)
