"""Bundle adjustment of camera rigs: robust Levenberg–Marquardt over a sparse Jacobian.

Cameras are parameter rows ``(rx, ry, rz, tx, ty, tz, fx, fy, cx, cy, d0, d1, d2, d3, d4)``
(Rodrigues world→camera rotation, translation in metres, intrinsics, the camera's 5 distortion
coefficients — radial–tangential, or fisheye ``(k1..k4, 0)``); a boolean mask chooses which of
the 15 are free (the same for every camera). Observations are pixels of points, each point either
a board corner at an estimated board pose (:func:`adjust_board`) or a free 3D point
(:func:`adjust_points`). Finite differences follow the sparsity pattern (one camera row and one
pose or point per residual): columns that share no residual are perturbed together, so a
(central-difference) Jacobian costs two residual evaluations per free parameter of one camera plus
one pose or point. The damped normal equations are solved densely for few parameters, by sparse LU
for many (3D points).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.distortion import distort_xy, fisheye_distort_xy

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
N_CAM = 15
EXTRINSICS = np.r_[np.ones(6, bool), np.zeros(9, bool)]
FOCAL_AND_CENTRE = np.r_[np.zeros(6, bool), np.ones(4, bool), np.zeros(5, bool)]


def camera_rows(rig: Rig) -> FloatArray:
    """The parameter rows ``(C, 15)`` of a rig."""
    return np.stack([np.r_[c.rotation_rodrigues, c.translation_m, c.matrix[0, 0], c.matrix[1, 1], c.matrix[0, 2],
                           c.matrix[1, 2], c.distortion] for c in rig])


def rig_from_rows(rows: FloatArray, like: Rig) -> Rig:
    """A rig like ``like`` (names, sizes, skew, lens model) with the parameters of ``rows (C, 15)``."""
    cams = []
    for row, cam in zip(rows, like, strict=True):
        matrix = np.array([[row[6], cam.matrix[0, 1], row[8]], [0.0, row[7], row[9]], [0.0, 0.0, 1.0]])
        cams.append(Camera(name=cam.name, size_px=cam.size_px, matrix=matrix, distortion=row[10:15],
                           rotation_rodrigues=row[0:3], translation_m=row[3:6], fisheye=cam.fisheye))
    return Rig(tuple(cams))


def project_rows(rows: FloatArray, fisheye: BoolArray, cam_index: IntArray, points_m: FloatArray) -> FloatArray:
    """Pixels ``(N, 2)`` of world points ``(N, 3)`` in cameras ``rows[cam_index]`` (NaN-free; depth clamped)."""
    r = rows[cam_index]  # (N, 15)
    rot = Rotation.from_rotvec(r[:, 0:3]).as_matrix()  # (N, 3, 3)
    cam = np.einsum("nij,nj->ni", rot, points_m) + r[:, 3:6]
    z = np.maximum(cam[:, 2], 1e-6)
    x, y = cam[:, 0] / z, cam[:, 1] / z
    d = r[:, 10:15].T
    xd, yd, _, _ = distort_xy(x, y, *d)
    fish = fisheye[cam_index]
    if fish.any():
        fxd, fyd, _, _ = fisheye_distort_xy(x, y, d[0], d[1], d[2], d[3])
        xd, yd = np.where(fish, fxd, xd), np.where(fish, fyd, yd)
    return np.stack([r[:, 6] * xd + r[:, 8], r[:, 7] * yd + r[:, 9]], axis=-1)


@dataclass(frozen=True, slots=True, eq=False)
class BundleResult:
    """rows : (C, 15) adjusted cameras; extra : (M, k) adjusted poses or points; residual_px : (N,)
    final reprojection error per observation; initial_px : (N,) before; n_iterations : function evaluations."""

    rows: FloatArray
    extra: FloatArray
    residual_px: FloatArray
    initial_px: FloatArray
    n_evaluations: int
    success: bool
    message: str


DENSE_MAX_PARAMS = 3000


def grouped_jacobian(fun, x: FloatArray, sparsity: sp.csc_matrix, colour: IntArray, *,
                     rel_step: float = 1e-6) -> sp.csr_matrix:
    """Central-difference Jacobian of ``fun`` at ``x`` with the given sparsity; ``colour[j]`` groups columns
    that share no row (one pair of evaluations per colour)."""
    h = rel_step * np.maximum(np.abs(x), 1e-2)
    sparsity = sp.csc_matrix(sparsity)
    rows_all, cols_all, vals_all = [], [], []
    for k in np.unique(colour):
        cols = np.flatnonzero(colour == k)
        step = np.zeros_like(x)
        step[cols] = h[cols]
        diff = (fun(x + step) - fun(x - step))
        sub = sparsity[:, cols]
        counts = np.diff(sub.indptr)
        rows = sub.indices
        col_of = np.repeat(cols, counts)
        rows_all.append(rows)
        cols_all.append(col_of)
        vals_all.append(diff[rows] / (2 * h[col_of]))
    return sp.csr_matrix((np.concatenate(vals_all), (np.concatenate(rows_all), np.concatenate(cols_all))),
                         shape=sparsity.shape)


@dataclass(frozen=True, slots=True)
class _Solution:
    x: FloatArray
    nfev: int
    success: bool
    message: str


def _solve(residual, x0: FloatArray, sparsity: sp.csr_matrix, colour: IntArray, *, loss: str, f_scale: float,
           max_evaluations: int, tol: float, extra_jacobian=None, n_obs: int | None = None) -> _Solution:
    """Levenberg–Marquardt on the normal equations, robust by iteratively reweighted least squares.

    ``loss``: ``"huber"`` (weights ``min(1, f_scale / ‖r_i‖)`` per 2D observation) or ``"linear"``.
    The normal matrix is sparse (one camera and one pose or point per observation); it is solved
    densely when small, else by sparse LU.
    """
    def jac(x: FloatArray) -> sp.csr_matrix:
        j = grouped_jacobian(residual, x, sparsity, colour)
        return j + extra_jacobian(x) if extra_jacobian is not None else j

    n_rows = len(residual(x0))
    n_pairs = (n_rows // 2) if n_obs is None else n_obs

    def weights(r: FloatArray) -> FloatArray:
        w = np.ones(n_rows)
        if loss == "huber":
            norm = np.linalg.norm(r[: 2 * n_pairs].reshape(-1, 2), axis=1)
            w[: 2 * n_pairs] = np.repeat(np.minimum(1.0, f_scale / np.maximum(norm, 1e-12)), 2)
        return w

    def cost(r: FloatArray) -> float:
        if loss != "huber":
            return float(r @ r)
        norm = np.linalg.norm(r[: 2 * n_pairs].reshape(-1, 2), axis=1)
        robust = np.where(norm <= f_scale, norm ** 2, 2 * f_scale * norm - f_scale ** 2)
        return float(robust.sum() + r[2 * n_pairs:] @ r[2 * n_pairs:])

    x = np.asarray(x0, dtype=float).copy()
    r = residual(x)
    c = cost(r)
    lam = 1e-3
    nfev = 1
    message = "the maximum number of iterations was reached"
    success = False
    for _ in range(max_evaluations):
        j = jac(x)
        w = weights(r)
        jw = sp.diags(w) @ j
        a = (j.T @ jw).tocsc()
        g = jw.T @ r
        diag = np.maximum(a.diagonal(), 1e-12)
        improved = False
        for _ in range(12):
            system = a + sp.diags(lam * diag)
            step = (np.linalg.solve(system.toarray(), -g) if len(x) <= DENSE_MAX_PARAMS
                    else spla.spsolve(system.tocsc(), -g))
            x_new = x + step
            r_new = residual(x_new)
            nfev += 1
            c_new = cost(r_new)
            if np.isfinite(c_new) and c_new <= c:
                improved = True
                break
            lam *= 4.0
        if not improved:
            message, success = "no step lowers the cost", True
            break
        change = (c - c_new) / max(c, 1e-300)
        x, r, c = x_new, r_new, c_new
        lam = max(lam / 3.0, 1e-12)
        if change < tol or np.max(np.abs(step)) < tol * (1 + np.max(np.abs(x))):
            message, success = "converged", True
            break
    return _Solution(x=x, nfev=nfev, success=success, message=message)


def _sparsity(n_obs: int, cam_index: IntArray, extra_index: IntArray, n_free_cam: int, n_cams: int,
              extra_width: int, n_extra: int, n_gauge_rows: int = 0, gauge_cols: IntArray | None = None) -> sp.csr_matrix:
    rows = np.arange(2 * n_obs)
    obs = rows // 2
    cam_cols = cam_index[obs][:, None] * n_free_cam + np.arange(n_free_cam)  # (2N, n_free_cam)
    ext_cols = n_cams * n_free_cam + extra_index[obs][:, None] * extra_width + np.arange(extra_width)
    r = np.concatenate([np.repeat(rows, n_free_cam), np.repeat(rows, extra_width)])
    c = np.concatenate([cam_cols.ravel(), ext_cols.ravel()])
    if n_gauge_rows:
        gr = 2 * n_obs + np.repeat(np.arange(n_gauge_rows), len(gauge_cols))
        r = np.concatenate([r, gr])
        c = np.concatenate([c, np.tile(gauge_cols, n_gauge_rows)])
    shape = (2 * n_obs + n_gauge_rows, n_cams * n_free_cam + n_extra * extra_width)
    return sp.csr_matrix((np.ones(len(r)), (r, c)), shape=shape)


def _pose_points(poses: FloatArray, view_index: IntArray, board_points: FloatArray) -> FloatArray:
    """Board points ``(N, 3)`` moved by the poses (board → reference) ``poses[view_index]`` ``(rvec, t)``."""
    p = poses[view_index]
    return Rotation.from_rotvec(p[:, :3]).apply(board_points) + p[:, 3:6]


def adjust_board(rows: FloatArray, fisheye: BoolArray, free: BoolArray, poses: FloatArray, cam_index: IntArray,
                 view_index: IntArray, board_points: FloatArray, pixels: FloatArray, *, fixed_camera: int = 0,
                 loss: str = "huber", f_scale_px: float = 1.0, max_evaluations: int = 100) -> BundleResult:
    """Adjust cameras and board poses to board-corner observations.

    Parameters
    ----------
    rows : (C, 15) initial cameras; fisheye : (C,); free : (15,) which camera parameters move
    poses : (V, 6) board → world poses per view ``(rvec, t)``
    cam_index, view_index : (N,) camera and view of each observation
    board_points : (N, 3) the observed corner in board coordinates; pixels : (N, 2) where it was seen
    fixed_camera : this camera's extrinsics stay put (the gauge; scale comes from the board)
    """
    rows = np.asarray(rows, dtype=float).copy()
    n_cams, n_views = len(rows), len(poses)
    free_idx = np.flatnonzero(free)
    nf = len(free_idx)
    mask = np.ones((n_cams, nf), bool)
    mask[fixed_camera, free_idx < 6] = False  # the fixed camera's extrinsics are not parameters

    def unpack(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        cams = rows.copy()
        block = cams[:, free_idx]
        block[mask] = x[: mask.sum()]
        cams[:, free_idx] = block
        return cams, x[mask.sum():].reshape(n_views, 6)

    def residual(x: FloatArray) -> FloatArray:
        cams, pose = unpack(x)
        world = _pose_points(pose, view_index, board_points)
        return (project_rows(cams, fisheye, cam_index, world) - pixels).ravel()

    x0 = np.concatenate([rows[:, free_idx][mask], np.asarray(poses, dtype=float).ravel()])
    full = _sparsity(len(pixels), cam_index, view_index, nf, n_cams, 6, n_views)
    keep = np.concatenate([mask.ravel(), np.ones(n_views * 6, bool)])
    sparsity = full[:, keep]
    colour = np.concatenate([np.tile(np.arange(nf), n_cams), nf + np.tile(np.arange(6), n_views)])[keep]
    initial = np.linalg.norm(residual(x0).reshape(-1, 2), axis=1)
    result = _solve(residual, x0, sparsity, colour, loss=loss, f_scale=f_scale_px, max_evaluations=max_evaluations,
                    tol=1e-12)
    cams, pose = unpack(result.x)
    final = np.linalg.norm(residual(result.x).reshape(-1, 2), axis=1)
    return BundleResult(rows=cams, extra=pose, residual_px=final, initial_px=initial, n_evaluations=int(result.nfev),
                        success=bool(result.success), message=str(result.message))


def rig_gauge_rows(cams: FloatArray, reference: FloatArray) -> tuple[FloatArray, FloatArray, float]:
    """The gauge of camera rows ``cams (C, 15)`` against ``reference (C, 15)``: mean centre (3,), mean
    rotation change (3,) (mean rotation vector of ``R_refᵀ R``) and RMS spread of the centres."""
    rot = Rotation.from_rotvec(cams[:, :3])
    centres = -np.einsum("nji,nj->ni", rot.as_matrix(), cams[:, 3:6])
    change = (Rotation.from_rotvec(reference[:, :3]).inv() * rot).as_rotvec()  # R_ref^T R: a whole-rig turn is the same for all
    mean = centres.mean(axis=0)
    spread = float(np.sqrt(np.mean(np.sum((centres - mean) ** 2, axis=1))))
    return mean, change.mean(axis=0), spread


def adjust_points(rows: FloatArray, fisheye: BoolArray, free: BoolArray, points_m: FloatArray, cam_index: IntArray,
                  point_index: IntArray, pixels: FloatArray, *, loss: str = "huber", f_scale_px: float = 1.0,
                  max_evaluations: int = 100, gauge_weight: float = 1e4, prior_sigma: FloatArray | None = None,
                  prior_px: float = 0.1) -> BundleResult:
    """Adjust cameras and free 3D points to their observations, the gauge held by the initial rig.

    All cameras move; seven stiff residuals keep the rig's mean camera centre, mean rotation and RMS
    spread of the centres where the initial rig had them (``gauge_weight`` px per metre or radian).
    With ``prior_sigma (15,)`` (the initial calibration's uncertainty per parameter), each free camera
    parameter also has a prior residual ``prior_px · (p − p₀) / σ``: directions the observations
    hardly constrain (e.g. a camera's distance against its focal length) stay where they were.

    Parameters
    ----------
    rows : (C, 15); fisheye : (C,); free : (15,) which camera parameters move
    points_m : (P, 3) initial points; cam_index, point_index : (N,); pixels : (N, 2)
    """
    rows = np.asarray(rows, dtype=float).copy()
    reference = rows.copy()
    ref_mean, _, ref_spread = rig_gauge_rows(reference, reference)
    n_cams, n_points = len(rows), len(points_m)
    free_idx = np.flatnonzero(free)
    nf = len(free_idx)

    def unpack(x: FloatArray) -> tuple[FloatArray, FloatArray]:
        cams = rows.copy()
        cams[:, free_idx] = x[: n_cams * nf].reshape(n_cams, nf)
        return cams, x[n_cams * nf:].reshape(n_points, 3)

    def residual(x: FloatArray) -> FloatArray:
        cams, pts = unpack(x)
        reproj = (project_rows(cams, fisheye, cam_index, pts[point_index]) - pixels).ravel()
        mean, change, spread = rig_gauge_rows(cams, reference)
        gauge = gauge_weight * np.r_[mean - ref_mean, change, spread - ref_spread]
        prior = prior_weight * (x[:n_prior] - x0[:n_prior])
        return np.concatenate([reproj, gauge, prior])

    x0 = np.concatenate([rows[:, free_idx].ravel(), np.asarray(points_m, dtype=float).ravel()])
    n_obs = len(pixels)
    n_prior = n_cams * nf if prior_sigma is not None else 0
    prior_weight = (np.tile(prior_px / np.asarray(prior_sigma, dtype=float)[free_idx], n_cams) if n_prior
                    else np.zeros(0))
    ext_cols = np.flatnonzero(np.tile(free_idx < 6, n_cams))
    sparsity = _sparsity(n_obs, cam_index, point_index, nf, n_cams, 3, n_points)
    sparsity = sp.vstack([sparsity, sp.csr_matrix((7 + n_prior, sparsity.shape[1]))]).tocsr()
    colour = np.concatenate([np.tile(np.arange(nf), n_cams), nf + np.tile(np.arange(3), n_points)])

    def gauge_jacobian(x: FloatArray) -> sp.csr_matrix:
        """The seven gauge rows: one central difference per extrinsic column (the gauge is cheap)."""
        h = 1e-7
        rows_, cols_, vals_ = [], [], []
        for col in ext_cols:
            step = np.zeros_like(x)
            step[col] = h
            cp, _ = unpack(x + step)
            cm, _ = unpack(x - step)
            gp, gm = np.r_[rig_gauge_rows(cp, reference)], np.r_[rig_gauge_rows(cm, reference)]
            rows_.append(2 * n_obs + np.arange(7))
            cols_.append(np.full(7, col))
            vals_.append(gauge_weight * (gp - gm) / (2 * h))
        rows_.append(2 * n_obs + 7 + np.arange(n_prior))
        cols_.append(np.arange(n_prior))
        vals_.append(prior_weight)
        return sp.csr_matrix((np.concatenate(vals_), (np.concatenate(rows_), np.concatenate(cols_))),
                             shape=(2 * n_obs + 7 + n_prior, len(x)))

    initial = np.linalg.norm(residual(x0)[: 2 * n_obs].reshape(-1, 2), axis=1)
    result = _solve(residual, x0, sparsity, colour, loss=loss, f_scale=f_scale_px, max_evaluations=max_evaluations,
                    tol=1e-10, extra_jacobian=gauge_jacobian, n_obs=n_obs)
    cams, pts = unpack(result.x)
    final = np.linalg.norm(residual(result.x)[: 2 * len(pixels)].reshape(-1, 2), axis=1)
    return BundleResult(rows=cams, extra=pts, residual_px=final, initial_px=initial, n_evaluations=int(result.nfev),
                        success=bool(result.success), message=str(result.message))
