"""Tape layout JSON files (schema: ``schemas/layout.schema.json``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from spinemocap.errors import LayoutError
from spinemocap.io._files import read_text_limited, validation_message
from spinemocap.layout import LABEL_PATTERN, MAX_DOTS, TapeLayout
from spinemocap.plugin.records import LayoutPlugin

MAX_LAYOUT_BYTES = 10_000_000
_UNIT_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


class DotModel(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    label: str = Field(min_length=1, max_length=32, pattern=LABEL_PATTERN,
                       description="unique dot label, e.g. R01L: ASCII letters, digits, _ . - (what every exporter "
                                   "carries)")
    x: float = Field(description="across the tape; negative = subject's left seen from behind")
    y: float = Field(description="along the tape from the caudal end")


class LayoutModel(BaseModel):
    """A tape layout file."""

    model_config = ConfigDict(extra="forbid", strict=True, title="spinemocap tape layout")
    name: str = Field(min_length=1, max_length=100)
    units: Literal["mm", "cm", "m"] = Field(description="units of x, y, dot_diameter and tape_width")
    dot_diameter: float = Field(gt=0)
    tape_width: float = Field(gt=0)
    stretch: float = Field(default=0.25, ge=0, lt=1, description="relative skin stretch for the edge band")
    dots: list[DotModel] = Field(min_length=2, max_length=MAX_DOTS)

    def to_layout(self) -> TapeLayout:
        scale = _UNIT_TO_MM[self.units]
        return TapeLayout(
            name=self.name,
            labels=tuple(d.label for d in self.dots),
            xy_mm=np.array([[d.x * scale, d.y * scale] for d in self.dots]).reshape(-1, 2),
            dot_diameter_mm=self.dot_diameter * scale,
            tape_width_mm=self.tape_width * scale,
            stretch=self.stretch,
        )


def layout_from_json_text(text: str, *, source: str = "<layout>") -> TapeLayout:
    try:
        data = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as exc:
        raise LayoutError(f"not valid JSON: {exc}", path=source) from None
    if isinstance(data, dict) and isinstance(data.get("units"), str) and data["units"] not in _UNIT_TO_MM:
        raise LayoutError(f"unknown units {data['units']!r}; choose one of: mm, cm, m", path=source)
    try:
        model = LayoutModel.model_validate(data)
    except ValidationError as exc:
        raise LayoutError(validation_message(exc), path=source) from None
    try:
        return model.to_layout()
    except LayoutError as exc:
        raise LayoutError(exc.message, path=source) from None


def read_layout_file(path: str | Path) -> TapeLayout:
    path = Path(path)
    text = read_text_limited(path, max_bytes=MAX_LAYOUT_BYTES, error=LayoutError, kind="layout")
    return layout_from_json_text(text, source=str(path))


def layout_to_json(layout: TapeLayout) -> str:
    model = LayoutModel(
        name=layout.name, units="mm", dot_diameter=layout.dot_diameter_mm, tape_width=layout.tape_width_mm,
        stretch=layout.stretch,
        dots=[DotModel(label=lab, x=float(x), y=float(y)) for lab, (x, y) in zip(layout.labels, layout.xy_mm, strict=True)],
    )
    return model.model_dump_json(indent=2)


class LayoutSource(Protocol):
    """Where named layouts come from: ``registry.layouts`` (``get(name)`` raises for an unknown name)."""

    def get(self, name: str) -> LayoutPlugin: ...


def resolve_layout(name_or_path: str, *, rows: int | None = None, layouts: LayoutSource | None = None) -> TapeLayout:
    """A layout from a JSON file path (anything ending in .json or existing), or by plugin name
    from ``layouts`` (``registry.layouts``)."""
    if name_or_path.endswith(".json") or Path(name_or_path).is_file():
        if rows is not None:
            raise LayoutError("a row count applies to named layouts, not to layout files", path=name_or_path)
        return read_layout_file(name_or_path)
    if layouts is None:
        raise LayoutError(f"layout {name_or_path!r} is neither a layout file nor resolvable: no layout plugins "
                          "were given (pass layouts=registry.layouts)")
    record = layouts.get(name_or_path)
    layout = record.factory(rows=rows)
    if not isinstance(layout, TapeLayout):
        raise LayoutError(f"layout plugin {name_or_path!r} returned {type(layout).__name__}, not a TapeLayout")
    return layout
