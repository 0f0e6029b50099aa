"""One camera's overlay: the image with the track's dots reprojected, coloured by status and labelled.

The tape is often small in the image (holes a few pixels apart at 612×400), where labels would
cover each other; then the overlay gets a zoomed panel of the tape beside the frame, at the frame's
height, and the labels go there. Each label sits outside its dot, away from the tape's centre line
(side holes) or towards the next row (centre holes); the circles carry the status colour, the labels are white.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.evaluation.style import STATUS_STYLES
from spinemocap.layout import TapeLayout
from spinemocap.types import DotStatus

LABEL_SPACING_PX = 30.0
"""Wanted distance between neighbouring dots where labels are drawn (the zoom makes it so)."""
MIN_ZOOM = 1.6
"""Below this zoom the labels go on the frame itself, without a panel."""
MAX_ZOOM = 8.0
EDGE_BGR = (200, 200, 200)


def text(canvas: NDArray[np.uint8], label: str, origin: tuple[int, int], size: float,
         colour: tuple[int, int, int], thickness: int = 1) -> None:
    """Text with a dark outline, readable on bright and dark images (``origin``: bottom-left)."""
    cv2.putText(canvas, label, origin, cv2.FONT_HERSHEY_SIMPLEX, size, (0, 0, 0), thickness + 2, cv2.LINE_AA)
    cv2.putText(canvas, label, origin, cv2.FONT_HERSHEY_SIMPLEX, size, colour, thickness, cv2.LINE_AA)


def _label_directions(px: NDArray[np.float64], layout: TapeLayout, shown: NDArray[np.bool_]) -> NDArray[np.float64]:
    """(D, 2) unit image directions in which to put each dot's label."""
    rows = np.asarray(layout.rows)
    x_mm = layout.xy_mm[:, 0]
    out = np.tile([1.0, 0.0], (len(px), 1))
    centres = {r: px[(rows == r) & shown].mean(axis=0) for r in np.unique(rows) if np.any((rows == r) & shown)}
    row_ids = sorted(centres)
    for d in np.flatnonzero(shown):
        r = rows[d]
        if abs(x_mm[d]) > 1e-6:  # a side hole: away from its row's centre
            vector = px[d] - centres[r]
        else:  # a centre hole: towards the next row (the last row: away from the previous one)
            k = row_ids.index(r)
            if k + 1 < len(row_ids):
                vector = centres[row_ids[k + 1]] - px[d]
            elif k > 0:
                vector = px[d] - centres[row_ids[k - 1]]
            else:
                vector = np.array([0.0, -1.0])
        norm = float(np.hypot(*vector))
        if norm > 1e-9:
            out[d] = vector / norm
    return out


def _draw_dots(canvas: NDArray[np.uint8], px: NDArray[np.float64], status: NDArray[np.int8], layout: TapeLayout,
               *, radius: int, thickness: int, labels: bool, font: float) -> None:
    shown = (status != DotStatus.MISSING) & np.all(np.isfinite(px), axis=1)
    for a, b in layout.edges[layout.edge_kinds == 0]:
        if shown[a] and shown[b]:
            cv2.line(canvas, tuple(np.round(px[a]).astype(int)), tuple(np.round(px[b]).astype(int)), EDGE_BGR,
                     thickness, cv2.LINE_AA)
    directions = _label_directions(px, layout, shown) if labels else None
    for d in np.flatnonzero(shown):
        colour = STATUS_STYLES[DotStatus(int(status[d]))].bgr
        centre = (round(float(px[d, 0])), round(float(px[d, 1])))
        cv2.circle(canvas, centre, radius, colour, thickness, cv2.LINE_AA)
        if directions is None:
            continue
        (w, h), _ = cv2.getTextSize(layout.labels[d], cv2.FONT_HERSHEY_SIMPLEX, font, 1)
        u = directions[d]
        # the label's box centre: past the circle along u, by half the box's extent along u
        reach = radius + 3 + 0.5 * (abs(u[0]) * w + abs(u[1]) * h)
        cx, cy = px[d] + u * reach
        text(canvas, layout.labels[d], (round(float(cx) - w / 2), round(float(cy) + h / 2)), font, (255, 255, 255))


def _min_spacing_px(px: NDArray[np.float64], shown: NDArray[np.bool_], layout: TapeLayout) -> float | None:
    pairs = [(a, b) for a, b in layout.edges if shown[a] and shown[b]]
    if not pairs:
        return None
    a, b = np.asarray(pairs).T
    return float(np.min(np.linalg.norm(px[a] - px[b], axis=1)))


def draw_overlay(image_bgr: NDArray[np.uint8], px: NDArray[np.float64], status: NDArray[np.int8],
                 layout: TapeLayout, caption: str) -> NDArray[np.uint8]:
    """The frame ``(H, W, 3)`` BGR with the dots drawn; wider (a labelled zoom panel) when the tape is small.

    ``px`` : (D, 2) the dots' projections in this camera; ``status`` : (D,) their statuses.
    """
    canvas = np.ascontiguousarray(image_bgr).copy()
    height, width = canvas.shape[:2]
    scale = max(1, round(width / 800))
    shown = (status != DotStatus.MISSING) & np.all(np.isfinite(px), axis=1)
    spacing = _min_spacing_px(px, shown, layout)
    zoom = LABEL_SPACING_PX * scale / spacing if spacing else 1.0
    panel: NDArray[np.uint8] | None = None
    if spacing is not None and zoom >= MIN_ZOOM:
        zoom = min(zoom, MAX_ZOOM)
        lo = px[shown].min(axis=0)
        hi = px[shown].max(axis=0)
        margin = 1.5 * LABEL_SPACING_PX * scale / zoom
        crop_h = max(hi[1] - lo[1] + 2 * margin, height / zoom)
        crop_w = max(hi[0] - lo[0] + 2 * margin, crop_h * 0.6)
        mid = (lo + hi) / 2
        x0 = int(np.clip(np.floor(mid[0] - crop_w / 2), 0, width - 1))
        y0 = int(np.clip(np.floor(mid[1] - crop_h / 2), 0, height - 1))
        x1 = int(np.clip(np.ceil(mid[0] + crop_w / 2), x0 + 1, width))
        y1 = int(np.clip(np.ceil(mid[1] + crop_h / 2), y0 + 1, height))
        factor = height / (y1 - y0)  # the panel has the frame's height
        if factor >= MIN_ZOOM:
            panel = np.asarray(cv2.resize(canvas[y0:y1, x0:x1], (max(1, round((x1 - x0) * factor)), height),
                                          interpolation=cv2.INTER_CUBIC), dtype=np.uint8)
            _draw_dots(panel, (px - [x0, y0]) * factor, status, layout,
                       radius=max(4, round(0.25 * spacing * factor)), thickness=scale, labels=True, font=0.4 * scale)
            cv2.rectangle(canvas, (x0, y0), (x1 - 1, y1 - 1), (255, 255, 255), scale, cv2.LINE_AA)
    _draw_dots(canvas, px, status, layout, radius=4 * scale, thickness=scale, labels=panel is None, font=0.4 * scale)
    text(canvas, caption, (10, 20 * scale), 0.5 * scale, (255, 255, 255), scale)
    if panel is None:
        return canvas
    gap = np.full((height, 4 * scale, 3), 255, np.uint8)
    return np.concatenate([canvas, gap, panel], axis=1)
