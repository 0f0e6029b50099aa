"""Named tape colours, skin tones, tape patterns and finishes (linear RGB albedo in 0..1).

Skin tones ``fitzpatrick-1`` … ``fitzpatrick-6`` span the Fitzpatrick scale from very fair (I)
to deeply pigmented (VI); ``light``, ``medium``, ``tan`` and ``dark`` are the older names. Tape
colours are those sold as kinesiology tape; ``beige`` (alias ``skin``) is the skin-like one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from spinemocap.errors import UsageError

TAPE_COLOURS: dict[str, tuple[float, float, float]] = {
    "blue": (0.10, 0.28, 0.62),
    "black": (0.05, 0.05, 0.06),
    "pink": (0.90, 0.42, 0.60),
    "beige": (0.80, 0.66, 0.52),
    "skin": (0.80, 0.66, 0.52),
    "white": (0.86, 0.86, 0.84),
    "red": (0.72, 0.08, 0.09),
    "green": (0.12, 0.52, 0.24),
}

SKIN_TONES: dict[str, tuple[float, float, float]] = {
    "light": (0.95, 0.76, 0.66),
    "medium": (0.80, 0.58, 0.45),
    "tan": (0.66, 0.46, 0.33),
    "dark": (0.45, 0.30, 0.22),
    "fitzpatrick-1": (0.97, 0.81, 0.73),
    "fitzpatrick-2": (0.93, 0.74, 0.62),
    "fitzpatrick-3": (0.82, 0.62, 0.49),
    "fitzpatrick-4": (0.68, 0.48, 0.35),
    "fitzpatrick-5": (0.47, 0.32, 0.23),
    "fitzpatrick-6": (0.26, 0.17, 0.12),
}

TAPE_PATTERNS: tuple[str, ...] = ("plain", "stripes", "camo")
"""``stripes``: diagonal stripes of a second colour, 8 mm period, half the area; ``camo``: blotches
of a second colour over ~40 % of the area (two sums of sines thresholded), as printed designs."""


@dataclass(frozen=True, slots=True)
class TapeFinish:
    """Blinn-Phong specular ``strength`` (fraction of the light) and ``shininess`` exponent."""

    name: str
    specular: float
    shininess: float


TAPE_FINISHES: dict[str, TapeFinish] = {
    "matte": TapeFinish("matte", 0.03, 40.0),
    "glossy": TapeFinish("glossy", 0.35, 90.0),
}


def tape_finish(name: str) -> TapeFinish:
    if name not in TAPE_FINISHES:
        raise UsageError(f"unknown tape finish {name!r}; choose one of: {', '.join(TAPE_FINISHES)}")
    return TAPE_FINISHES[name]


def pattern_index(name: str) -> int:
    """The shader's pattern number (0 plain)."""
    if name not in TAPE_PATTERNS:
        raise UsageError(f"unknown tape pattern {name!r}; choose one of: {', '.join(TAPE_PATTERNS)}")
    return TAPE_PATTERNS.index(name)


def parse_colour(value: str | Sequence[float], *, kind: Literal["tape", "skin"]) -> tuple[float, float, float]:
    """A named colour, ``"r,g,b"`` (0..1) or an RGB sequence → an RGB tuple."""
    table = TAPE_COLOURS if kind == "tape" else SKIN_TONES
    if isinstance(value, str):
        if value in table:
            return table[value]
        parts = value.split(",")
        if len(parts) != 3:
            raise UsageError(f"unknown {kind} colour {value!r}; choose one of: {', '.join(table)} or 'r,g,b' in 0..1")
        try:
            value = [float(p) for p in parts]
        except ValueError:
            raise UsageError(f"{kind} colour {value!r}: components must be numbers in 0..1") from None
    rgb = tuple(float(v) for v in value)
    if len(rgb) != 3 or not all(0.0 <= v <= 1.0 for v in rgb):
        raise UsageError(f"{kind} colour must be three numbers in 0..1, got {value!r}")
    return (rgb[0], rgb[1], rgb[2])
