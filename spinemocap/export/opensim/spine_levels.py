"""Vertebral levels: names, nominal sizes, ranges of motion, and recognising them in model names.

Pure data and string handling (no OpenSim import). Levels run caudal → cranial:
``S1, L5 … L1, T12 … T1``.

Nominal centre-to-centre distances between adjacent vertebrae (mm, adult): half a vertebral body
+ disc + half the next body, rounded from typical body heights (lumbar ≈ 27 mm, lower thoracic
≈ 22 mm, upper thoracic ≈ 15 mm) and disc heights (lumbar ≈ 11 mm, thoracic ≈ 5 mm). Only their
*ratios* matter: the generated model scales them to the tracked tape.

Representative segmental ranges of motion (degrees; White & Panjabi, *Clinical Biomechanics of the
Spine*, 2nd ed., 1990, table 2-6): flexion + extension, lateral bending to one side, axial
rotation to one side. They set coordinate ranges and the coupling ratios of ``spine_dof="coupled"``.
"""

from __future__ import annotations

import re

from spinemocap.errors import ExportError, UsageError

LEVELS: tuple[str, ...] = ("S1", "L5", "L4", "L3", "L2", "L1",
                           "T12", "T11", "T10", "T9", "T8", "T7", "T6", "T5", "T4", "T3", "T2", "T1")
"""All supported vertebral levels, caudal first."""

PITCH_MM: dict[str, float] = {
    # distance from the level below to this level (key = the upper level)
    "L5": 38.0, "L4": 38.0, "L3": 37.0, "L2": 36.0, "L1": 35.0,
    "T12": 33.0, "T11": 31.0, "T10": 29.0, "T9": 27.0, "T8": 26.0, "T7": 25.0, "T6": 24.0,
    "T5": 23.0, "T4": 22.0, "T3": 21.0, "T2": 20.0, "T1": 20.0,
}
"""Nominal centre-to-centre distance (mm) from the level below to the key level."""

ROM_DEG: dict[str, tuple[float, float, float]] = {
    # key = upper level of the joint: (flexion+extension, lateral bending one side, axial rotation one side)
    "L5": (17.0, 3.0, 1.0), "L4": (16.0, 6.0, 2.0), "L3": (15.0, 8.0, 2.0), "L2": (14.0, 6.0, 2.0),
    "L1": (12.0, 6.0, 2.0), "T12": (12.0, 8.0, 2.0), "T11": (12.0, 9.0, 2.0), "T10": (9.0, 7.0, 2.0),
    "T9": (6.0, 6.0, 4.0), "T8": (6.0, 6.0, 6.0), "T7": (6.0, 6.0, 8.0), "T6": (5.0, 6.0, 8.0),
    "T5": (4.0, 6.0, 8.0), "T4": (4.0, 6.0, 8.0), "T3": (4.0, 5.0, 8.0), "T2": (4.0, 6.0, 8.0),
    "T1": (4.0, 5.0, 9.0),
}
"""Segmental range of motion of the joint below the key level (degrees)."""

BODY_NAMES: dict[str, str] = {"S1": "sacrum", **{f"L{i}": f"lumbar{i}" for i in range(1, 6)},
                              **{f"T{i}": f"thoracic{i}" for i in range(1, 13)}}
"""Body names of the generated model (the Bruno et al. thoracolumbar naming)."""

_LEVEL = re.compile(r"^(S1|L[1-5]|T(?:1[0-2]|[1-9]))$")


def normalise_level(text: str) -> str:
    level = text.strip().upper()
    if not _LEVEL.match(level):
        raise UsageError(f"unknown vertebral level {text!r}; use one of {', '.join(LEVELS)}")
    return level


def parse_levels(text: str) -> tuple[str, ...]:
    """``"T10:S1"`` (either order) → ``("S1", "L5", …, "T10")``, caudal first."""
    parts = text.split(":")
    if len(parts) != 2:
        raise UsageError(f"--levels must look like T10:S1 (the levels the tape spans), got {text!r}")
    a, b = (LEVELS.index(normalise_level(p)) for p in parts)
    lo, hi = min(a, b), max(a, b)
    if hi - lo < 1:
        raise UsageError(f"--levels {text!r} must span at least two levels")
    return LEVELS[lo:hi + 1]


def joint_name(lower: str, upper: str) -> str:
    """Intervertebral joint ``<upper>_<lower>`` (e.g. ``L5_S1``): its coordinates are ``…_FE/_LB/_AR``."""
    return f"{upper}_{lower}"


def default_levels(tape_length_mm: float, lowest: str = "S1") -> tuple[str, ...]:
    """Levels from ``lowest`` up whose nominal length is closest to the tape length (≥ 2 levels)."""
    start = LEVELS.index(normalise_level(lowest))
    best, best_err = start + 1, float("inf")
    length = 0.0
    for top in range(start + 1, len(LEVELS)):
        length += PITCH_MM[LEVELS[top]]
        err = abs(length - tape_length_mm)
        if err < best_err:
            best, best_err = top, err
    return LEVELS[start:best + 1]


# --- recognising vertebrae in other people's models ----------------------------------------------
_BODY_PATTERNS: tuple[tuple[re.Pattern[str], str], ...] = (
    (re.compile(r"^(sacrum|sacral|s1)$", re.I), "S"),
    (re.compile(r"^(?:lumbar|lumb|l)_?([1-5])$", re.I), "L"),
    (re.compile(r"^(?:thoracic|thorax|thor|t)_?(1[0-2]|[1-9])$", re.I), "T"),
)
_TORSO = re.compile(r"^(torso|thorax|trunk|thoracic)$", re.I)


def level_of_body(name: str) -> str | None:
    """The vertebral level a body name denotes (``lumbar5`` → ``L5``, ``sacrum`` → ``S1``), or None."""
    for pattern, kind in _BODY_PATTERNS:
        match = pattern.match(name)
        if match:
            return "S1" if kind == "S" else f"{kind}{int(match.group(1))}"
    return None


def is_torso(name: str) -> bool:
    """Whether a body name denotes a lumped thorax (holding the thoracic levels above the last vertebra)."""
    return bool(_TORSO.match(name))


_MOTION_PATTERNS: tuple[tuple[re.Pattern[str], str], ...] = (
    (re.compile(r"(_FE$|flex|extension)", re.I), "FE"),
    (re.compile(r"(_LB$|lat_?bend|lateral)", re.I), "LB"),
    (re.compile(r"(_AR$|axial|rotation)", re.I), "AR"),
)


def motion_of_coordinate(name: str) -> str | None:
    """``FE``/``LB``/``AR`` for spine coordinate names of both styles in the wild, else None.

    Bruno style ``L5_S1_FE``; Christophy/Raabe style ``L4_L5_LB``, ``flex_extension``,
    ``lat_bending``, ``axial_rotation``; Pose2Sim ``L5_S1_Flex_Ext``, ``L5_S1_Lat_Bending``,
    ``L5_S1_axial_rotation``.
    """
    for pattern, motion in _MOTION_PATTERNS:
        if pattern.search(name):
            return motion
    return None


def check_levels(levels: tuple[str, ...]) -> tuple[str, ...]:
    """Levels must be consecutive, caudal first."""
    if len(levels) < 2:
        raise ExportError("the tape must span at least two vertebral levels")
    start = LEVELS.index(levels[0])
    if tuple(levels) != LEVELS[start:start + len(levels)]:
        raise ExportError(f"levels must be consecutive, caudal first: {levels}")
    return tuple(levels)
