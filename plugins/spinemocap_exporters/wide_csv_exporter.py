"""An Anipose-style wide CSV: one row per frame, columns per dot (``label_x, label_y, label_z, label_error, label_ncams``).

::

    fnum,R01L_x,R01L_y,R01L_z,R01L_error,R01L_ncams,R01R_x,...
    0,12.3456,-4.5678,1002.3456,0.410,3,...

As Anipose's ``pose-3d`` CSV: ``fnum`` is the session frame index, coordinates are in the world
frame in millimetres, ``_error`` is the residual (mm; empty where unknown), ``_ncams`` the cameras
that saw the dot. A missing dot has empty ``_x/_y/_z/_error`` (NaN in pandas) and ``_ncams`` 0.
Uses only the public API.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from spinemocap.api import DotStatus, ExportError, Trajectories, write_text_atomic
from spinemocap_exporters.csv_exporter import csv_field

SUFFIXES = ("x", "y", "z", "error", "ncams")


class WideCsvExporter:
    """``export(trajectories, out.csv)`` → ``[out.csv]``; accepts (and ignores) ``layout=``."""

    def __init__(self, *, decimals: int = 4) -> None:
        self.decimals = decimals

    def export(self, trajectories: Trajectories, out: Path, **options: Any) -> list[Path]:
        unknown = set(options) - {"layout"}
        if unknown:
            raise ExportError(f"csv-wide exporter: unknown option(s) {', '.join(sorted(unknown))}")
        t, d = trajectories.status.shape
        xyz = trajectories.positions_m * 1000.0  # (T, D, 3)
        missing = (trajectories.status == DotStatus.MISSING) | ~np.all(np.isfinite(xyz), axis=2)  # (T, D)
        coords = np.char.mod(f"%.{self.decimals}f", np.nan_to_num(xyz))
        coords[missing] = ""
        error = np.char.mod("%.3f", np.nan_to_num(trajectories.residual_mm))
        error[missing | ~np.isfinite(trajectories.residual_mm)] = ""
        ncams = np.where(missing, 0, trajectories.n_cams).astype(str)
        cells = np.concatenate([coords, error[:, :, None], ncams[:, :, None]], axis=2).reshape(t, d * len(SUFFIXES))
        header = ["fnum"] + [csv_field(f"{label}_{suffix}") for label in trajectories.labels for suffix in SUFFIXES]
        frames = (trajectories.first_frame + np.arange(t)).astype(str)
        rows = [",".join((f, *row)) for f, row in zip(frames.tolist(), cells.tolist(), strict=True)]
        return [write_text_atomic(out, "\n".join([",".join(header), *rows]) + "\n")]
