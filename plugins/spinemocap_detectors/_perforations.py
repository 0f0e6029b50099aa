"""Perforations of a colour-classified mask, and how much a component looks like perforated tape.

The classical tape detector's evidence: a tape's holes are many, one size, one colour (the skin
under the tape, the same as around it) and arranged in a lattice.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from spinemocap_detectors._morphology import disc, hole_labels, u8

Image = NDArray[np.uint8]


@dataclass(frozen=True, slots=True, eq=False)
class Perforations:
    """The perforations of a binary mask, grouped by the connected component enclosing them.

    components : (H, W) int32 labels of the grouping mask (0 = background)
    stats : (n, 5) OpenCV component stats (left, top, width, height, area)
    count : (n,) perforations enclosed by each component
    hole_area : (n,) their total area, px
    parent : (K,) the component enclosing each hole of the size range (perforation or not)
    perforation : (K,) whether the hole's colour differs enough from its ring (a perforation)
    hole_px : (K,) hole areas, px
    inside, around : (K, 3) mean RGB of each hole and of the 1-px ring around it
    centre : (K, 2) hole centroids (x, y), px
    """

    components: NDArray[np.int32]
    stats: NDArray[np.int32]
    count: NDArray[np.int64]
    hole_area: NDArray[np.float64]
    parent: NDArray[np.int64]
    perforation: NDArray[np.bool_]
    hole_px: NDArray[np.int32]
    inside: NDArray[np.float64]
    around: NDArray[np.float64]
    centre: NDArray[np.float64]

    @property
    def area(self) -> NDArray[np.int32]:
        return self.stats[:, cv2.CC_STAT_AREA]

    @property
    def density(self) -> NDArray[np.float64]:
        """Perforated share of each component (holes included in its area)."""
        return self.hole_area / np.maximum(self.area, 1)


def find_perforations(binary: NDArray[np.uint8], colours: Image, *, min_hole_px: float, max_hole_px: float,
                      contrast: float, group: NDArray[np.uint8] | None = None,
                      holes: tuple[NDArray[np.int32], NDArray[np.int32]] | None = None) -> Perforations:
    """Holes of ``binary`` (``min_hole_px``…``max_hole_px``) whose colour differs from their ring by ≥ ``contrast``.

    They are grouped by the components of ``group`` (default: ``binary`` with its holes filled),
    which must cover every hole of ``binary`` in that size range. ``holes`` passes
    :func:`hole_labels`'s result when it is already known.
    """
    labels, areas = holes if holes is not None else hole_labels(binary, min_area_px=min_hole_px,
                                                                max_area_px=max_hole_px)
    inside, around, centre = _hole_colours(labels, len(areas), colours)
    good = np.linalg.norm(inside - around, axis=1) >= contrast
    if group is None:
        group = binary | (labels > 0).view(np.uint8)
    n, comp, stats, _ = cv2.connectedComponentsWithStats(group, connectivity=8)
    hole_ids = labels.ravel()
    pick = hole_ids > 0
    parent = np.zeros(len(areas) + 1, dtype=np.int64)
    parent[hole_ids[pick]] = comp.ravel()[pick]  # all pixels of a hole share one enclosing component
    count = np.bincount(parent[1:][good], minlength=n)[:n]
    hole_area = np.bincount(parent[1:][good], weights=areas[good].astype(np.float64), minlength=n)[:n].astype(float)
    count[0] = 0
    hole_area[0] = 0.0
    return Perforations(np.asarray(comp, np.int32), np.asarray(stats, np.int32), count, hole_area, parent[1:], good,
                        areas, inside, around, centre)


@dataclass(frozen=True, slots=True)
class LatticeEvidence:
    """How much one component looks like perforated tape (:func:`lattice_evidence`).

    holes : consistent perforations with a consistent neighbour within the lattice distance
    density : their total area over the component's area (holes included)
    surround : distance of the holes' median colour to the colour around the component, over the
        holes' contrast to the component (< 0.5: the holes look like the surroundings)
    """

    holes: int
    density: float
    surround: float


def lattice_evidence(perf: Perforations, index: int, colours: Image, *, lattice_ratio: float,
                     colour_tolerance: float) -> LatticeEvidence:
    """Perforation-lattice evidence of component ``index`` of ``perf`` (``colours``: the image it came from).

    A tape's perforations are holes of one size showing one colour — the skin under the tape,
    the same as around it — arranged in a lattice; gaps between occluders or shading on them vary
    in size and content and lie scattered. Of the component's perforations, those *consistent*
    with the median one — area within ½…2× its area ``a``, mean colour within
    ``colour_tolerance`` × the median hole-to-ring contrast of the median hole colour — and with a
    consistent neighbour within ``lattice_ratio`` · √a (centroids) are counted.
    """
    sel = np.flatnonzero((perf.parent == index) & perf.perforation)
    if len(sel) < 2:
        return LatticeEvidence(0, 0.0, np.inf)
    area = perf.hole_px[sel].astype(np.float64)
    a_med = float(np.median(area))
    inside = perf.inside[sel]
    hole_rgb = np.median(inside, axis=0)
    contrast = float(np.linalg.norm(hole_rgb - np.median(perf.around[sel], axis=0)))
    consistent = ((area >= 0.5 * a_med) & (area <= 2.0 * a_med)
                  & (np.linalg.norm(inside - hole_rgb, axis=1) <= colour_tolerance * contrast))
    points = perf.centre[sel][consistent]
    if len(points) < 2:
        return LatticeEvidence(0, 0.0, np.inf)
    distance, _ = cKDTree(points).query(points, k=2)
    in_lattice = distance[:, 1] <= lattice_ratio * np.sqrt(a_med)
    density = float(area[consistent][in_lattice].sum()) / max(int(perf.area[index]), 1)
    x0, y0 = perf.stats[index, cv2.CC_STAT_LEFT], perf.stats[index, cv2.CC_STAT_TOP]
    x1, y1 = x0 + perf.stats[index, cv2.CC_STAT_WIDTH], y0 + perf.stats[index, cv2.CC_STAT_HEIGHT]
    h, w = perf.components.shape
    rows, cols = slice(max(0, y0 - 3), min(h, y1 + 3)), slice(max(0, x0 - 3), min(w, x1 + 3))
    inner = (perf.components[rows, cols] == index).view(np.uint8)
    ring = u8(cv2.dilate(inner, disc(5))) & (1 - inner)
    surround = np.inf
    if ring.any():
        outside_rgb = np.median(colours[rows, cols][ring > 0], axis=0)
        surround = float(np.linalg.norm(hole_rgb - outside_rgb)) / max(contrast, 1.0)
    return LatticeEvidence(int(np.count_nonzero(in_lattice)), density, surround)


def _hole_colours(holes: NDArray[np.int32], n_holes: int,
                  colours: Image) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Mean colour of each hole and of the 1-px ring around it, and its centroid.

    Returns
    -------
    inside : (K, 3) mean RGB of each hole's pixels
    around : (K, 3) mean RGB of the ring of pixels within 1 px outside it
    centre : (K, 2) centroid (x, y), px
    """
    grown_img = cv2.dilate(holes.astype(np.uint16) if n_holes < 65535 else holes.astype(np.float32), disc(3))
    where = np.flatnonzero(np.asarray(grown_img).ravel())  # hole and ring pixels only
    inside_id = holes.ravel()[where].astype(np.int64)
    grown = np.asarray(grown_img).ravel()[where].astype(np.int64)
    pixels = colours.reshape(-1, 3)[where].astype(np.float64)
    ring = inside_id == 0
    y, x = np.divmod(where, holes.shape[1])

    def means(index: NDArray[np.int64], pick: NDArray[np.bool_], values: NDArray[np.float64]) -> NDArray[np.float64]:
        count = np.maximum(np.bincount(index[pick], minlength=n_holes + 1)[1:], 1)
        return np.stack([np.bincount(index[pick], weights=values[pick, i], minlength=n_holes + 1)[1:]
                         for i in range(values.shape[1])], axis=1) / count[:, None]

    inside = means(inside_id, ~ring, pixels)
    around = means(grown, ring, pixels)
    centre = means(inside_id, ~ring, np.stack([x, y], axis=1).astype(np.float64))
    return inside, around, centre


def ring_contrast(holes: NDArray[np.int32], n_holes: int, colours: Image) -> NDArray[np.float64]:
    """Distance between each hole's mean colour and that of the 1-px ring around it, (K,)."""
    inside, around, _ = _hole_colours(holes, n_holes, colours)
    return np.asarray(np.linalg.norm(inside - around, axis=1), dtype=np.float64)
