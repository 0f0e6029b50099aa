"""The export configuration file (``spinemocap export TRACK --config FILE.toml``), like track's.

Keys are the command's long options with ``_`` for ``-`` (``up_axis``, ``spine_dof``, …); an option
on the command line overrides the file. Validated once here (unknown keys are errors); paths are
taken as written, relative to the current folder as on the command line. Example::

    c3d = "out/trial.c3d"
    opensim = "out/opensim"
    subject = "P01"
    filter = "butterworth:6"
    exporter = { csv-wide = "out/trial.csv" }
    levels = "T12:S1"
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from spinemocap.errors import ConfigError, UsageError


class ExportConfig(BaseModel):
    """Options of ``spinemocap export`` (a config file merged with the command line)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, title="spinemocap export configuration")
    c3d: Path | None = Field(None, description="C3D file to write")
    trc: Path | None = Field(None, description="TRC file to write")
    opensim: Path | None = Field(None, description="folder for the OpenSim model, IK and plots")
    exporter: dict[str, Path] = Field(default_factory=dict, description="exporter plugin name → output path")
    filter: str | None = Field(None, description="butterworth:CUTOFF_HZ[:ORDER]")
    frames: str | None = Field(None, description="session frames START:STOP")
    fps: float | None = Field(None, gt=0, le=1e6, description="camera frame rate when the track states none")
    units: Literal["mm", "m"] = "mm"
    status_channels: bool = True
    up_axis: str | None = Field(None, pattern=r"^[+-]?[xyz]$")
    subject: str | None = Field(None, description="subject name: SUBJECTS:NAMES and NAME: label prefixes")
    model: Path | None = Field(None, description="OpenSim: the user's model")
    levels: str | None = Field(None, description="OpenSim: levels the tape spans, e.g. T12:S1")
    reference: str | None = Field(None, description="OpenSim: reference frames START:STOP")
    spine_dof: Literal["regularised", "free", "coupled"] = "regularised"
    skin_depth: float = Field(0.07, gt=0, le=0.5, description="OpenSim: joint depth under the tape (m)")
    plots: bool = True
    s1_body: str | None = Field(None, description="OpenSim: the model body that is S1 (default: sacrum, else pelvis)")
    model_markers: bool = Field(False, description="OpenSim: use the model's own markers named like the dots")
    marker_map: Path | None = Field(None, description="OpenSim: CSV label,marker[,body] mapping dots to model markers")


def resolve_export_config(file_values: dict[str, Any], overrides: dict[str, Any], *, source: str) -> ExportConfig:
    """Merge a config file's values and the given options (None: not given) and validate them once."""
    merged = dict(file_values)
    for key, value in overrides.items():
        if value is not None:
            merged[key] = value
    try:
        return ExportConfig.model_validate(merged)
    except ValidationError as exc:
        from spinemocap.io._files import validation_message

        key = str(exc.errors()[0]["loc"][0]) if exc.errors() and exc.errors()[0]["loc"] else ""
        if overrides.get(key) is not None:  # a bad option: a usage error, named as the option
            raise UsageError(f"--{key.replace('_', '-')}: {exc.errors()[0]['msg']}") from None
        raise ConfigError(validation_message(exc), path=source) from None
