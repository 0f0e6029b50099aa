"""C3D export with ezc3d, plus the spec-conform residual words that ezc3d does not write.

What the file holds (documented in ``docs/export.md``):

* one POINT per dot, ``POINT:LABELS`` = dot labels, ``POINT:DESCRIPTIONS`` = ``"row 3 column L"``,
  units mm (or m), ``POINT:RATE`` = the camera rate, C3D frame ``k`` (1-based) = session frame
  ``k − 1``: the header's first frame and ``TRIAL:ACTUAL_START_FIELD`` say where the range starts;
* the C3D residual convention (C3D User Guide): −1 = missing (coordinates 0), 0 = a point that was
  not measured directly (inferred from one view, from the tape model, or gap-filled), > 0 = the
  measured point's residual in mm, quantised to ``RESIDUAL_LSB_MM`` (0.1 mm) and capped at 25.5 mm;
  a measured point always has a residual of at least one step, so it never reads as "modelled";
* the exact :class:`~spinemocap.types.DotStatus` and camera count per frame as analog channels at
  the point rate (``<label>_status``, ``<label>_ncams``): data channels are unbounded, whereas C3D
  parameters cannot hold a ``(T, D)`` array (each dimension ≤ 255);
* groups ``TRIAL``, ``SUBJECTS``, ``MANUFACTURER``, ``FORCE_PLATFORM`` (none used) as a lab file has
  them, and ``SPINEMOCAP`` with the layout, rows, columns and the status code table.

The residual word: the C3D standard stores, in float files, the fourth word of a point as a float
whose integer value holds the camera mask in the high byte and the residual (÷ |POINT:SCALE|) in the
low byte. ezc3d 1.x writes and reads the two bytes the other way round (pyomeca/ezc3d#386), which a
standard reader (the ``c3d`` package, Vicon, Motion Lab Systems) reads as "residual 0". So this
writer lets ezc3d write the file, then rewrites the fourth words (and the header's scale factor,
which ezc3d leaves at −1) in place, the standard way. ezc3d still reads the points, labels, rates,
analogs and parameters of the result correctly; it misreads the residual values (and so reports
them as 0); read residuals with a standard reader, or use the status channels.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import ExportError
from spinemocap.export.axes import c3d_screen_axes
from spinemocap.export.prepare import check_layout, column_letters, present_mask
from spinemocap.io.atomic import atomic_path
from spinemocap.layout import TapeLayout
from spinemocap.types import DotStatus, Trajectories

RESIDUAL_LSB_MM = 0.1
"""Residual resolution: ``POINT:SCALE = −0.1`` (mm files) so residuals are 0.1 … 25.5 mm."""
MAX_PARAMETER_ENTRIES = 255
"""A C3D parameter dimension holds at most 255 entries: ≤ 255 points, ≤ 127 dots with status channels."""
_UNIT_PER_M = {"mm": 1000.0, "m": 1.0}


def _frame_words(value: int) -> list[int]:
    """A frame number as the two 16-bit words of ``TRIAL:ACTUAL_START_FIELD`` (low, high)."""
    return [value % 65536, value // 65536]


def residual_words(trajectories: Trajectories) -> NDArray[np.float64]:
    """The standard fourth word of every point, ``(T, D)``: −1 missing, else the residual byte.

    Measured points: ``clip(round(residual_mm / 0.1), 1, 255)`` (NaN residual → 1); other present
    points: 0; the camera mask (high byte) is 0 because the track keeps camera counts, not identities.
    """
    present = present_mask(trajectories)
    measured = present & (trajectories.status == DotStatus.MEASURED)
    steps = np.rint(np.nan_to_num(trajectories.residual_mm, nan=RESIDUAL_LSB_MM) / RESIDUAL_LSB_MM)
    byte = np.clip(steps, 1, 255)
    return np.where(~present, -1.0, np.where(measured, byte, 0.0))


def _char(values: list[str]) -> list[str]:
    return [v if v else " " for v in values]


def _build(trajectories: Trajectories, layout: TapeLayout | None, units: str, status_channels: bool,
           subject: str, prefixes: bool) -> Any:
    import ezc3d

    from spinemocap import __version__

    t, d = trajectories.status.shape
    scale = _UNIT_PER_M[units]
    present = present_mask(trajectories)
    points = np.ones((4, d, t))
    points[:3] = np.where(present[:, :, None], trajectories.positions_m * scale, np.nan).transpose(2, 1, 0)
    words = residual_words(trajectories)
    residuals = np.where(words < 0, -1.0, words * RESIDUAL_LSB_MM)[None].transpose(0, 2, 1)

    c3d = ezc3d.c3d()
    labels = list(trajectories.labels)
    point_labels = prefixed_labels(labels, subject) if prefixes else labels
    point = c3d["parameters"]["POINT"]
    point["RATE"]["value"] = [trajectories.rate_hz]
    point["LABELS"]["value"] = point_labels
    point["UNITS"]["value"] = [units]
    point["SCALE"]["value"] = [-RESIDUAL_LSB_MM * scale / 1000.0]  # residual step in file units
    if layout is not None:
        columns = column_letters(layout)
        descriptions = [f"row {r} column {c}" for r, c in zip(layout.rows, columns, strict=True)]
    else:
        descriptions = ["tape dot"] * d
    c3d.add_parameter("POINT", "DESCRIPTIONS", descriptions)
    x_screen, y_screen = c3d_screen_axes(trajectories.up_axis)
    c3d.add_parameter("POINT", "X_SCREEN", [x_screen])
    c3d.add_parameter("POINT", "Y_SCREEN", [y_screen])
    c3d["data"]["points"] = points
    c3d["data"]["meta_points"] = {"residuals": residuals, "camera_masks": np.zeros((7, d, t), dtype=bool)}

    analog = c3d["parameters"]["ANALOG"]
    if status_channels:
        names = [f"{label}_status" for label in labels] + [f"{label}_ncams" for label in labels]
        analog["RATE"]["value"] = [trajectories.rate_hz]
        analog["LABELS"]["value"] = names
        analog["UNITS"]["value"] = ["code"] * d + ["count"] * d
        analog["SCALE"]["value"] = [1.0] * (2 * d)
        analog["GEN_SCALE"]["value"] = [1.0]
        _add_int(c3d, "ANALOG", "GAIN", [0] * (2 * d))  # 0: no amplifier (digital channels)
        c3d.add_parameter("ANALOG", "DESCRIPTIONS",
                          ["spinemocap DotStatus code (SPINEMOCAP:STATUS_CODES)"] * d
                          + ["cameras that saw the dot"] * d)
        data = np.concatenate([trajectories.status.T, trajectories.n_cams.T], axis=0).astype(float)
        c3d["data"]["analogs"] = data[None]

    start = trajectories.first_frame + 1
    header_first = trajectories.first_frame if trajectories.first_frame + t <= 65535 else 0
    c3d["header"]["points"]["first_frame"] = header_first
    _add_int(c3d, "TRIAL", "ACTUAL_START_FIELD", _frame_words(start))
    _add_int(c3d, "TRIAL", "ACTUAL_END_FIELD", _frame_words(start + t - 1))
    c3d.add_parameter("TRIAL", "CAMERA_RATE", [trajectories.rate_hz])
    _add_int(c3d, "SUBJECTS", "USED", [1])
    c3d.add_parameter("SUBJECTS", "NAMES", _char([subject]))
    c3d.add_parameter("SUBJECTS", "MARKER_SETS", _char([layout.name if layout is not None else "tape"]))
    _add_int(c3d, "SUBJECTS", "IS_STATIC", [0])
    _add_int(c3d, "SUBJECTS", "USES_PREFIXES", [1 if prefixes else 0])
    c3d.add_parameter("MANUFACTURER", "COMPANY", ["spinemocap"])
    c3d.add_parameter("MANUFACTURER", "SOFTWARE", ["spinemocap"])
    c3d.add_parameter("MANUFACTURER", "VERSION_LABEL", [__version__])

    group = "SPINEMOCAP"
    c3d.add_parameter(group, "STATUS_CODES", [f"{s.value} {s.name}" for s in DotStatus])
    c3d.add_parameter(group, "FIRST_FRAME", [float(trajectories.first_frame)],
                      "session frame index of C3D frame 1")
    c3d.add_parameter(group, "UP_AXIS", [trajectories.up_axis])
    c3d.add_parameter(group, "RESIDUALS", ["-1 missing; 0 inferred or gap-filled; >0 measured (mm)"])
    if layout is not None:
        c3d.add_parameter(group, "LAYOUT", [layout.name])
        _add_int(c3d, group, "ROWS", [int(r) for r in layout.rows])
        c3d.add_parameter(group, "COLUMNS", list(column_letters(layout)))
        c3d.add_parameter(group, "TAPE_XY_MM", np.asarray(layout.xy_mm, dtype=float).T.copy())
    return c3d


def _add_int(c3d: Any, group: str, name: str, values: list[int]) -> None:
    """Add an INTEGER parameter (ezc3d's ``add_parameter`` turns integer lists into floats)."""
    from ezc3d import ezc3d as swig

    c3d.add_parameter(group, name, [float(v) for v in values])
    c3d["parameters"][group][name]["type"] = swig.INT
    c3d["parameters"][group][name]["value"] = np.asarray(values, dtype=int)


def patch_residual_words(path: Path, words: NDArray[np.float64], n_analog_per_frame: int,
                         point_scale: float) -> None:
    """Rewrite the fourth word of each point (the standard way) and the header's scale factor.

    ``words (T, D)`` as from :func:`residual_words`; ``point_scale`` is ``POINT:SCALE`` (negative:
    float data). The file must be an Intel float C3D as ezc3d writes it (header word 9 = first data
    block; per frame ``4·D`` point floats, then the analog samples).
    """
    raw = bytearray(path.read_bytes())
    if len(raw) < 512 or raw[1] != 0x50:
        raise ExportError("ezc3d wrote an unexpected header (no C3D key 0x50)", path=path)
    processor = raw[(raw[0] - 1) * 512 + 3]
    if processor != 84:  # 84 = Intel
        raise ExportError(f"expected an Intel C3D from ezc3d, got processor type {processor}", path=path)
    t, d = words.shape
    data_start = (struct.unpack_from("<H", raw, 16)[0] - 1) * 512
    stride = 4 * d + n_analog_per_frame
    frames = np.frombuffer(raw, dtype="<f4", count=t * stride, offset=data_start).reshape(t, stride).copy()
    frames[:, 3:4 * d:4] = words.astype(np.float32)
    raw[data_start:data_start + frames.nbytes] = frames.tobytes()
    raw[12:16] = struct.pack("<f", point_scale)  # header words 7-8: the scale factor
    path.write_bytes(bytes(raw))


def check_subject(subject: str) -> str:
    """A subject name as a C3D/TRC label prefix: 1–64 printable ASCII characters, no ``:``."""
    if not subject or len(subject) > 64 or not subject.isascii() or not subject.isprintable() or ":" in subject \
            or subject != subject.strip():
        raise ExportError(f"subject name {subject!r}: use 1 to 64 printable ASCII characters without ':' or "
                          "leading/trailing spaces")
    return subject


def prefixed_labels(labels: list[str] | tuple[str, ...], subject: str) -> list[str]:
    """``NAME:label`` for every label, as Vicon Nexus writes a subject's markers."""
    return [f"{check_subject(subject)}:{label}" for label in labels]


def write_c3d(trajectories: Trajectories, path: str | Path, *, layout: TapeLayout | None = None,
              units: Literal["mm", "m"] = "mm", status_channels: bool = True, subject: str = "",
              prefixes: bool | None = None) -> Path:
    """Write ``trajectories`` to a C3D file (atomically).

    Parameters
    ----------
    trajectories : Trajectories
        Positions in world metres; written in the world frame (no rotation), in ``units``.
    path : path
        Target ``.c3d`` file.
    layout : TapeLayout, optional
        Gives rows and columns for ``POINT:DESCRIPTIONS`` and the ``SPINEMOCAP`` group.
    units : "mm" or "m"
    status_channels : bool
        Write ``<label>_status`` and ``<label>_ncams`` analog channels (default True).
    subject : str
        ``SUBJECTS:NAMES`` (empty: no name).
    prefixes : bool, optional
        Write point labels as ``SUBJECT:label`` and ``SUBJECTS:USES_PREFIXES = 1``, as Vicon Nexus
        does (default: when a subject is named). Analog channel names stay unprefixed.

    Returns
    -------
    Path of the file written.
    """
    path = Path(path)
    if units not in _UNIT_PER_M:
        raise ExportError(f"C3D units must be 'mm' or 'm', got {units!r}")
    if layout is not None:
        check_layout(trajectories, layout)
    if trajectories.n_frames == 0:
        raise ExportError("no frames to write", path=path)
    d = len(trajectories.labels)
    if d > MAX_PARAMETER_ENTRIES:
        raise ExportError(f"{d} dots: a C3D file written by ezc3d holds at most {MAX_PARAMETER_ENTRIES} points "
                          "(one parameter dimension)", path=path)
    if status_channels and 2 * d > MAX_PARAMETER_ENTRIES:
        raise ExportError(f"{d} dots need {2 * d} status channels, more than the {MAX_PARAMETER_ENTRIES} a C3D "
                          "parameter can label; export without status channels (--no-status-channels)", path=path)
    if subject:
        check_subject(subject)
    use_prefixes = bool(subject) if prefixes is None else prefixes
    if use_prefixes and not subject:
        raise ExportError("label prefixes need a subject name", path=path)
    c3d = _build(trajectories, layout, units, status_channels, subject, use_prefixes)
    n_analog = 2 * len(trajectories.labels) if status_channels else 0
    with atomic_path(path) as tmp:
        ezc3d_path = tmp.with_name(tmp.name + ".c3d")
        try:
            c3d.write(str(ezc3d_path))
            patch_residual_words(ezc3d_path, residual_words(trajectories), n_analog,
                                 -RESIDUAL_LSB_MM * _UNIT_PER_M[units] / 1000.0)
            os.replace(ezc3d_path, tmp)
        finally:
            if ezc3d_path.exists():
                ezc3d_path.unlink()
    return path
