"""From refined positions to the frame's :class:`~spinemocap.types.TapeFit`: support, status, residuals.

After MRF2 every dot is projected into every camera it faces; each camera's blobs are assigned one
per dot (Hungarian, inside the gate: a fraction of the closest dot spacing, in pixels at the dot).
``n_cams`` is the number of cameras with a blob for the dot, the status is
:attr:`~DotStatus.MEASURED` (≥ 2), :attr:`~DotStatus.INFERRED_ONE_VIEW` (1) or
:attr:`~DotStatus.INFERRED_MODEL` (0), and ``residual_px`` the mean pixel distance to those blobs (per camera in ``camera_residual_px``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from spinemocap.geometry.projector import Projector, focal_px
from spinemocap.stages.fit.mrf2 import associate_blobs
from spinemocap.stages.fit.problem import FitProblem
from spinemocap.types import DotStatus, FitFailure, TapeFit

FloatArray = NDArray[np.float64]


def label_fit(problem: FitProblem, projector: Projector, positions_mm: FloatArray, normals: FloatArray,
              energies: dict[str, float], *, gate_fraction: float = 0.35,
              max_view_angle_deg: float = 80.0, template_source: str = "") -> TapeFit:
    """Support, status and residuals of positions ``(D, 3)`` mm with normals ``(D, 3)`` → a TapeFit (m)."""
    px = projector.project(positions_mm)
    cos = projector.view_cosines(positions_mm, normals)
    visible = (cos > np.cos(np.deg2rad(max_view_angle_deg))) & projector.in_image(px, 0.0)
    spacing = float(problem.layout.edge_lengths_mm.min())
    depth = np.maximum(projector.depth_mm(positions_mm), 1.0)
    gate = gate_fraction * spacing * focal_px(projector)[:, None] / depth
    blobs = associate_blobs(problem, px, visible, gate)
    n_cams = np.sum(blobs >= 0, axis=0).astype(np.int16)
    dist = np.full(blobs.shape, np.nan)
    for c, dots in enumerate(problem.detections.dots):
        have = blobs[c] >= 0
        dist[c, have] = np.linalg.norm(px[c, have] - dots.centres_px[blobs[c, have]], axis=1)
    with np.errstate(invalid="ignore"):
        residual = np.where(n_cams > 0, np.nansum(np.nan_to_num(dist), axis=0) / np.maximum(n_cams, 1), np.nan)
    status = np.where(n_cams >= 2, DotStatus.MEASURED,
                      np.where(n_cams == 1, DotStatus.INFERRED_ONE_VIEW, DotStatus.INFERRED_MODEL)).astype(np.int8)
    return TapeFit(positions_mm / 1000.0, status, n_cams, residual, energies, FitFailure.NONE, template_source,
                   camera_residual_px=dist)


def missing_fit(n_dots: int, failure: FitFailure, energies: dict[str, float] | None = None, *,
                template_source: str = "") -> TapeFit:
    """A fit with every dot missing, and why (nothing to fit, or a rejected fit)."""
    return TapeFit(np.full((n_dots, 3), np.nan), np.zeros(n_dots, np.int8), np.zeros(n_dots, np.int16),
                   np.full(n_dots, np.nan), energies or {}, failure, template_source)
