"""A small, complete exporter: trajectories as a tidy CSV table (the plugin-authoring example).

One row per frame and dot::

    frame,time_s,label,x_mm,y_mm,z_mm,status,n_cams,residual_mm
    0,0.000000,R01L,12.3456,-4.5678,1002.3456,MEASURED,3,0.41

``frame`` is the session frame index, coordinates are in the world frame; a missing dot has empty
coordinates (pandas reads them as NaN). It uses only the public API: ``Trajectories``,
``DotStatus`` and ``write_text_atomic``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from spinemocap.api import DotStatus, ExportError, Trajectories, write_text_atomic

HEADER = "frame,time_s,label,x_mm,y_mm,z_mm,status,n_cams,residual_mm"


def csv_field(text: str) -> str:
    """``text`` as one CSV field (RFC 4180): quoted, with doubled quotes, if it holds , " or a line break."""
    if any(ch in text for ch in ',"\r\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


class CsvExporter:
    """``export(trajectories, out.csv)`` → ``[out.csv]``; accepts (and ignores) ``layout=``."""

    def __init__(self, *, decimals: int = 4) -> None:
        self.decimals = decimals

    def export(self, trajectories: Trajectories, out: Path, **options: Any) -> list[Path]:
        unknown = set(options) - {"layout"}
        if unknown:
            raise ExportError(f"csv exporter: unknown option(s) {', '.join(sorted(unknown))}")
        t, d = trajectories.status.shape
        frames = np.repeat(trajectories.first_frame + np.arange(t), d)
        times = np.repeat(trajectories.times_s, d)
        labels = np.tile(np.array([csv_field(lab) for lab in trajectories.labels], dtype=object), t)
        xyz = trajectories.positions_m.reshape(-1, 3) * 1000.0
        missing = (trajectories.status.ravel() == DotStatus.MISSING) | ~np.all(np.isfinite(xyz), axis=1)
        coords = np.char.mod(f"%.{self.decimals}f", np.nan_to_num(xyz))
        coords[missing] = ""
        status = np.array([DotStatus(s).name for s in range(len(DotStatus))], dtype=object)[trajectories.status.ravel()]
        residual = np.char.mod("%.3f", trajectories.residual_mm.ravel())
        residual[~np.isfinite(trajectories.residual_mm.ravel())] = ""
        rows = [f"{f},{s:.6f},{lab},{x},{y},{z},{st},{n},{r}" for f, s, lab, (x, y, z), st, n, r in zip(
            frames.tolist(), times.tolist(), labels.tolist(), coords.tolist(), status.tolist(),
            trajectories.n_cams.ravel().tolist(), residual.tolist(), strict=True)]
        return [write_text_atomic(out, "\n".join([HEADER, *rows]) + "\n")]
