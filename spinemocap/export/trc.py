"""TRC (track row column) export, as OpenSim's ``TRCFileAdapter`` reads it.

Layout of the file (tab-separated, no blank lines)::

    PathFileType  4  (X/Y/Z)  <file name>
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    100  100  1000  22  mm  100  1  1000
    Frame#  Time  R01L  ""  ""  R01R  ""  ""  …
    ""  ""  X1  Y1  Z1  X2  Y2  Z2  …
    1  0.000000  x  y  z  …

``Frame#`` is the session frame index + 1 (TRC frames count from 1), ``Time`` = session frame ÷ rate,
``OrigDataStartFrame`` = the first row's ``Frame#``. Missing markers are ``NaN``. Coordinates are in
the OpenSim frame (+Y up, see :mod:`spinemocap.export.axes`) unless ``opensim_axes=False``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from spinemocap.errors import ExportError
from spinemocap.export.axes import to_opensim
from spinemocap.export.prepare import present_mask
from spinemocap.io.atomic import write_text_atomic
from spinemocap.types import Trajectories

_UNIT_PER_M = {"mm": 1000.0, "m": 1.0}
_DECIMALS = {"mm": 4, "m": 7}


def _number(value: float) -> str:
    return f"{value:.10g}"


def trc_text(trajectories: Trajectories, *, file_name: str, units: Literal["mm", "m"] = "mm",
             opensim_axes: bool = True, subject: str = "") -> str:
    """The TRC file's text (see the module docstring); ``subject``: labels ``SUBJECT:label``."""
    if units not in _UNIT_PER_M:
        raise ExportError(f"TRC units must be 'mm' or 'm', got {units!r}")
    labels = trajectories.labels
    if subject:
        from spinemocap.export.c3d import prefixed_labels

        labels = tuple(prefixed_labels(labels, subject))
    bad = [label for label in labels if not label or any(c in label for c in "\t\r\n")]
    if bad:
        raise ExportError(f"TRC marker labels cannot be empty or hold tabs/newlines: {bad[:3]}")
    t, d = trajectories.n_frames, len(labels)
    positions = trajectories.positions_m
    if opensim_axes:
        positions = to_opensim(positions, trajectories.up_axis)
    values = np.where(present_mask(trajectories)[:, :, None], positions * _UNIT_PER_M[units], np.nan)
    rate = _number(trajectories.rate_hz)
    start = trajectories.first_frame + 1
    header = [
        f"PathFileType\t4\t(X/Y/Z)\t{file_name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate}\t{rate}\t{t}\t{d}\t{units}\t{rate}\t{start}\t{t}",
        "Frame#\tTime\t" + "\t".join(f"{label}\t\t" for label in labels),
        "\t\t" + "\t".join(f"X{i}\tY{i}\tZ{i}" for i in range(1, d + 1)),
    ]
    frames = np.arange(t) + start
    times = (trajectories.first_frame + np.arange(t)) / trajectories.rate_hz
    decimals = _DECIMALS[units]
    coords = np.char.mod(f"%.{decimals}f", values.reshape(t, 3 * d))
    coords[np.isnan(values.reshape(t, 3 * d))] = "NaN"
    lead = np.char.add(np.char.add(frames.astype(str), "\t"), np.char.mod("%.6f", times))
    rows = ["\t".join((lead_i, *row)) for lead_i, row in zip(lead.tolist(), coords.tolist(), strict=True)]
    return "\n".join(header + rows) + "\n"


def write_trc(trajectories: Trajectories, path: str | Path, *, units: Literal["mm", "m"] = "mm",
              opensim_axes: bool = True, subject: str = "") -> Path:
    """Write ``trajectories`` as a TRC file (atomically).

    Parameters
    ----------
    trajectories : Trajectories
    path : path
        Target ``.trc`` file.
    units : "mm" or "m"
        Coordinate units (the ``Units`` header; OpenSim converts to the model's units).
    opensim_axes : bool
        Rotate the world so its up axis is +Y (default True; OpenSim expects Y up).
    subject : str
        Prefix every marker name with ``SUBJECT:`` (as Vicon Nexus exports); default none.

    Returns
    -------
    Path of the file written.
    """
    path = Path(path)
    if trajectories.n_frames == 0:
        raise ExportError("no frames to write", path=path)
    return write_text_atomic(path, trc_text(trajectories, file_name=path.name, units=units,
                                            opensim_axes=opensim_axes, subject=subject))
