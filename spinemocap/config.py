"""The tracking configuration: one validated model, from a TOML file and command-line overrides.

Validated once here; past this boundary stages get frozen parameter values, never this dict.
Schema: ``schemas/config.schema.json``. Example::

    layout = "kinesio-5cm"
    rows = 9
    tape_detector = "classical"
    solver = "highs"
    mrf = "fast"
    temporal = true
    [frames]
    start = 0
    stop = 100
    [solver_options]
    time_limit_s = 1.0
"""

from __future__ import annotations

import logging
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from spinemocap.errors import ConfigError
from spinemocap.io._files import read_text_limited, validation_message

log = logging.getLogger(__name__)

MAX_CONFIG_BYTES = 1_000_000
MAX_RATE_HZ = 1e6
"""Largest frame rate accepted anywhere (option, config, calibration metadata, track file)."""


class FrameRange(BaseModel):
    model_config = ConfigDict(extra="forbid")
    start: int = Field(0, ge=0)
    stop: int | None = Field(None, ge=1, description="exclusive; default: the session's last frame + 1")
    step: int = Field(1, ge=1)

    @model_validator(mode="after")
    def _ordered(self) -> FrameRange:
        if self.stop is not None and self.stop <= self.start:
            raise ValueError(f"frames: stop ({self.stop}) must be greater than start ({self.start})")
        return self

    def indices(self, n_frames: int) -> range:
        stop = n_frames if self.stop is None else min(self.stop, n_frames)
        return range(self.start, stop, self.step)

    @classmethod
    def parse(cls, text: str) -> FrameRange:
        """``START:STOP[:STEP]`` (either end may be empty), or a single frame ``N``."""
        parts = text.split(":")
        try:
            if len(parts) == 1:
                n = int(parts[0])
                return cls(start=n, stop=n + 1)
            if len(parts) not in (2, 3):
                raise ValueError
            start = int(parts[0]) if parts[0] else 0
            stop = int(parts[1]) if parts[1] else None
            step = int(parts[2]) if len(parts) == 3 and parts[2] else 1
            return cls(start=start, stop=stop, step=step)
        except (ValueError, ValidationError):
            raise ConfigError(f"frames {text!r}: expected START:STOP[:STEP] with whole numbers, stop > start") from None


class FilterConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    kind: Literal["butterworth"] = "butterworth"
    cutoff_hz: float = Field(gt=0, description="−3 dB cut-off; must stay below the Nyquist frequency (checked "
                             "against the session's frame rate before any frame is tracked)")
    order: int = Field(4, ge=2, le=8, multiple_of=2, description="order of the combined zero-lag filter (even)")


class SpeedConfig(BaseModel):
    """Shortcuts and overlaps that make tracking faster (docs/tracking.md#speed).

    ``roi`` and ``skip_lp`` use the previous frame, so they run in temporal mode only; the ``paper``
    method turns them off. ``grey_on_demand`` and ``reader_thread`` change no result.
    """

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    roi: bool = Field(True, description="detect each camera's tape inside the region predicted from the "
                      "previous frames (full image on a miss, at chunk starts and every roi_refresh_frames)")
    roi_margin: float = Field(0.35, ge=0.0, le=10.0, description="the predicted region: the previous tape box "
                              "moved by its last motion and grown by this share of its size on each side")
    roi_margin_px: int = Field(48, ge=0, le=10_000, description="… and by at least this many pixels")
    roi_refresh_frames: int = Field(25, ge=1, le=100_000, description="a full-image detection every this many "
                                    "frames (a second piece of tape, or one that came back, is found)")
    roi_absent_frames: int = Field(5, ge=1, le=100_000, description="a camera that saw no tape searches its "
                                   "whole image every this many frames (no tape reported in between)")
    skip_lp: bool = Field(True, description="when the previous frame's labelled dots, moved by their last "
                          "motion, explain the new candidate points, select the edges from them without the LP")
    skip_lp_recheck_frames: int = Field(10, ge=1, le=100_000,
                                        description="the LP runs at least every this many frames")
    grey_on_demand: bool = Field(True, description="convert to grey only the crops the fit reads")
    reader_thread: bool = Field(True, description="decode the next frame-set in a thread while this one is "
                                "tracked")


class TrackConfig(BaseModel):
    """Every option of ``spinemocap track``."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, title="spinemocap track configuration")
    method: str | None = Field(None, description="named method preset (spinemocap methods: default, paper): its "
                               "options are the base that the config file and the command line override")
    layout: str = Field("kinesio-5cm", description="layout plugin name or layout JSON file")
    rows: int | None = Field(None, ge=2, le=999, description="row count for named layouts")
    tape_detector: str = "classical"
    tape_detector_options: dict[str, Any] = Field(default_factory=dict)
    tape_detector_fallback: str | None = Field(
        None, description="tape detector used instead when tape_detector_options names no weights file (one "
        "warning says so); e.g. classical for a learned detector without weights of your own")
    learn_tape_colour: bool = Field(True, description="before tracking, learn the tape detector's colour model "
                                    "from a few frames of every camera (detectors with a learn() method)")
    learn_frames: int = Field(3, ge=1, le=100, description="frames, evenly spaced over the range, to learn from")
    dot_detector: str = "centroid"
    dot_detector_options: dict[str, Any] = Field(default_factory=dict)
    solver: str = "highs"
    solver_options: dict[str, Any] = Field(default_factory=dict, description="e.g. time_limit_s, mip_gap")
    mrf: str = "fast"
    mrf_options: dict[str, Any] = Field(default_factory=dict)
    candidate_options: dict[str, Any] = Field(default_factory=dict, description="triangulation/merging thresholds")
    edge_options: dict[str, Any] = Field(default_factory=dict, description="edge-selection LP parameters")
    frames: FrameRange = Field(default_factory=FrameRange)
    cameras: list[str] | None = Field(None, description="subset of calibrated cameras (default: all)")
    trim: bool = Field(False, description="trim cameras to the shortest frame count instead of failing")
    translation_unit: Literal["m", "mm"] = Field("m", description="unit of the calibration's translations")
    check_tape_scale: bool = Field(True, description="before tracking, measure the tape in a few frames with the "
                                   "calibration and fail when its size is implausible (a unit error)")
    calibration: str | None = Field(None, description="calibration file to use instead of SESSION/calibration.toml "
                                    "(e.g. one refined by calibrate refine)")
    fps: float | None = Field(None, gt=0, le=MAX_RATE_HZ, description="frame rate when the session does not state one")
    up_axis: str = Field("z", pattern=r"^-?[xyz]$")
    temporal: bool = Field(True, description="warm start from the previous frame; per-frame mode when false")
    backward_refit: bool = Field(True, description="temporal mode: a frame fitted from a template search or "
                                 "whose fit failed is fitted again with the previous and the next frame's fit "
                                 "forced as the template; the lowest MRF2 energy wins")
    chunk_frames: int = Field(50, ge=1, le=100_000,
                              description="frames per work unit; warm starts restart at chunk boundaries")
    max_gap_frames: int = Field(10, ge=0, description="fill gaps up to this many frames (temporal mode)")
    filter: FilterConfig | None = None
    speed: SpeedConfig = Field(default_factory=SpeedConfig)
    jobs: int = Field(1, ge=1, le=512)
    executor: Literal["local", "dask"] = "local"
    scheduler: str | None = Field(None, description="Dask scheduler address for executor = dask")

    @model_validator(mode="after")
    def _distinct_cameras(self) -> TrackConfig:
        if self.cameras is not None:
            if not self.cameras:
                raise ValueError("cameras: give at least one camera name")
            seen: set[str] = set()
            for name in self.cameras:
                if name in seen:
                    raise ValueError(f"cameras: {name!r} is named twice")
                seen.add(name)
        return self


def load_config_text(text: str, *, source: str = "<config>") -> dict[str, Any]:
    try:
        data = tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise ConfigError(f"not valid TOML: {exc}", path=source) from None
    return data


def read_config_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    text = read_text_limited(path, max_bytes=MAX_CONFIG_BYTES, error=ConfigError, kind="config")
    return load_config_text(text, source=str(path))


def resolve_config(file_values: dict[str, Any] | None = None, overrides: dict[str, Any] | None = None,
                   *, source: str = "<config>") -> TrackConfig:
    """Merge a method preset, file values and command-line overrides (later wins; None means "not given").

    Without a ``method`` the overrides replace the file's values key by key. With one (in the file
    or the overrides), the preset's values (:mod:`spinemocap.methods`) are the base and the file
    and the overrides are merged over it table by table, so ``[edge_options] point_cost = 1`` over
    a preset changes that one option. Then, if ``tape_detector_fallback`` is set and no weights
    file is given to the tape detector, the fallback detector (with its default options) replaces
    it, and one warning says so.
    """
    from spinemocap.methods import merge_layers, method_values

    merged: dict[str, Any] = dict(file_values or {})
    for key, value in (overrides or {}).items():
        if value is not None:
            merged[key] = value
    method = merged.get("method")
    if isinstance(method, str):
        merged = merge_layers(method_values(method), file_values or {}, overrides or {})
    try:
        config = TrackConfig.model_validate(merged)
    except ValidationError as exc:
        raise ConfigError(validation_message(exc), path=source) from None
    return apply_detector_fallback(config)


def apply_detector_fallback(config: TrackConfig) -> TrackConfig:
    """``config`` with ``tape_detector_fallback`` in place of a tape detector given no weights file."""
    fallback = config.tape_detector_fallback
    if fallback is None or fallback == config.tape_detector or config.tape_detector_options.get("weights"):
        return config
    what = f"method {config.method!r}: " if config.method else ""
    log.warning("%sthe %s tape detector was given no weights file (--weights FILE): the %s detector runs "
                "instead (tape_detector_fallback)", what, config.tape_detector, fallback)
    return config.model_copy(update={"tape_detector": fallback, "tape_detector_options": {}})
