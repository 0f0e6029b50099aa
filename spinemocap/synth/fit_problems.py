"""Simulated fitting problems with ground truth, without the rendering and detection stages.

For unit tests and the fitting benchmark: :func:`spinemocap.synth.observe.tape_on_back` places the tape,
:func:`spinemocap.synth.observe.observe` gives noisy 2D dots with their true ids, and this module builds
what the edge-selection stage would hand over — candidate points triangulated from the *true*
correspondences (dots seen by ≥ 2 cameras), optional ghost points (wrong cross-camera pairings off
the surface) with some selected edges to them, the LP graph's edges among the true points — plus
per-camera tape masks and simple grey images (dark tape, bright holes and skin, skin-coloured
spherical occluders) drawn from the same surface, so MRF2's image terms can be exercised.

The tape strip and the holes are drawn on the surface of :func:`tape_on_back`; the map from tape
coordinates to the surface is re-derived here (:func:`surface_points`) and checked against it in
the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from spinemocap.geometry import Rig
from spinemocap.layout import TapeLayout
from spinemocap.stages.fit.problem import FitProblem
from spinemocap.synth.observe import TapePose, observe, tape_on_back
from spinemocap.types import CandidatePoints, EdgeSelection, FrameDetections

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class BackPose:
    """Parameters of :func:`spinemocap.synth.observe.tape_on_back` (see there)."""

    base_m: tuple[float, float, float] = (0.0, 0.0, 1.05)
    bend_radius_m: float = 0.6
    across_radius_m: float = 0.25
    twist_deg: float = 0.0
    lateral_deg: float = 0.0


@dataclass(frozen=True, slots=True)
class SimScenario:
    """What goes wrong in a simulated frame.

    noise_px : 2D centre noise; miss_rate : per dot-and-camera detection misses
    n_spurious : spurious blobs per camera near the tape
    n_ghosts : ghost candidate points (wrong pairings, off the surface), each with a selected edge
    occluded_dots : dot indices hidden from every camera (e.g. whole end rows)
    occluded_dots_but_one : dot indices hidden from all cameras but one
    n_balls, ball_radius_mm : skin-coloured spheres between the tape and the cameras
    images : draw grey images and masks (else masks only when ``masks``)
    masks : draw tape masks
    end_margin_mm : tape strip beyond the end rows' dot centres
    unselected_dots : dot indices whose candidate points get no selected edge (as an edge
        selection that drops the fragment beyond a fully hidden row)
    """

    noise_px: float = 0.2
    miss_rate: float = 0.0
    n_spurious: int = 0
    n_ghosts: int = 0
    occluded_dots: tuple[int, ...] = ()
    occluded_dots_but_one: tuple[int, ...] = ()
    n_balls: int = 0
    ball_radius_mm: tuple[float, float] = (15.0, 35.0)
    images: bool = True
    masks: bool = True
    end_margin_mm: float = 12.0
    unselected_dots: tuple[int, ...] = ()


@dataclass(frozen=True, slots=True, eq=False)
class SimulatedFit:
    """A problem with its truth: positions ``(D, 3)`` m and detected views per dot ``(D,)``."""

    problem: FitProblem
    truth_m: FloatArray
    views: NDArray[np.int64]
    visible: NDArray[np.bool_]


def surface_points(layout: TapeLayout, x_mm: FloatArray, y_mm: FloatArray, pose: BackPose) -> FloatArray:
    """Surface of :func:`tape_on_back` at tape coordinates (mm, same frame as the layout) → (..., 3) m."""
    x, y = np.broadcast_arrays(np.asarray(x_mm, dtype=float) / 1000.0,
                               (np.asarray(y_mm, dtype=float) - layout.xy_mm[:, 1].mean()) / 1000.0)
    phi, theta = y / pose.bend_radius_m, x / pose.across_radius_m
    r, big = pose.across_radius_m, pose.bend_radius_m
    pos = np.stack([r * np.sin(theta), r * (1 - np.cos(theta)) + big * (1 - np.cos(phi)), big * np.sin(phi)], -1)
    tw, la = np.deg2rad(pose.twist_deg), np.deg2rad(pose.lateral_deg)
    rz = np.array([[np.cos(tw), -np.sin(tw), 0.0], [np.sin(tw), np.cos(tw), 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[np.cos(la), 0.0, np.sin(la)], [0.0, 1.0, 0.0], [-np.sin(la), 0.0, np.cos(la)]])
    return pos @ (rz @ ry).T + np.asarray(pose.base_m)


def _segment_hits_spheres(start: FloatArray, end: FloatArray, centres: FloatArray, radii: FloatArray) -> NDArray[np.bool_]:
    """Does the segment ``start (C,1,3) → end (1,D,3)`` pass through any sphere? → (C, D)."""
    d = end - start  # (C, D, 3)
    rel = centres[None, None] - start[..., None, :]  # (C, D, B, 3)
    tt = np.clip(np.sum(rel * d[..., None, :], -1) / np.maximum(np.sum(d * d, -1)[..., None], 1e-12), 0, 1)
    closest = start[..., None, :] + tt[..., None] * d[..., None, :]
    dist = np.linalg.norm(closest - centres[None, None], axis=-1)
    return np.any(dist < radii[None, None], axis=-1)


def simulate_fit_problem(layout: TapeLayout, rig: Rig, pose: BackPose, scenario: SimScenario,
                         rng: np.random.Generator, *, up_axis: str = "z") -> SimulatedFit:
    """One simulated frame: a :class:`FitProblem` and its ground truth."""
    tape = tape_on_back(layout, base_m=np.asarray(pose.base_m), bend_radius_m=pose.bend_radius_m,
                        across_radius_m=pose.across_radius_m, twist_deg=pose.twist_deg,
                        lateral_deg=pose.lateral_deg)
    n_cams, n_dots = len(rig), layout.n_dots
    occluded = np.zeros((n_cams, n_dots), dtype=bool)
    occluded[:, list(scenario.occluded_dots)] = True
    for j in scenario.occluded_dots_but_one:
        keep = int(rng.integers(n_cams))
        occluded[np.arange(n_cams) != keep, j] = True
    balls, radii = _balls(tape.positions_m, tape.normals, scenario, rng)
    if len(balls):
        centres = rig.centres_m[:, None, :]
        occluded |= _segment_hits_spheres(centres, tape.positions_m[None], balls, radii)
    obs = observe(rig, tape, dot_diameter_m=layout.dot_diameter_mm / 1000.0, noise_px=scenario.noise_px,
                  miss_rate=scenario.miss_rate, n_spurious=scenario.n_spurious, occluded=occluded, rng=rng)
    detected = np.zeros((n_cams, n_dots), dtype=np.int64) - 1  # blob index per camera and dot
    for c, ids in enumerate(obs.truth_ids):
        real = ids >= 0
        detected[c, ids[real]] = np.flatnonzero(real)
    views = np.sum(detected >= 0, axis=0)
    points = _candidates(rig, obs.detections, detected, tape.positions_m, scenario, rng)
    selection = _selection(layout, points, detected, views, scenario.unselected_dots)
    masks: tuple[NDArray[np.bool_] | None, ...] = (None,) * n_cams
    images: tuple[NDArray[np.float32] | None, ...] | None = None
    if scenario.masks or scenario.images:
        drawn_masks, drawn_images = _draw(layout, rig, pose, tape, balls, radii, scenario, rng)
        masks = tuple(drawn_masks) if scenario.masks else masks
        images = tuple(drawn_images) if scenario.images else None
    detections = FrameDetections(obs.detections.dots, masks)
    problem = FitProblem(layout=layout, rig=rig, selection=selection, detections=detections, images_gray=images,
                         masks=masks, up_axis=up_axis)
    return SimulatedFit(problem, tape.positions_m, views, obs.visible)


def _balls(dots_m: FloatArray, normals: FloatArray, scenario: SimScenario,
           rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    if scenario.n_balls == 0:
        return np.zeros((0, 3)), np.zeros(0)
    lo, hi = dots_m.min(axis=0) - 0.04, dots_m.max(axis=0) + 0.04
    n_out = normals.mean(axis=0)
    n_out /= np.linalg.norm(n_out)
    base = rng.uniform(lo, hi, (scenario.n_balls, 3))
    radii = rng.uniform(*scenario.ball_radius_mm, scenario.n_balls) / 1000.0
    dist = rng.uniform(0.08, 0.5, scenario.n_balls)
    return base + dist[:, None] * n_out, radii


def _candidates(rig: Rig, detections: FrameDetections, detected: NDArray[np.int64], truth_m: FloatArray,
                scenario: SimScenario, rng: np.random.Generator) -> CandidatePoints:
    n_cams = detected.shape[0]
    seen = np.sum(detected >= 0, axis=0) >= 2
    ids = np.flatnonzero(seen)
    px = np.full((n_cams, len(ids), 2), np.nan)
    for c in range(n_cams):
        have = detected[c, ids] >= 0
        px[c, have] = detections.dots[c].centres_px[detected[c, ids[have]]]
    pos = rig.triangulate(px) if len(ids) else np.zeros((0, 3))
    blob_ids = detected[:, ids].T.astype(np.int32)
    ghosts, ghost_ids = [], []
    for _ in range(scenario.n_ghosts if len(ids) else 0):
        k = int(rng.integers(len(ids)))
        cams = np.flatnonzero(blob_ids[k] >= 0)
        c = int(rng.choice(cams))
        ray = pos[k] - rig[c].centre_m
        ray /= np.linalg.norm(ray)
        ghosts.append(pos[k] + ray * rng.choice([-1.0, 1.0]) * rng.uniform(0.006, 0.025))
        gid = np.full(n_cams, -1, dtype=np.int32)
        gid[c] = blob_ids[k, c]
        other = [o for o in range(n_cams) if o != c and len(detections.dots[o])]
        if other:
            o = int(rng.choice(other))
            gid[o] = int(rng.integers(len(detections.dots[o])))
        ghost_ids.append(gid)
    if ghosts:
        pos = np.vstack([pos, np.array(ghosts)])
        blob_ids = np.vstack([blob_ids, np.array(ghost_ids)])
    normals = np.zeros_like(pos)
    for i in range(len(pos)):
        cams = np.flatnonzero(blob_ids[i] >= 0)
        v = rig.centres_m[cams] - pos[i]
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        normals[i] = v.mean(axis=0) / np.linalg.norm(v.mean(axis=0))
    return CandidatePoints(pos, blob_ids, normals, np.full(len(pos), 0.3))


def _selection(layout: TapeLayout, points: CandidatePoints, detected: NDArray[np.int64],
               views: NDArray[np.int64], unselected: tuple[int, ...] = ()) -> EdgeSelection:
    n_true = int(np.sum(views >= 2))
    true_dot = np.flatnonzero(views >= 2)  # candidate i < n_true is dot true_dot[i]
    lo, hi = layout.edge_band_mm
    if len(points) >= 2:
        pairs = cKDTree(points.positions_m * 1000.0).query_pairs(hi, output_type="ndarray")
        length = np.linalg.norm(points.positions_m[pairs[:, 0]] - points.positions_m[pairs[:, 1]], axis=1) * 1000
        pairs = pairs[length >= lo]
    else:
        pairs = np.zeros((0, 2), dtype=np.int64)
    lp = {(int(a), int(b)) for a, b in layout.lp_edges} | {(int(b), int(a)) for a, b in layout.lp_edges}
    selected = np.zeros(len(pairs), dtype=bool)
    ghost_linked: set[int] = set()
    for k, (a, b) in enumerate(pairs):
        if a < n_true and b < n_true:
            da, db = int(true_dot[a]), int(true_dot[b])
            selected[k] = (da, db) in lp and da not in unselected and db not in unselected
        elif (a >= n_true) != (b >= n_true):
            g = int(max(a, b))
            if g not in ghost_linked:
                selected[k] = True
                ghost_linked.add(g)
    return EdgeSelection(points, pairs, selected, {"simulated": 1})


def _draw(layout: TapeLayout, rig: Rig, pose: BackPose, tape: TapePose, balls: FloatArray, radii: FloatArray,
          scenario: SimScenario, rng: np.random.Generator) -> tuple[list[NDArray[np.bool_]], list[NDArray[np.float32]]]:
    half_w = layout.tape_width_mm / 2
    y0 = layout.xy_mm[:, 1].min() - scenario.end_margin_mm
    y1 = layout.xy_mm[:, 1].max() + scenario.end_margin_mm
    gx = np.linspace(-half_w, half_w, 6)
    gy = np.arange(y0, y1 + 1e-9, 3.0)
    grid = surface_points(layout, gx[None, :], gy[:, None], pose)  # (Y, X, 3)
    phi = np.linspace(0, 2 * np.pi, 25)[:-1]
    rad = layout.dot_diameter_mm / 2
    holes = surface_points(layout, layout.xy_mm[:, :1] + rad * np.cos(phi)[None],
                           layout.xy_mm[:, 1:] + rad * np.sin(phi)[None], pose)  # (D, 24, 3)
    centre = grid.reshape(-1, 3).mean(axis=0)
    masks, images = [], []
    for cam in rig:
        w, h = cam.size_px
        facing = (cam.centre_m - centre) @ tape.normals.mean(axis=0) > 0
        img = np.full((h, w), 180, np.uint8)
        mask = np.zeros((h, w), np.uint8)
        if facing:
            g = cam.project(grid)
            quads = np.stack([g[:-1, :-1], g[:-1, 1:], g[1:, 1:], g[1:, :-1]], axis=2).reshape(-1, 4, 2)
            quads = quads[np.all(np.isfinite(quads), axis=(1, 2))]
            polys = [np.round(q * 16).astype(np.int32) for q in quads]
            cv2.fillPoly(mask, polys, 1, lineType=cv2.LINE_8, shift=4)
            cv2.fillPoly(img, polys, 40, lineType=cv2.LINE_AA, shift=4)
            hp = cam.project(holes)
            hole_polys = [np.round(p * 16).astype(np.int32) for p in hp if np.all(np.isfinite(p))]
            cv2.fillPoly(img, hole_polys, 200, lineType=cv2.LINE_AA, shift=4)
        order = np.argsort(-cam.depth_m(balls)) if len(balls) else np.zeros(0, dtype=np.int64)
        for b in order:  # far to near
            depth = cam.depth_m(balls[b])
            if depth <= 0:
                continue
            c = cam.project(balls[b])
            r = cam.matrix[0, 0] * radii[b] / depth
            if np.all(np.isfinite(c)):
                ci = (round(float(c[0]) * 16), round(float(c[1]) * 16))
                cv2.circle(img, ci, round(float(r) * 16), 190, -1, lineType=cv2.LINE_AA, shift=4)
                cv2.circle(mask, ci, round(float(r) * 16), 0, -1, lineType=cv2.LINE_8, shift=4)
        grey = np.asarray(cv2.GaussianBlur(img.astype(np.float32) / 255.0, (0, 0), 0.8), dtype=np.float32)
        grey += rng.normal(0.0, 0.01, grey.shape).astype(np.float32)
        masks.append(mask.astype(bool))
        images.append(grey.astype(np.float32))
    return masks, images
