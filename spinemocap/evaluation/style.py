"""The report's one colour scheme: a colour and a name per dot status, used by every overlay, plot and legend.

Colours from the Okabe–Ito palette (distinguishable with the common colour-vision deficiencies).
OpenCV draws in BGR, matplotlib takes ``#rrggbb``, the HTML report the same hex; all come from here.
"""

from __future__ import annotations

from dataclasses import dataclass

from spinemocap.types import DotStatus


@dataclass(frozen=True, slots=True)
class StatusStyle:
    """How one :class:`~spinemocap.types.DotStatus` is shown."""

    status: DotStatus
    name: str
    """Short name in legends and tables."""
    description: str
    """What the status means, for the report's legend."""
    rgb: tuple[int, int, int]

    @property
    def hex(self) -> str:
        return "#{:02x}{:02x}{:02x}".format(*self.rgb)

    @property
    def bgr(self) -> tuple[int, int, int]:
        return self.rgb[2], self.rgb[1], self.rgb[0]


STATUS_STYLES: dict[DotStatus, StatusStyle] = {
    style.status: style
    for style in (
        StatusStyle(DotStatus.MEASURED, "measured", "seen by two or more cameras", (0, 158, 115)),
        StatusStyle(DotStatus.INFERRED_ONE_VIEW, "one view", "seen by one camera, depth from the tape model",
                    (230, 159, 0)),
        StatusStyle(DotStatus.INFERRED_MODEL, "model only", "seen by no camera, placed by the tape model",
                    (213, 94, 0)),
        StatusStyle(DotStatus.GAP_FILLED, "gap-filled", "filled in time from neighbouring frames", (0, 114, 178)),
        StatusStyle(DotStatus.MISSING, "missing", "no estimate", (170, 170, 170)),
    )
}
"""Every status, in the order legends list them (missing last)."""
