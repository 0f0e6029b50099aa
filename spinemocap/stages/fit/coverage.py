"""Hole coverage: how much of a hole a blob shows, and how far that can move its centre (docs/model_fitting.md#partly-seen-holes).

A round hole of diameter ``d`` at depth ``z`` whose normal makes the angle ``θ`` with the view ray
images as an ellipse of area ``A = π (d f / 2z)² cos θ`` pixels. A blob much smaller than that
shows only part of the hole — a hole on the floor of a spinal furrow narrower than itself is
bent up at both sides, and an oblique camera sees its near side foreshortened away behind the
furrow's wall; an occluder or the tape's edge cuts a hole — and its centroid lies inside the part
it shows, not at the hole's centre. If a fraction ``φ`` of the disc is hidden
behind a chord, the centroid of the rest moves by about ``r φ / (1 − φ)`` (``r`` the image radius),
so with the *coverage* ``κ = A_blob / A`` the expected bias is ``b = r (1 − κ) / κ`` for ``κ < 1``.

The blob then weighs ``σ² / (σ² + b²)`` of a whole hole's, with ``σ`` the blob-centre noise of a
whole hole (``Mrf2Weights.measured_floor_px``): a blob that covers its hole (``κ ≥ 1``, or a
detector that reports the fitted hole's full diameter) keeps its weight, one that shows 80 % of a
hole of radius 2.5 px keeps a seventh. Measured on the 9 mm-furrow reference capture (true
calibration, true normals): blobs with ``κ < 0.9`` are 0.3–1.1 px off (median) against 0.07 px
for the rest.

``A`` needs the hole's normal to a few degrees (``cos θ`` at 60° changes by 3 % per degree), so
MRF2 judges coverage only where two estimates of the normal agree
(:func:`~spinemocap.stages.fit.measured.trusted_normals`); elsewhere blobs keep their weight. And
a deficit counts only beyond the frame's own scatter of ``κ`` (:func:`tolerated_coverage`), so
that a detector whose diameters are noisy (the faint-hole path) loses nothing for it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from spinemocap.geometry.projector import Projector, focal_px
from spinemocap.types import Dots2D

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def blob_diameters(dots: tuple[Dots2D, ...], blobs: IntArray) -> FloatArray:
    """Each associated blob's diameter ``(C, D)`` px (NaN where ``blobs`` is −1)."""
    out = np.full(blobs.shape, np.nan)
    for c, found in enumerate(dots):
        have = blobs[c] >= 0
        out[c, have] = found.diameter_px[blobs[c, have]]
    return out


def hole_coverage(projector: Projector, positions_mm: FloatArray, normals: FloatArray, dot_diameter_mm: float,
                  diameter_px: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Coverage ``κ = A_blob / A_hole`` and the hole's image radius ``r`` px, both ``(C, D)``.

    ``positions_mm, normals (D, 3)``; ``diameter_px (C, D)`` the blobs' equivalent diameters (NaN:
    no blob → NaN coverage). Holes seen edge-on (``cos θ ≤ 0.05``) get NaN."""
    depth = np.maximum(projector.depth_mm(positions_mm), 1.0)  # (C, D)
    radius = 0.5 * dot_diameter_mm * focal_px(projector)[:, None] / depth
    cos = projector.view_cosines(positions_mm, normals)
    with np.errstate(invalid="ignore", divide="ignore"):
        coverage = np.where(cos > 0.05, (0.5 * diameter_px) ** 2 / (radius**2 * cos), np.nan)
    return coverage, radius


def tolerated_coverage(coverage: FloatArray, min_blobs: int = 5, z: float = 2.0) -> FloatArray:
    """``coverage (C, D)`` raised by ``z`` robust standard deviations of the frame's ``log κ``.

    How well a detector's diameter measures a hole differs by detector and image (the faint-hole
    path measures a smoothed coverage's area, noisy by ±30 %; a clean whole hole's is good to a few
    per cent): a blob loses weight only for the part of its deficit beyond that scatter."""
    logs = np.log(coverage[np.isfinite(coverage) & (coverage > 0)])
    if len(logs) < min_blobs:
        return coverage
    sigma = 1.4826 * float(np.median(np.abs(logs - np.median(logs))))
    return coverage * np.exp(z * sigma)


def coverage_weights(coverage: FloatArray, radius_px: FloatArray, noise_px: float) -> FloatArray:
    """``σ² / (σ² + b²)`` with ``b = r (1 − κ) / κ`` for ``κ < 1`` (1 where ``κ ≥ 1`` or unknown)."""
    k = np.clip(np.nan_to_num(coverage, nan=1.0), 1e-3, 1.0)
    bias = radius_px * (1.0 - k) / k
    return noise_px**2 / (noise_px**2 + bias**2)
