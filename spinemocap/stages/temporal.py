"""The temporal layer: gap filling over short gaps (docs/tracking.md#temporal-mode-and-per-frame-mode).

Warm starts happen in :mod:`spinemocap.pipeline`; zero-lag filtering is
:func:`spinemocap.filtering.butterworth_zero_lag`, applied at export time or as a track option.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline

from spinemocap.types import DotStatus


def fill_gaps(positions_m: NDArray[np.float64], status: NDArray[np.int8], *, max_gap_frames: int,
              frame_ok: NDArray[np.bool_] | None = None) -> tuple[NDArray[np.float64], NDArray[np.int8]]:
    """Fill runs of missing frames of each dot no longer than ``max_gap_frames``.

    Interior gaps only (bounded by estimates on both sides); a cubic spline through up to four
    estimates on each side (linear when fewer). Filled samples get :attr:`DotStatus.GAP_FILLED`.

    Parameters
    ----------
    positions_m : (T, D, 3)
    status : (T, D)
    max_gap_frames : longest gap to fill; 0 disables filling

    Returns
    -------
    positions_m, status : new arrays
    """
    positions = np.array(positions_m, dtype=float, copy=True)
    new_status = np.array(status, dtype=np.int8, copy=True)
    if max_gap_frames <= 0 or len(positions) < 3:
        return positions, new_status
    have = (new_status != DotStatus.MISSING) & np.all(np.isfinite(positions), axis=-1)  # (T, D)
    t_axis = np.arange(len(positions))
    for dot in range(positions.shape[1]):
        valid = np.flatnonzero(have[:, dot])
        if len(valid) < 2:
            continue
        gaps = np.flatnonzero(np.diff(valid) > 1)
        for g in gaps:
            left, right = valid[g], valid[g + 1]
            length = right - left - 1
            if length > max_gap_frames:
                continue
            support = np.concatenate([valid[max(0, g - 3): g + 1], valid[g + 1: g + 5]])
            missing = t_axis[left + 1: right]
            if len(support) >= 4:
                values = CubicSpline(support, positions[support, dot], axis=0)(missing)
            else:
                w = (missing - left) / (right - left)
                values = (1 - w)[:, None] * positions[left, dot] + w[:, None] * positions[right, dot]
            positions[missing, dot] = values
            new_status[missing, dot] = DotStatus.GAP_FILLED
    return positions, new_status
