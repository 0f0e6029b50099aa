"""Mutual triangulation and merging: 2D blobs of all cameras → 3D candidate points (docs/edge_selection.md#1-mutual-triangulation-and-merging).

1. Undistort every blob once.
2. For every camera pair ``(a, b)`` and every blob pair, the epipolar distance (pixels in camera
   ``b``, from the essential matrix of the pair) prunes pairs that cannot meet; the survivors are
   triangulated by a batched two-view DLT and kept if they lie in front of both cameras and
   reproject below ``th1_px`` in both views.
3. Merging, repeated until nothing merges: two points closer than ``th2_mm`` (KD-tree) that use no
   two different blobs of one camera are re-triangulated from the union of their views; the pair
   merges if that point reprojects below ``th1_px`` in every view of the union. Each round merges
   mutually-best pairs (lowest reprojection error), so a round is one vectorised step.

Each point keeps its blob per camera (−1 = none) and a normal: the negative normalised mean of the
unit viewing directions of its cameras (towards the cameras, i.e. the tape's outward side).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from spinemocap.errors import InputError
from spinemocap.geometry import Rig
from spinemocap.geometry.distortion import distort, fisheye_distort
from spinemocap.types import CandidatePoints, FrameDetections

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class CandidateParams:
    """Parameters of mutual triangulation and merging.

    Attributes
    ----------
    th1_px : float
        Reprojection threshold in pixels (paper's ``th1``): a two-view point must reproject below
        it in both views, a merged point in all of its views. Default 2.0.
    th2_mm : float
        Merge distance in millimetres (paper's ``th2``); keep it well under half the closest dot
        spacing of the layout. Default 6.0.
    epipolar_px : float
        Blob pairs farther than this from each other's epipolar line (pixels in the second camera)
        are not triangulated. A pair that passes ``th1_px`` in both views has an epipolar distance
        of at most about ``2 · th1_px``, so the default 4.0 prunes nothing ``th1_px`` would keep.
    max_blobs_per_camera : int
        A camera with more blobs than this is left out of the frame (named in the diagnostics):
        bounds time and memory when a detector floods an image. Default 1000.
    max_two_view_points : int
        If more two-view points than this pass ``th1_px``, the frame is given up (an empty result
        with the reason): there is no tape to find in such a cloud at an affordable cost.
        Default 20000.
    max_merge_rounds : int
        Safety bound on merge rounds (each round halves a cluster at least). Default 30.
    resolve_shared_blobs : bool
        After merging, a blob used by several points of at least three views each stays only with
        one of them (most views, then smallest residual); the others drop that view (keeping at
        least two) and are re-triangulated (default True). Two neighbouring dots that a grazing camera
        sees almost on top of each other otherwise share that camera's blob, and the program's
        blob exclusion could keep only one of them.
    prune_dominated : bool
        Then, drop every point each of whose blobs is also used by a better point: one
        with more views or, with as many, a smaller reprojection error (default True; with only
        two cameras seeing blobs, views alone: :func:`dominated`). Wrong cross-camera pairings
        (ghosts) of blobs that a better-supported point explains are the bulk of the candidates on
        a rig whose epipolar lines run along the tape's rows; see docs/edge_selection.md for the
        measured effect.
    prune_unseen : bool
        Drop every point that at least as many cameras should have seen, but did not, as did see
        it (default False: relief hides real holes, wholly or in part, from cameras that face
        them, and the rule dropped real two-view dots; docs/edge_selection.md). A camera *should
        see* a point when the point lies in front of it, projects inside its image (and inside
        its tape mask, where the detections carry masks), and faces it within
        ``visibility_angle_deg``; it *did not* when none of its blobs lies within ``2 · th1_px``
        of the projection.
    visibility_angle_deg : float
        Largest angle between a point's normal and its direction to a camera for that camera to be
        expected to see it (default 60).
    merge : "retriangulate" or "average"
        Position of a merged point: the re-triangulation from the union of the views (default) or
        the paper's mean ``(p1 + p2) / 2`` of the two points (``"average"``; repeated pairwise
        merges, no group fast path). Either way the merged point must reproject below ``th1_px``
        in every view of the union.
    """

    th1_px: float = 2.0
    th2_mm: float = 6.0
    epipolar_px: float = 4.0
    max_blobs_per_camera: int = 1000
    max_two_view_points: int = 20_000
    max_merge_rounds: int = 30
    resolve_shared_blobs: bool = True
    prune_dominated: bool = True
    prune_unseen: bool = False
    visibility_angle_deg: float = 60.0
    merge: Literal["retriangulate", "average"] = "retriangulate"

    def __post_init__(self) -> None:
        if self.merge not in ("retriangulate", "average"):
            raise ValueError(f"CandidateParams.merge must be 'retriangulate' or 'average', got {self.merge!r}")
        for name in ("th1_px", "th2_mm", "epipolar_px"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"CandidateParams.{name} must be a positive number, got {value}")
        for name in ("max_blobs_per_camera", "max_two_view_points", "max_merge_rounds"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"CandidateParams.{name} must be at least 1")


@dataclass(frozen=True, slots=True, eq=False)
class _Frame:
    """The rig as stacked arrays and every blob of the frame (per camera, original indices)."""

    rotation: FloatArray  # (C, 3, 3)
    translation_m: FloatArray  # (C, 3)
    matrix: FloatArray  # (C, 3, 3)
    distortion: FloatArray  # (C, 5)
    fisheye: NDArray[np.bool_]  # (C,)
    projection: FloatArray  # (C, 3, 4) [R | t]
    sizes_px: list[tuple[int, int]]  # per camera (width, height)
    pixels: list[FloatArray]  # per camera (N_c, 2), NaN rows for unusable blobs
    normalised: list[FloatArray]  # per camera (N_c, 2) undistorted normalised coordinates
    usable: list[IntArray]  # per camera, indices of finite blobs
    table: FloatArray  # (2, C, N_max + 1, 2) pixels | normalised, padded; last row NaN (blob −1)

    @property
    def n_cams(self) -> int:
        return len(self.rotation)

    def gather(self, blob_ids: IntArray, which: str) -> FloatArray:
        """Observed pixels or normalised points ``(C, P, 2)`` for ``blob_ids (P, C)``, NaN at −1."""
        table = self.table[0 if which == "pixels" else 1]  # (C, N_max + 1, 2)
        return table[np.arange(self.n_cams)[:, None], blob_ids.T]  # −1 picks the NaN row

    def project(self, positions_m: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Distorted pixels ``(C, P, 2)`` and depths ``(C, P)`` of ``positions_m (P, 3)``."""
        cam = np.matmul(positions_m[None], self.rotation.transpose(0, 2, 1)) + self.translation_m[:, None, :]
        depth = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = cam[..., :2] / depth[..., None]
        if self.fisheye.any():
            xy = np.where(self.fisheye[:, None, None], fisheye_distort(xy, self.distortion.T[:, :, None]),
                          distort(xy, self.distortion.T[:, :, None]))
        else:
            xy = distort(xy, self.distortion.T[:, :, None])  # coefficients (5, C, 1) broadcast over points
        k = self.matrix[:, None]
        u = k[..., 0, 0] * xy[..., 0] + k[..., 0, 1] * xy[..., 1] + k[..., 0, 2]
        v = k[..., 1, 1] * xy[..., 1] + k[..., 1, 2]
        return np.stack([u, v], axis=-1), depth

    def reprojection_px(self, positions_m: FloatArray, blob_ids: IntArray) -> FloatArray:
        """Largest reprojection error over each point's views, (P,); inf behind a camera."""
        if len(positions_m) == 0:
            return np.zeros(0)
        projected, depth = self.project(positions_m)
        err = np.linalg.norm(projected - self.gather(blob_ids, "pixels"), axis=-1)  # (C, P)
        err = np.where(np.isfinite(err) & (depth > 0), err, np.inf)
        return np.where(blob_ids.T >= 0, err, 0.0).max(axis=0)

    def missing_views(self, positions_m: FloatArray, blob_ids: IntArray, normals: FloatArray,
                      masks: tuple[NDArray[np.bool_] | None, ...], min_cos: float,
                      radius_px: float) -> IntArray:
        """Per point, the cameras that should see it but have no blob near its projection, (P,)."""
        projected, depth = self.project(positions_m)  # (C, P, 2), (C, P)
        centres = -np.einsum("cji,cj->ci", self.rotation, self.translation_m)  # (C, 3)
        to_cam = centres[:, None, :] - positions_m[None]  # (C, P, 3)
        facing = np.einsum("cpi,pi->cp", to_cam, normals) > min_cos * np.linalg.norm(to_cam, axis=-1)
        missing = np.zeros(len(positions_m), dtype=np.int64)
        for c in range(self.n_cams):
            px = projected[c]
            expect = facing[c] & (depth[c] > 0) & (blob_ids[:, c] < 0) & np.all(np.isfinite(px), axis=1)
            w, h = self.sizes_px[c]
            expect &= (px[:, 0] >= 0) & (px[:, 0] <= w - 1) & (px[:, 1] >= 0) & (px[:, 1] <= h - 1)
            mask = masks[c] if c < len(masks) else None
            if mask is not None and np.any(expect):
                col = np.clip(np.rint(px[expect, 0]).astype(np.int64), 0, mask.shape[1] - 1)
                row = np.clip(np.rint(px[expect, 1]).astype(np.int64), 0, mask.shape[0] - 1)
                inside = np.zeros_like(expect)
                inside[expect] = mask[row, col]
                expect &= inside
            if not np.any(expect):
                continue
            usable = self.usable[c]
            if len(usable) == 0:
                missing += expect
                continue
            dist, _ = cKDTree(self.pixels[c][usable]).query(px[expect], distance_upper_bound=radius_px)
            lonely = np.zeros_like(expect)
            lonely[expect] = ~np.isfinite(dist)
            missing += lonely
        return missing

    def triangulate(self, blob_ids: IntArray) -> FloatArray:
        """Linear least-squares (inhomogeneous DLT) point from all views of each row of
        ``blob_ids (P, C)``, (P, 3); NaN where the normal equations are singular."""
        xy = self.gather(blob_ids, "normalised")  # (C, P, 2)
        seen = np.isfinite(xy[..., 0])
        xy = np.where(seen[..., None], xy, 0.0)
        p = self.projection[:, None]  # (C, 1, 3, 4)
        rows = xy[..., :, None] * p[..., 2:3, :] - p[..., 0:2, :]  # (C, P, 2, 4)
        rows = rows * (seen[..., None, None] / np.linalg.norm(rows, axis=-1, keepdims=True))
        design = rows.transpose(1, 0, 2, 3).reshape(len(blob_ids), -1, 4)  # (P, 2C, 4)
        normal = np.matmul(design.transpose(0, 2, 1), design)  # (P, 4, 4) = Aᵀ A
        lhs, rhs = normal[:, :3, :3], -normal[:, :3, 3]
        det = np.linalg.det(lhs)
        ok = np.abs(det) > 1e-12 * np.maximum(np.einsum("pii->p", lhs), 1e-300) ** 3
        out = np.full((len(blob_ids), 3), np.nan)
        if ok.any():
            out[ok] = np.linalg.solve(lhs[ok], rhs[ok][..., None])[..., 0]
        return out


def _empty(n_cams: int, diagnostics: dict[str, object]) -> CandidatePoints:
    return CandidatePoints(np.zeros((0, 3)), np.zeros((0, n_cams), dtype=np.int32), np.zeros((0, 3)),
                           np.zeros(0), diagnostics=diagnostics)


def triangulate_candidates(rig: Rig, detections: FrameDetections,
                           params: CandidateParams = CandidateParams()) -> CandidatePoints:
    """Mutual triangulation of all camera and blob pairs, then merging.

    Parameters
    ----------
    rig : Rig
        The calibrated cameras, in the order of ``detections.dots``.
    detections : FrameDetections
        Per camera the blobs of one frame (distorted pixel centres).
    params : CandidateParams

    Returns
    -------
    CandidatePoints
        ``positions_m (P, 3)``, ``blob_ids (P, C)`` (index into each camera's ``Dots2D``, −1 none),
        ``normals (P, 3)``, ``reproj_px (P,)``; ``diagnostics`` holds ``n_blobs``,
        ``n_blobs_per_camera``, ``n_blob_pairs``, ``n_epipolar_pairs``, ``n_candidates`` (two-view
        points that passed ``th1``), ``n_merged_points`` (after merging), ``n_dominated`` and
        ``n_unseen`` (then pruned, see ``CandidateParams``), ``merge_rounds``, ``excluded_cameras``,
        ``reason`` (why the result is empty, else ``""``) and ``time_s``.
    """
    start = time.perf_counter()
    n_cams = len(rig)
    if len(detections.dots) != n_cams:
        raise InputError(f"detections have {len(detections.dots)} cameras, the rig has {n_cams}")
    counts = [len(d) for d in detections.dots]
    diag: dict[str, object] = {
        "n_blobs": int(sum(counts)), "n_blobs_per_camera": counts, "n_blob_pairs": 0,
        "n_epipolar_pairs": 0, "n_candidates": 0, "n_merged_points": 0, "merge_rounds": 0,
        "n_views_dropped": 0, "n_dominated": 0, "n_unseen": 0, "excluded_cameras": [], "reason": "",
    }

    def finish(points: CandidatePoints | None = None, reason: str = "") -> CandidatePoints:
        diag["reason"] = reason
        diag["time_s"] = time.perf_counter() - start
        if points is None:
            return _empty(n_cams, diag)
        return CandidatePoints(points.positions_m, points.blob_ids, points.normals, points.reproj_px,
                               diagnostics=diag)

    excluded = [rig[c].name for c in range(n_cams) if counts[c] > params.max_blobs_per_camera]
    diag["excluded_cameras"] = excluded
    frame = _prepare(rig, detections, params.max_blobs_per_camera)
    active = [c for c in range(n_cams) if len(frame.usable[c])]
    if len(active) < 2:
        why = "fewer than two cameras have usable blobs"
        if excluded:
            why += f" (left out for more than {params.max_blobs_per_camera} blobs: {', '.join(excluded)})"
        return finish(reason=why)

    pairs = _epipolar_pairs(frame, active, params.epipolar_px, diag)
    if len(pairs) == 0:
        return finish(reason="no blob pair is epipolar-consistent")
    if len(pairs) > 4 * params.max_two_view_points:
        return finish(reason=f"{len(pairs)} epipolar pairs: more than 4 × max_two_view_points "
                             f"({params.max_two_view_points}); no tape can be told apart")
    blob_ids = np.full((len(pairs), n_cams), -1, dtype=np.int64)
    k = np.arange(len(pairs))
    blob_ids[k, pairs[:, 0]] = pairs[:, 1]
    blob_ids[k, pairs[:, 2]] = pairs[:, 3]
    positions = frame.triangulate(blob_ids)
    err = frame.reprojection_px(positions, blob_ids)
    keep = np.all(np.isfinite(positions), axis=1) & (err < params.th1_px)
    positions, blob_ids, err = positions[keep], blob_ids[keep], err[keep]
    diag["n_candidates"] = len(positions)
    if len(positions) == 0:
        return finish(reason=f"no two-view point reprojects below th1 = {params.th1_px} px")
    if len(positions) > params.max_two_view_points:
        return finish(reason=f"{len(positions)} two-view points: more than max_two_view_points "
                             f"({params.max_two_view_points}); no tape can be told apart")
    positions, blob_ids, err, rounds = _merge(frame, positions, blob_ids, err, params)
    diag["merge_rounds"] = rounds
    diag["n_merged_points"] = n_merged = len(positions)
    if params.resolve_shared_blobs:
        positions, blob_ids, err, n_dropped = _resolve_shared_blobs(frame, positions, blob_ids, err)
        diag["n_views_dropped"] = n_dropped
    if params.prune_dominated:
        keep = ~dominated(blob_ids, err, by_error=len(active) > 2)
        positions, blob_ids, err = positions[keep], blob_ids[keep], err[keep]
    diag["n_dominated"] = n_merged - len(positions)
    normals = _normals(rig.centres_m, positions, blob_ids)
    if params.prune_unseen and len(positions):
        unseen = frame.missing_views(positions, blob_ids, normals, detections.masks,
                                     np.cos(np.deg2rad(params.visibility_angle_deg)), 2.0 * params.th1_px)
        keep = unseen < np.sum(blob_ids >= 0, axis=1)
        positions, blob_ids, err, normals = positions[keep], blob_ids[keep], err[keep], normals[keep]
        diag["n_unseen"] = int(np.sum(~keep))
    return finish(CandidatePoints(positions, blob_ids.astype(np.int32), normals, err))


def _prepare(rig: Rig, detections: FrameDetections, max_blobs: int) -> _Frame:
    pixels = []
    for dots in detections.dots:
        px = np.asarray(dots.centres_px, dtype=float)
        ok = np.all(np.isfinite(px), axis=1) & (len(px) <= max_blobs)
        pixels.append(np.where(ok[:, None], px, np.nan))
    n_cams = len(pixels)
    n_max = max((len(p) for p in pixels), default=0)
    table = np.full((2, n_cams, n_max + 1, 2), np.nan)
    for c, px in enumerate(pixels):
        table[0, c, : len(px)] = px
    table[1] = rig.undistort_points(table[0])  # every camera's blobs at once
    matrix = np.stack([cam.matrix for cam in rig])  # (C, 3, 3)
    distortion = np.stack([cam.distortion for cam in rig])  # (C, 5)
    fisheye = np.array([cam.fisheye for cam in rig], dtype=bool)  # (C,)
    normalised = [table[1, c, : len(px)] for c, px in enumerate(pixels)]
    usable = [np.flatnonzero(np.all(np.isfinite(xy), axis=1)) for xy in normalised]
    return _Frame(
        rotation=np.stack([c.rotation for c in rig]), translation_m=np.stack([c.translation_m for c in rig]),
        matrix=matrix, distortion=distortion, fisheye=fisheye,
        projection=rig.projections_normalised, sizes_px=[c.size_px for c in rig], pixels=pixels,
        table=table, normalised=normalised, usable=usable,
    )


def _skew(v: FloatArray) -> FloatArray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _epipolar_pairs(frame: _Frame, active: list[int], threshold_px: float,
                    diag: dict[str, object]) -> IntArray:
    """Blob pairs of all camera pairs within ``threshold_px`` of the epipolar line: (K, 4) rows
    ``(cam_a, blob_a, cam_b, blob_b)`` with ``cam_a < cam_b``."""
    found: list[IntArray] = []
    n_tested = 0
    homog = [np.concatenate([frame.normalised[c][frame.usable[c]], np.ones((len(frame.usable[c]), 1))], axis=1)
             for c in range(frame.n_cams)]  # per camera (N_c, 3)
    for ia, a in enumerate(active):
        for b in active[ia + 1:]:
            r_ab = frame.rotation[b] @ frame.rotation[a].T
            t_ab = frame.translation_m[b] - r_ab @ frame.translation_m[a]
            lines = homog[a] @ (_skew(t_ab) @ r_ab).T  # (Na, 3) epipolar lines in camera b
            scale = np.hypot(lines[:, 0], lines[:, 1])
            focal_px = 0.5 * (frame.matrix[b, 0, 0] + frame.matrix[b, 1, 1])
            with np.errstate(divide="ignore", invalid="ignore"):
                dist_px = np.abs(lines @ homog[b].T) * (focal_px / scale[:, None])  # (Na, Nb)
            n_tested += dist_px.size
            i, j = np.nonzero(dist_px < threshold_px)
            if len(i):
                found.append(np.stack([np.full(len(i), a), frame.usable[a][i],
                                       np.full(len(i), b), frame.usable[b][j]], axis=1))
    diag["n_blob_pairs"] = int(n_tested)
    pairs = np.concatenate(found) if found else np.zeros((0, 4), dtype=np.int64)
    diag["n_epipolar_pairs"] = len(pairs)
    return pairs.astype(np.int64)


def _merge(frame: _Frame, positions: FloatArray, blob_ids: IntArray, err: FloatArray,
           params: CandidateParams) -> tuple[FloatArray, IntArray, FloatArray, int]:
    """Merge points closer than ``th2`` whose union re-triangulates below ``th1``, until none do.

    Fast path first: a connected group of compatible close points whose union of blobs has one
    blob per camera and re-triangulates below ``th1`` is what repeated pairwise merging reaches,
    so it becomes one point at once. Then rounds of pairwise merges (a greedy matching of the
    valid pairs, cheapest first).
    """
    radius_m = params.th2_mm / 1000.0
    rounds = 0
    average = params.merge == "average"
    if not average:  # the fast path re-triangulates whole groups
        positions, blob_ids, err = _merge_groups(frame, positions, blob_ids, err, radius_m, params.th1_px)
    # A pair of two points that a round left unchanged was invalid then (the matching is
    # maximal), and still is: each later round only tries pairs with a point new in the last.
    new = np.ones(len(positions), dtype=bool)
    while rounds < params.max_merge_rounds and len(positions) > 1:
        pairs, union, merged, merged_err = _merge_candidates(frame, positions, blob_ids, radius_m,
                                                             params.th1_px, new, average=average)
        if len(pairs) == 0:
            break
        chosen = _greedy_matching(pairs, merged_err, len(positions))
        pairs, union, merged, merged_err = pairs[chosen], union[chosen], merged[chosen], merged_err[chosen]
        untouched = np.ones(len(positions), dtype=bool)
        untouched[pairs.ravel()] = False
        positions = np.concatenate([positions[untouched], merged])
        blob_ids = np.concatenate([blob_ids[untouched], union])
        err = np.concatenate([err[untouched], merged_err])
        new = np.concatenate([np.zeros(int(untouched.sum()), dtype=bool), np.ones(len(merged), dtype=bool)])
        rounds += 1
    return positions, blob_ids, err, rounds + 1


def _compatible_close_pairs(positions: FloatArray, blob_ids: IntArray, radius_m: float) -> IntArray:
    pairs = cKDTree(positions).query_pairs(radius_m, output_type="ndarray")  # (M, 2)
    if len(pairs) == 0:
        return pairs.reshape(0, 2).astype(np.int64)
    bi, bj = blob_ids[pairs[:, 0]], blob_ids[pairs[:, 1]]  # (M, C)
    conflict = np.any((bi >= 0) & (bj >= 0) & (bi != bj), axis=1)
    return pairs[~conflict].astype(np.int64)


def _merge_groups(frame: _Frame, positions: FloatArray, blob_ids: IntArray, err: FloatArray,
                  radius_m: float, th1_px: float) -> tuple[FloatArray, IntArray, FloatArray]:
    pairs = _compatible_close_pairs(positions, blob_ids, radius_m)
    if len(pairs) == 0:
        return positions, blob_ids, err
    n = len(positions)
    graph = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    n_groups, label = connected_components(graph, directed=False)
    size = np.bincount(label, minlength=n_groups)
    # Per group and camera: the smallest and largest blob used (−1 ignored); one blob iff equal.
    big = np.iinfo(np.int64).max
    lo = np.full((n_groups, frame.n_cams), big)
    hi = np.full((n_groups, frame.n_cams), -1)
    np.minimum.at(lo, label, np.where(blob_ids >= 0, blob_ids, big))
    np.maximum.at(hi, label, blob_ids)
    consistent = np.all((hi < 0) | (lo == hi), axis=1) & (size > 1)
    groups = np.flatnonzero(consistent)
    if len(groups) == 0:
        return positions, blob_ids, err
    union = np.where(hi[groups] >= 0, hi[groups], -1)
    merged = frame.triangulate(union)
    merged_err = frame.reprojection_px(merged, union)
    ok = np.all(np.isfinite(merged), axis=1) & (merged_err < th1_px)
    groups, union, merged, merged_err = groups[ok], union[ok], merged[ok], merged_err[ok]
    untouched = ~np.isin(label, groups)
    return (np.concatenate([positions[untouched], merged]), np.concatenate([blob_ids[untouched], union]),
            np.concatenate([err[untouched], merged_err]))


def _merge_candidates(frame: _Frame, positions: FloatArray, blob_ids: IntArray, radius_m: float,
                      th1_px: float, new: NDArray[np.bool_], *,
                      average: bool = False) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:
    """Compatible close pairs, one of whose points is ``new``, whose merged point (the union's
    re-triangulation, or with ``average`` the pair's mean) reprojects below ``th1`` in the union."""
    pairs = _compatible_close_pairs(positions, blob_ids, radius_m)
    pairs = pairs[new[pairs[:, 0]] | new[pairs[:, 1]]]
    if len(pairs) == 0:
        return pairs, np.zeros((0, frame.n_cams), dtype=np.int64), np.zeros((0, 3)), np.zeros(0)
    bi, bj = blob_ids[pairs[:, 0]], blob_ids[pairs[:, 1]]
    union = np.where(bi >= 0, bi, bj)  # (M, C)
    if average:
        merged = 0.5 * (positions[pairs[:, 0]] + positions[pairs[:, 1]])
    else:
        merged = frame.triangulate(union)  # (M, 3)
    merged_err = frame.reprojection_px(merged, union)
    ok = np.all(np.isfinite(merged), axis=1) & (merged_err < th1_px)
    return pairs[ok], union[ok], merged[ok], merged_err[ok]


def _greedy_matching(pairs: IntArray, cost: FloatArray, n_points: int) -> NDArray[np.bool_]:
    """A maximal set of disjoint pairs, cheapest first: mutually best pairs, repeatedly, among the
    pairs whose endpoints are still free (the greedy matching by ascending cost)."""
    chosen = np.zeros(len(pairs), dtype=bool)
    free = np.ones(n_points, dtype=bool)
    open_ = np.ones(len(pairs), dtype=bool)
    while open_.any():
        idx = np.flatnonzero(open_)
        best = _mutual_best(pairs[idx], cost[idx], n_points)
        chosen[idx[best]] = True
        free[pairs[idx[best]].ravel()] = False
        open_ &= free[pairs[:, 0]] & free[pairs[:, 1]]
    return chosen


def _mutual_best(pairs: IntArray, cost: FloatArray, n_points: int) -> NDArray[np.bool_]:
    """Pairs ``(M, 2)`` that are the lowest-``cost`` pair of both their endpoints: a disjoint set,
    never empty when ``pairs`` is not (the globally cheapest pair always qualifies)."""
    m = len(pairs)
    endpoint = pairs.T.ravel()  # (2M,)
    pair_index = np.tile(np.arange(m), 2)
    order = np.lexsort((pair_index, np.tile(cost, 2), endpoint))  # by endpoint, then cost, then index
    first = np.ones(len(order), dtype=bool)
    first[1:] = endpoint[order[1:]] != endpoint[order[:-1]]
    best = np.full(n_points, -1, dtype=np.int64)
    best[endpoint[order[first]]] = pair_index[order[first]]
    rank = np.arange(m)
    return (best[pairs[:, 0]] == rank) & (best[pairs[:, 1]] == rank)


def _resolve_shared_blobs(frame: _Frame, positions: FloatArray, blob_ids: IntArray, err: FloatArray,
                          passes: int = 4) -> tuple[FloatArray, IntArray, FloatArray, int]:
    """Give each blob shared by ≥ 3-view points to one of them (see CandidateParams): the one
    with most views, then the smallest residual in that camera.

    Each pass drops at most one view per point (the worst-fitting contested one) and
    re-triangulates, so a view that pulled a point off does not make it lose good views too.
    """
    n_cams = blob_ids.shape[1]
    blob_ids, positions, err = blob_ids.copy(), positions.copy(), err.copy()
    dropped = 0
    for _ in range(passes):
        views = np.sum(blob_ids >= 0, axis=1)
        strong = np.flatnonzero(views >= 3)  # only points of ≥ 3 views take part
        if len(strong) < 2:
            break
        ids = blob_ids[strong]
        projected, _ = frame.project(positions[strong])
        residual = np.linalg.norm(projected - frame.gather(ids, "pixels"), axis=-1).T  # (S, C)
        contested = np.zeros_like(ids, dtype=bool)
        for c in range(n_cams):
            users = np.flatnonzero(ids[:, c] >= 0)
            if len(users) < 2:
                continue
            blob = ids[users, c]
            # The blob's owner: the user with most views, then the smallest residual.
            order = np.lexsort((residual[users, c], -views[strong[users]], blob))
            first = np.ones(len(order), dtype=bool)
            first[1:] = blob[order[1:]] != blob[order[:-1]]
            owner = np.zeros(len(users), dtype=bool)
            owner[order[first]] = True
            contested[users, c] = ~owner
        rows = np.flatnonzero(contested.any(axis=1))
        if len(rows) == 0:
            break
        worst = np.argmax(np.where(contested[rows], residual[rows], -np.inf), axis=1)
        changed = strong[rows]
        blob_ids[changed, worst] = -1
        positions[changed] = frame.triangulate(blob_ids[changed])
        err[changed] = frame.reprojection_px(positions[changed], blob_ids[changed])
        dropped += len(changed)
    return positions, blob_ids, err, dropped


def dominated(blob_ids: IntArray, reproj_px: FloatArray, *, by_error: bool = True) -> NDArray[np.bool_]:
    """Points each of whose blobs is also used by a *better* point, (P,).

    A point is better than another when it has more views or, with as many views and ``by_error``,
    a smaller reprojection error: for every blob, only the best points using it survive as a
    reason to keep the blob's other users. ``blob_ids (P, C)``: blob per camera (−1 none);
    ``reproj_px (P,)``.

    Without ``by_error`` only views count. That is right when only two cameras see the tape:
    every point then has two views and one residual degree of freedom (its distance from the
    epipolar line), and where the epipolar lines run along the tape's rows (two cameras looking
    at the back from beside each other) a pairing of two neighbouring dots of a row fits as well
    as the right one, to within the blobs' centre noise — ranking by the error would drop real
    dots for such ghosts at random, while blob exclusion in the program tells them apart.
    """
    n_points, n_cams = blob_ids.shape
    views = np.sum(blob_ids >= 0, axis=1)
    out = np.ones(n_points, dtype=bool)
    for c in range(n_cams):
        seen = np.flatnonzero(blob_ids[:, c] >= 0)
        if len(seen) == 0:
            continue
        blob = blob_ids[seen, c]
        n_blobs = int(blob.max()) + 1
        most = np.zeros(n_blobs, dtype=np.int64)
        np.maximum.at(most, blob, views[seen])  # most views among the users of each blob
        error = np.where(views[seen] == most[blob], reproj_px[seen] if by_error else 0.0, np.inf)
        least = np.full(n_blobs, np.inf)
        np.minimum.at(least, blob, error)  # smallest error among those users
        better = (most[blob] > views[seen]) | (by_error & (reproj_px[seen] > least[blob]))
        out[seen] &= better
    return out & (views > 0)


def _normals(centres_m: FloatArray, positions: FloatArray, blob_ids: IntArray) -> FloatArray:
    """Negative normalised mean unit viewing direction of each point's cameras, (P, 3)."""
    view = positions[None, :, :] - centres_m[:, None, :]  # (C, P, 3) camera → point
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    seen = (blob_ids.T >= 0)[..., None]  # (C, P, 1)
    mean = np.sum(np.where(seen, view, 0.0), axis=0)  # (P, 3)
    norm = np.linalg.norm(mean, axis=1, keepdims=True)
    return -np.divide(mean, norm, out=np.zeros_like(mean), where=norm > 0)
