"""Local tape frames and stretch of a labelled dot configuration.

From the dots' 3D positions and the layout's rows: per row a tangent ``T`` (between the centres of
the neighbouring rows), an across direction ``B`` (the row's left-to-right spread, orthogonalised;
interpolated for rows with one dot) and the outward normal ``n = B × T``, smoothed over adjacent
rows; each dot takes its row's frame. MRF2 uses these for its normal and direction terms.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from spinemocap.layout import TapeLayout

FloatArray = NDArray[np.float64]


def _unit(v: FloatArray) -> FloatArray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def local_frames(positions_mm: FloatArray, layout: TapeLayout,
                 towards_cameras: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per dot unit ``(T, B, n)``, each ``(D, 3)``, from positions ``(D, 3)``.

    ``towards_cameras (3,)`` gives the across direction when no row has a left–right spread.
    """
    rows = layout.rows - 1
    n_rows = layout.n_rows
    counts = np.bincount(rows, minlength=n_rows).astype(float)
    centre = np.zeros((n_rows, 3))
    np.add.at(centre, rows, positions_mm)
    centre /= np.maximum(counts, 1)[:, None]
    up_idx = np.minimum(np.arange(n_rows) + 1, n_rows - 1)
    dn_idx = np.maximum(np.arange(n_rows) - 1, 0)
    tangent = _unit(centre[up_idx] - centre[dn_idx])
    # across: x-weighted spread of each row
    x = layout.xy_mm[:, 0]
    xc = x - (np.bincount(rows, weights=x, minlength=n_rows) / np.maximum(counts, 1))[rows]
    spread = np.zeros((n_rows, 3))
    np.add.at(spread, rows, xc[:, None] * (positions_mm - centre[rows]))
    weight = np.bincount(rows, weights=xc * xc, minlength=n_rows)
    good = weight > 1e-6
    if not good.any():
        cross = _unit(np.cross(tangent, towards_cameras))
    else:
        cross = spread / np.maximum(weight, 1e-12)[:, None]
        idx = np.arange(n_rows)
        for k in range(3):
            cross[:, k] = np.interp(idx, idx[good], cross[good, k])
    smooth = cross.copy()
    smooth[1:] += cross[:-1]
    smooth[:-1] += cross[1:]
    cross = smooth
    cross = _unit(cross - np.sum(cross * tangent, axis=1, keepdims=True) * tangent)
    normal = np.cross(cross, tangent)  # outward for a consistent labelling (checked in fit_checks)
    return tangent[rows], cross[rows], normal[rows]
