"""Checks of a rendered capture against its ground truth that do not trust the renderer.

:func:`hole_offsets_px` measures, in the written images, where the bright holes are (a
background-normalised intensity centroid inside each hole's projected ellipse, dilated by
1.5 px) and compares them with the ground-truth centres projected through the true calibration
(``ground_truth/calibration_true.toml``). It uses only the images and ``ground_truth/``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.geometry import Camera, tangent_basis
from spinemocap.io.ground_truth import load_ground_truth

FloatArray = NDArray[np.float64]


def hole_ellipses(camera: Camera, centres_m: FloatArray, normals: FloatArray, radius_m: float) -> FloatArray:
    """Image ellipses ``A (N, 2, 2)`` of circular holes: offsets ``δ`` (px) with ``δᵀ A δ ≤ 1`` are inside.

    First-order projection of the circle of ``radius_m`` in the tangent plane at each centre.
    """
    normals = np.asarray(normals, dtype=float)
    centres_m = np.asarray(centres_m, dtype=float)
    t1, t2 = tangent_basis(normals)
    eps = 1e-4
    j1 = (camera.project(centres_m + eps * t1) - camera.project(centres_m - eps * t1)) / (2 * eps)
    j2 = (camera.project(centres_m + eps * t2) - camera.project(centres_m - eps * t2)) / (2 * eps)
    jac = np.stack([j1, j2], axis=-1) * radius_m  # (N, 2, 2): unit circle → px
    inv = np.linalg.inv(jac)
    return np.asarray(np.einsum("nki,nkj->nij", inv, inv))


def hole_centroids(channel: NDArray[np.generic], points_px: FloatArray, ellipses: FloatArray, *,
                   dilate_px: float = 1.5) -> FloatArray:
    """Centroids (N, 2) of bright holes near ``points_px (N, 2)`` in one image channel (H, W).

    Weights are the intensity normalised between the 5th and 95th percentile of a window,
    restricted to the hole's ellipse grown by ``dilate_px`` (neighbouring holes stay out).
    """
    out = np.full((len(points_px), 2), np.nan)
    h, w = channel.shape
    for i, (p, a) in enumerate(zip(points_px, ellipses, strict=True)):
        evals, evecs = np.linalg.eigh(a)
        semi = 1 / np.sqrt(evals)
        grown = evecs @ np.diag(1 / (semi + dilate_px) ** 2) @ evecs.T
        half = int(np.ceil(semi.max() + dilate_px + 2))
        u0, v0 = np.rint(p).astype(int)
        if u0 - half < 0 or v0 - half < 0 or u0 + half >= w or v0 + half >= h:
            continue
        win = channel[v0 - half:v0 + half + 1, u0 - half:u0 + half + 1].astype(float)
        vv, uu = np.mgrid[v0 - half:v0 + half + 1, u0 - half:u0 + half + 1]
        du, dv = uu - p[0], vv - p[1]
        inside = grown[0, 0] * du * du + 2 * grown[0, 1] * du * dv + grown[1, 1] * dv * dv <= 1
        lo, hi = np.percentile(win, 5), np.percentile(win, 95)
        weight = np.clip((win - lo) / max(hi - lo, 1.0), 0, 1) * inside
        out[i] = (weight * uu).sum() / weight.sum(), (weight * vv).sum() / weight.sum()
    return out


def hole_offsets_px(session_dir: str | Path, *, channel: int = 0) -> FloatArray:
    """Distances (N,) between measured hole centroids and projected ground-truth centres, over all
    visible (frame, dot, camera); ``channel`` 0 = red (skin is bright in red for every tape colour
    but pink). Needs an image-folder session."""
    session = Path(session_dir)
    gt = load_ground_truth(session)
    rig = gt.true_rig()
    radius = gt.meta.capture.get("dot_radius_m", 0.005)
    radius_m = float(radius) if isinstance(radius, int | float) else 0.005
    fmt = str(gt.meta.capture.get("image_format", "png"))
    distances = []
    for t in range(gt.n_frames):
        for c, cam in enumerate(rig):
            image = cv2.imread(str(session / "images" / cam.name / f"{t:06d}.{fmt}"))
            seen = np.flatnonzero(gt.visible[t, :, c])
            if image is None or not len(seen):
                continue
            ellipses = hole_ellipses(cam, gt.dots_m[t, seen], gt.normals[t, seen], radius_m)
            found = hole_centroids(image[..., 2 - channel], gt.projected_px[t, seen, c], ellipses)
            distances.append(np.linalg.norm(found - gt.projected_px[t, seen, c], axis=1))
    return np.concatenate(distances) if distances else np.zeros(0)
