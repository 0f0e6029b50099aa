"""Sanity checks of a fitted tape: folds, flips and torn edges make a frame fail, saying why.

The outcome is a :class:`~spinemocap.types.FitFailure`: ``NONE``, ``FOLDED`` (a long edge shorter
than its two solid edges allow, or consecutive rows out of order along the tape), ``FLIPPED`` (the
fitted rows run against the up axis, or the subject's left and right are swapped against the
cameras), ``TORN`` (a solid edge shorter than half or longer than twice its layout length);
``NOTHING_TO_FIT`` is decided before fitting (fewer than three feasible points, no usable previous
frame).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from spinemocap.layout import EDGE_KINDS, TapeLayout
from spinemocap.stages.fit.frames import local_frames
from spinemocap.types import FitFailure

FloatArray = NDArray[np.float64]


def check_fit(positions_mm: FloatArray, layout: TapeLayout, up: FloatArray, towards_cameras: FloatArray) -> FitFailure:
    """The first failure found (see the module docstring), or ``FitFailure.NONE``."""
    e = layout.edges
    length = np.linalg.norm(positions_mm[e[:, 0]] - positions_mm[e[:, 1]], axis=1)
    ratio = length / layout.edge_lengths_mm
    long = layout.edge_kinds == EDGE_KINDS.index("long")
    if np.any(~long & ((ratio < 0.5) | (ratio > 2.0))):
        return FitFailure.TORN
    if np.any(long & (ratio < 0.6)):
        return FitFailure.FOLDED
    rows = layout.rows - 1
    counts = np.bincount(rows, minlength=layout.n_rows)
    centre = np.zeros((layout.n_rows, 3))
    np.add.at(centre, rows, positions_mm)
    centre /= np.maximum(counts, 1)[:, None]
    steps = np.diff(centre, axis=0)
    axis = centre[-1] - centre[0]
    if np.any(steps @ axis <= 0):
        return FitFailure.FOLDED
    if layout.n_rows > 1 and axis @ up < 0:
        return FitFailure.FLIPPED
    _, cross, normal = local_frames(positions_mm, layout, towards_cameras)
    if float(np.mean(normal @ towards_cameras)) < 0:
        return FitFailure.FLIPPED
    del cross
    return FitFailure.NONE
