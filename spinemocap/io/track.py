"""The track file: labelled 3D dot trajectories with everything they were made with.

A track is one NumPy ``.npz`` archive (written atomically) holding

=================  ===========  ==========================================================
entry              shape/dtype  meaning
=================  ===========  ==========================================================
``meta``           uint8 bytes  UTF-8 JSON, schema ``schemas/track.schema.json`` (below)
``frames``         (T,) int64   session frame index of each row
``positions_m``    (T, D, 3)    world positions in metres, NaN where missing
``status``         (T, D) int8  :class:`spinemocap.types.DotStatus`
``n_cams``         (T, D) int16 cameras whose blob supports the dot
``residual_px``    (T, D)       mean reprojection residual to supporting blobs (NaN: none)
``residual_mm``    (T, D)       the same residual back-projected to millimetres at the dot
=================  ===========  ==========================================================

``meta`` holds the format name and version, the session path, the frame rate, the up axis, the
layout (as layout JSON), the calibration (as Anipose TOML text), the resolved configuration, and
per frame its state (``ok`` or ``failed``), the failure reason and the stage diagnostics/timings.
A track made with ``--refine-calibration`` also holds ``refinement``: the calibration before
refinement and the refinement's report (``calibration`` is then the refined one); tracks without it
are written exactly as before.
Read it back with :func:`read_track`.

Versions: **1** has a frame rate (``rate_hz`` > 0); **2** differs only in that ``rate_hz`` may be
``null`` — the session (an image folder) stated no rate and none was given. A track with a rate is
still written as version 1, byte for byte as before, so existing readers read every track they
could; a version-2 track is refused by them with a clear "version" message instead of a guessed
rate. Give the rate where it matters (``export --fps``, a temporal filter in ``track``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from spinemocap.errors import TrackFileError, UsageError
from spinemocap.geometry import Rig
from spinemocap.io._files import (
    NpzReader,
    array_bytes_bound,
    float_array,
    integer_array,
    read_bytes_limited,
)
from spinemocap.io.anipose_toml import rig_from_toml
from spinemocap.io.atomic import atomic_path
from spinemocap.io.layout_file import layout_from_json_text, layout_to_json
from spinemocap.layout import TapeLayout
from spinemocap.types import Trajectories

FORMAT_NAME: Literal["spinemocap-track"] = "spinemocap-track"
FORMAT_VERSION = 2
"""Newest version read; :data:`RATELESS_VERSION` is written only when the rate is unknown."""
RATED_VERSION = 1
RATELESS_VERSION = 2
MAX_TRACK_BYTES = 20_000_000_000


class FrameRecord(BaseModel):
    model_config = ConfigDict(extra="forbid")
    frame: int = Field(ge=0, description="session frame index")
    state: Literal["ok", "failed"]
    reason: str = Field(default="", description="why the frame failed (empty when ok)")
    diagnostics: dict[str, Any] = Field(default_factory=dict, description="stage counts, LP status, energies")
    timings_s: dict[str, float] = Field(default_factory=dict, description="seconds per stage")


class CalibrationRefinement(BaseModel):
    """How the track's calibration was refined from the tape, and the calibration before."""

    model_config = ConfigDict(extra="forbid")
    original_calibration_toml: str = Field(description="the calibration before refinement, as Anipose/Pose2Sim TOML")
    summary: dict[str, Any] = Field(description="frames, points and observations used; per camera the "
                                    "reprojection error before and after (px) and how far it moved")


class TrackMeta(BaseModel):
    """Metadata of a spinemocap track file (the ``meta`` entry of the archive)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, title="spinemocap track metadata")
    format: Literal["spinemocap-track"] = FORMAT_NAME
    version: int = Field(RATED_VERSION, ge=1, le=FORMAT_VERSION,
                         description="1: rate_hz known; 2: rate_hz may be null (unknown)")
    spinemocap_version: str
    session: str = Field(description="the session folder tracked")
    rate_hz: float | None = Field(gt=0, le=1e6, description="camera frame rate; null (version 2 only): unknown")
    up_axis: str = Field(default="z", pattern=r"^-?[xyz]$")
    labels: list[str]
    layout_json: str = Field(description="the layout, as a layout JSON document")
    calibration_toml: str = Field(description="the calibration, as Anipose/Pose2Sim TOML")
    config: dict[str, Any] = Field(description="the resolved configuration the track was made with")
    frames: list[FrameRecord]
    refinement: CalibrationRefinement | None = Field(
        None, description="present when the calibration was refined from the tape (track --refine-calibration); "
                          "calibration_toml is then the refined calibration")

    @model_validator(mode="after")
    def _rate_and_version(self) -> TrackMeta:
        if self.rate_hz is None and self.version < RATELESS_VERSION:
            raise ValueError(f"rate_hz is null, which needs version {RATELESS_VERSION} (version {self.version})")
        return self


@dataclass(frozen=True, slots=True, eq=False)
class Track:
    """A track read back from disk (or about to be written)."""

    meta: TrackMeta
    frames: NDArray[np.int64]
    positions_m: NDArray[np.float64]
    status: NDArray[np.int8]
    n_cams: NDArray[np.int16]
    residual_px: NDArray[np.float64]
    residual_mm: NDArray[np.float64]

    @property
    def layout(self) -> TapeLayout:
        return layout_from_json_text(self.meta.layout_json, source="track layout")

    @property
    def rig(self) -> Rig:
        return rig_from_toml(self.meta.calibration_toml, path="track calibration")

    @property
    def original_rig(self) -> Rig | None:
        """The calibration before refinement (None unless the track was made with --refine-calibration)."""
        if self.meta.refinement is None:
            return None
        return rig_from_toml(self.meta.refinement.original_calibration_toml, path="track original calibration")

    @property
    def trajectories(self) -> Trajectories:
        """The rows of the track as exporter input (rate = camera rate ÷ frame step).

        A :class:`~spinemocap.errors.UsageError` if the track has no rate: use
        :meth:`trajectories_at`."""
        return self.trajectories_at(None)

    def trajectories_at(self, rate_hz: float | None) -> Trajectories:
        """The rows as exporter input at camera rate ``rate_hz`` (None: the track's own rate).

        A given rate overrides the track's; a track without a rate needs one (a
        :class:`~spinemocap.errors.UsageError` that says to give ``--fps``)."""
        rate = rate_hz if rate_hz is not None else self.meta.rate_hz
        if rate is None:
            raise UsageError("the track states no frame rate (its session had none); give it with --fps")
        step = int(np.min(np.diff(self.frames))) if len(self.frames) > 1 else 1
        return Trajectories(
            labels=tuple(self.meta.labels),
            positions_m=self.positions_m,
            status=self.status,
            n_cams=self.n_cams,
            residual_mm=self.residual_mm,
            rate_hz=rate / max(step, 1),
            first_frame=int(self.frames[0]) if len(self.frames) else 0,
            up_axis=self.meta.up_axis,
        )

    @property
    def failed_frames(self) -> list[FrameRecord]:
        return [f for f in self.meta.frames if f.state == "failed"]


def make_meta(*, session: str | Path, rate_hz: float | None, up_axis: str, layout: TapeLayout, rig: Rig,
              config: dict[str, Any], frames: list[FrameRecord]) -> TrackMeta:
    from spinemocap import __version__
    from spinemocap.io.calibration import rig_to_toml

    return TrackMeta(
        spinemocap_version=__version__, version=RATED_VERSION if rate_hz is not None else RATELESS_VERSION,
        session=str(session), rate_hz=rate_hz, up_axis=up_axis,
        labels=list(layout.labels), layout_json=layout_to_json(layout), calibration_toml=rig_to_toml(rig),
        config=config, frames=frames,
    )


def write_track(path: str | Path, track: Track) -> Path:
    """Write ``track`` atomically (the old file, if any, stays until the new one is complete)."""
    t, d = track.status.shape
    if track.positions_m.shape != (t, d, 3) or len(track.frames) != t or len(track.meta.frames) != t:
        raise ValueError("track arrays and frame records disagree in shape")
    # without a refinement the meta is what format 1 always was (readers before the field read it)
    exclude = {"refinement"} if track.meta.refinement is None else None
    meta = np.frombuffer(track.meta.model_dump_json(exclude=exclude).encode("utf-8"), dtype=np.uint8)
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        np.savez_compressed(
            handle, meta=meta, frames=track.frames.astype(np.int64), positions_m=track.positions_m.astype(np.float64),
            status=track.status.astype(np.int8), n_cams=track.n_cams.astype(np.int16),
            residual_px=track.residual_px.astype(np.float64), residual_mm=track.residual_mm.astype(np.float64),
        )
    return Path(path)


MAX_META_BYTES = 1_000_000_000
"""Largest ``meta`` entry read (per-frame records of ~10⁶ frames)."""
_FLOAT_ARRAYS = ("positions_m", "residual_px", "residual_mm")


def read_track(path: str | Path) -> Track:
    """Read and validate a track file; any problem is a :class:`TrackFileError` naming the file.

    Only the known entries are decompressed, each bounded by the size its shape allows; values are
    checked (frames increasing whole numbers matching the per-frame records, status codes of
    :class:`~spinemocap.types.DotStatus`, camera counts ≥ 0, no infinite coordinates, a finite
    frame rate, a layout whose labels are the track's).
    """
    from spinemocap.errors import LayoutError
    from spinemocap.types import DotStatus

    path = Path(path)
    raw = read_bytes_limited(path, max_bytes=MAX_TRACK_BYTES, error=TrackFileError, kind="track")
    archive = NpzReader(raw, path=path, error=TrackFileError, kind="track")
    meta = archive.meta(TrackMeta, max_bytes=MAX_META_BYTES)
    t, d = len(meta.frames), len(meta.labels)
    shapes = {"frames": (t,), "positions_m": (t, d, 3), "status": (t, d), "n_cams": (t, d), "residual_px": (t, d),
              "residual_mm": (t, d)}
    loaded: dict[str, np.ndarray] = {}
    for name, want in shapes.items():
        array = archive.array(name, max_bytes=array_bytes_bound(want))
        if array.shape != want:
            raise TrackFileError(f"array {name!r} has shape {array.shape}, expected {want} (from meta: {t} frames, "
                                 f"{d} labels)", path=path)
        loaded[name] = array
    frames = integer_array(loaded["frames"], "frames", path=path, error=TrackFileError, dtype=np.int64, low=0)
    if t > 1 and (np.diff(frames) <= 0).any():
        raise TrackFileError("array 'frames' must be strictly increasing", path=path)
    if [r.frame for r in meta.frames] != frames.tolist():
        raise TrackFileError("meta.frames do not list the frames of array 'frames'", path=path)
    arrays: dict[str, np.ndarray] = {
        "frames": frames,
        "status": integer_array(loaded["status"], "status", path=path, error=TrackFileError, dtype=np.int8, low=0,
                                high=len(DotStatus) - 1),
        "n_cams": integer_array(loaded["n_cams"], "n_cams", path=path, error=TrackFileError, dtype=np.int16, low=0),
    }
    for name in _FLOAT_ARRAYS:
        arrays[name] = float_array(loaded[name], name, path=path, error=TrackFileError,
                                   non_negative=name != "positions_m")
    try:
        layout = layout_from_json_text(meta.layout_json, source="meta.layout_json")
    except LayoutError as exc:
        raise TrackFileError(str(exc), path=path) from None
    if list(layout.labels) != meta.labels:
        raise TrackFileError("meta.labels differ from the labels of meta.layout_json", path=path)
    return Track(meta=meta, **arrays)
