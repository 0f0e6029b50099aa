"""Hook implementations of the example plugin, against the public spinemocap API only."""

from __future__ import annotations

import numpy as np

from spinemocap.api import LayoutError, LayoutPlugin, TapeLayout, hookimpl

NAME = "kinesio-7.5cm-wide"
PITCH_MM = 22.0
THREE_HOLE_X_MM = (-15.0, 0.0, 15.0)
FOUR_HOLE_X_MM = (-22.5, -7.5, 7.5, 22.5)
COLUMNS = "ABCD"  # from the subject's left (negative x) to the right


def wide_layout(rows: int | None = None) -> TapeLayout:
    """The 7.5 cm tape: rows of 3 and 4 holes alternating, 3-hole rows at both ends.

    Labels are ``R`` + two-digit row + column letter from the subject's left (``R01A``, ``R02D``).
    """
    n_rows = 9 if rows is None else rows
    if n_rows < 3 or n_rows % 2 == 0 or n_rows > 99:
        raise LayoutError(f"{NAME} needs an odd row count from 3 to 99 (3-hole rows at both ends), got {n_rows}")
    xs = [THREE_HOLE_X_MM if r % 2 == 1 else FOUR_HOLE_X_MM for r in range(1, n_rows + 1)]
    labels = tuple(f"R{r:02d}{COLUMNS[c]}" for r, row in enumerate(xs, start=1) for c in range(len(row)))
    xy_mm = np.array([(x, (r - 1) * PITCH_MM) for r, row in enumerate(xs, start=1) for x in row])
    return TapeLayout(name=NAME, labels=labels, xy_mm=xy_mm, dot_diameter_mm=10.0, tape_width_mm=75.0)


@hookimpl
def spinemocap_layouts() -> list[LayoutPlugin]:
    return [
        LayoutPlugin(
            name=NAME,
            factory=wide_layout,
            description="7.5 cm kinesiology tape, rows of 3 and 4 holes (10 mm), 22 mm pitch; 9 rows = 31 dots",
        )
    ]
