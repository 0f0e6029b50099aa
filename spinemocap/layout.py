"""Tape layouts: dots in tape-plane millimetres, and the graph derived from them.

A layout is data (docs/layouts.md): dot labels and tape-plane coordinates in mm (``x`` across the
tape, negative = the subject's left seen from behind; ``y`` along the tape from the caudal end),
the hole diameter and the tape width. Everything else is derived here:

* **rows**: dots grouped by ``y`` (within ``ROW_TOLERANCE_MM``), numbered from 1 at the caudal end;
* **MRF graph** (docs/model_fitting.md): *transverse* edges between neighbours within a row, *longitudinal* edges
  from each dot to the nearest dot(s) of the adjacent rows, and *long* edges between dots of rows
  ``r`` and ``r + 2`` with the same ``x`` (they stop the template from folding);
* **LP graph** (docs/edge_selection.md): every pair of dots whose tape-plane distance lies in the *base band*
  ``[shortest, longest]`` of the paper's edge set (transverse neighbours and all pairs of adjacent
  rows); the candidate *edge cloud* uses that band widened by ``stretch`` for skin stretch;
* **n_e** (the LP's edge count) = the number of LP-graph edges, and each LP edge's neighbour count
  (LP edges sharing an endpoint), whose min/max give the LP's neighbour bounds.

For ``kinesio-5cm`` with 9 rows: 13 transverse, 32 longitudinal, 17 long MRF edges; the LP graph has
65 edges — the paper's formula ``⌊9/2⌋·2 + ⌈9/2⌉ + 8·6 = 61`` plus the 4 left–right pairs of the
3-hole rows, which at 30 mm lie inside the paper's own length band (so a real tape produces them as
candidates); neighbour counts range 6..12, the paper's range (with or without those pairs).
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from spinemocap._arrays import set_frozen
from spinemocap.errors import LayoutError

ROW_TOLERANCE_MM = 0.5
MAX_DOTS = 10_000
MAX_COORDINATE_MM = 1e6
"""Largest |x|, |y|, dot diameter and tape width (1 km): keeps distance arithmetic finite."""
LABEL_PATTERN = r"^[A-Za-z0-9_.\-]{1,32}$"
"""What a dot label may be: what every exporter can carry unchanged (C3D and TRC columns, OpenSim
marker names, which are XML names and path elements, CSV fields unquoted): 1..32 ASCII letters,
digits, ``_``, ``.`` or ``-``."""
_LABEL = re.compile(LABEL_PATTERN)
_BLOCK_ELEMENTS = 1 << 20
"""Pairwise work between two rows is done in blocks of about this many pairs (bounded memory)."""
EdgeKind = Literal["transverse", "longitudinal", "long"]
EDGE_KINDS: tuple[EdgeKind, ...] = ("transverse", "longitudinal", "long")


@dataclass(frozen=True, eq=False)  # no slots: cached_property needs __dict__
class TapeLayout:
    """A tape layout. Coordinates in millimetres in the tape plane.

    Parameters
    ----------
    name : str
    labels : tuple of str, (D,)
    xy_mm : (D, 2) ndarray — ``x`` across (negative = subject's left), ``y`` along from caudal
    dot_diameter_mm, tape_width_mm : float
    stretch : float
        Relative skin stretch allowed when building the candidate edge cloud (0.25 = ±25 %).
    """

    name: str
    labels: tuple[str, ...]
    xy_mm: NDArray[np.float64]
    dot_diameter_mm: float
    tape_width_mm: float
    stretch: float = 0.25
    rows: NDArray[np.int64] = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "labels", tuple(str(s) for s in self.labels))
        set_frozen(self, "xy_mm", self.xy_mm, shape=(len(self.labels), 2))
        validate_layout_geometry(self.name, self.labels, self.xy_mm, self.dot_diameter_mm,
                                 self.tape_width_mm, self.stretch)
        set_frozen(self, "rows", _row_numbers(self.xy_mm[:, 1]), dtype=np.int64)

    # --- basic facts -----------------------------------------------------------------------
    @property
    def n_dots(self) -> int:
        return len(self.labels)

    @property
    def n_rows(self) -> int:
        return int(self.rows.max())

    @property
    def xy_m(self) -> NDArray[np.float64]:
        return self.xy_mm / 1000.0

    @property
    def length_mm(self) -> float:
        return float(np.ptp(self.xy_mm[:, 1]))

    def row_counts(self) -> tuple[int, ...]:
        """Number of dots in each row, caudal first."""
        return tuple(int(n) for n in np.bincount(self.rows)[1:])

    def index(self, label: str) -> int:
        try:
            return self.labels.index(label)
        except ValueError:
            raise LayoutError(f"layout {self.name!r} has no dot {label!r}") from None

    # --- the MRF graph -----------------------------------------------------------------------
    @cached_property
    def _graph(self) -> tuple[NDArray[np.int64], NDArray[np.int8]]:
        return _mrf_edges(self.xy_mm, self.rows)

    @property
    def edges(self) -> NDArray[np.int64]:
        """MRF edges ``(E, 2)`` of dot indices (transverse, longitudinal, long)."""
        return self._graph[0]

    @property
    def edge_kinds(self) -> NDArray[np.int8]:
        """Per MRF edge, an index into :data:`EDGE_KINDS`, (E,)."""
        return self._graph[1]

    def edges_of_kind(self, kind: EdgeKind) -> NDArray[np.int64]:
        return self.edges[self.edge_kinds == EDGE_KINDS.index(kind)]

    @property
    def edge_lengths_mm(self) -> NDArray[np.float64]:
        """Target (unstretched) length of each MRF edge, (E,)."""
        e = self.edges
        return np.linalg.norm(self.xy_mm[e[:, 0]] - self.xy_mm[e[:, 1]], axis=1)

    # --- the LP graph -----------------------------------------------------------------------
    @cached_property
    def base_band_mm(self) -> tuple[float, float]:
        """Shortest and longest edge of the paper's set: row neighbours + adjacent-row pairs."""
        lo, hi = np.inf, -np.inf
        for r in range(1, self.n_rows + 1):
            row = np.flatnonzero(self.rows == r)
            gaps = np.diff(np.sort(self.xy_mm[row, 0]))
            if len(gaps):
                lo, hi = min(lo, float(gaps.min())), max(hi, float(gaps.max()))
            if r < self.n_rows:
                nxt = np.flatnonzero(self.rows == r + 1)
                for block in _blocks(len(row), len(nxt)):
                    d = np.linalg.norm(self.xy_mm[row[block], None] - self.xy_mm[None, nxt], axis=-1)
                    lo, hi = min(lo, float(d.min())), max(hi, float(d.max()))
        return float(lo), float(hi)

    @property
    def edge_band_mm(self) -> tuple[float, float]:
        """Length band of the candidate edge cloud: the base band widened by ``stretch``."""
        lo, hi = self.base_band_mm
        return lo * (1.0 - self.stretch), hi * (1.0 + self.stretch)

    @cached_property
    def lp_edges(self) -> NDArray[np.int64]:
        """Edges of the LP graph ``(E_lp, 2)``: all dot pairs within the base band."""
        lo, hi = self.base_band_mm
        i, j = close_pairs(self.xy_mm, hi + 1e-6)
        d = np.linalg.norm(self.xy_mm[i] - self.xy_mm[j], axis=1)
        keep = (d >= lo - 1e-6) & (d <= hi + 1e-6)
        edges = np.stack([i[keep], j[keep]], axis=1).astype(np.int64)
        edges.flags.writeable = False
        return edges

    @property
    def n_e(self) -> int:
        """The LP's target edge count: the number of LP-graph edges of the complete tape."""
        return len(self.lp_edges)

    @cached_property
    def lp_neighbour_counts(self) -> NDArray[np.int64]:
        """Per LP edge, how many other LP edges share an endpoint with it, (E_lp,)."""
        e = self.lp_edges
        degree = np.bincount(e.ravel(), minlength=self.n_dots)
        counts = degree[e[:, 0]] + degree[e[:, 1]] - 2
        counts.flags.writeable = False
        return counts

    @property
    def lp_neighbour_bounds(self) -> tuple[int, int]:
        """(min, max) neighbour count over LP edges, end rows included."""
        c = self.lp_neighbour_counts
        return int(c.min()), int(c.max())

    def paper_n_e(self) -> int:
        """The paper's formula ``⌊n_row/2⌋·2 + ⌈n_row/2⌉ + (n_row−1)·6`` (for its own tape)."""
        n = self.n_rows
        return (n // 2) * 2 + math.ceil(n / 2) + (n - 1) * 6

    def describe(self) -> dict[str, object]:
        kinds = {k: int(np.sum(self.edge_kinds == i)) for i, k in enumerate(EDGE_KINDS)}
        lo, hi = self.edge_band_mm
        return {
            "name": self.name,
            "dots": self.n_dots,
            "rows": self.n_rows,
            "row_counts": list(self.row_counts()),
            "edges": kinds,
            "lp_edges_n_e": self.n_e,
            "lp_neighbour_bounds": list(self.lp_neighbour_bounds),
            "edge_band_mm": [round(lo, 3), round(hi, 3)],
            "dot_diameter_mm": self.dot_diameter_mm,
            "tape_width_mm": self.tape_width_mm,
        }


def _row_numbers(y_mm: NDArray[np.float64]) -> NDArray[np.int64]:
    order = np.argsort(y_mm, kind="stable")
    rows = np.empty(len(y_mm), dtype=np.int64)
    row, last = 0, -np.inf
    for idx in order:
        if y_mm[idx] - last > ROW_TOLERANCE_MM:
            row += 1
            last = y_mm[idx]
        rows[idx] = row
    return rows


def _mrf_edges(xy: NDArray[np.float64], rows: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int8]]:
    edges: list[tuple[int, int]] = []
    kinds: list[int] = []
    n_rows = int(rows.max())
    members = [np.flatnonzero(rows == r)[np.argsort(xy[rows == r, 0])] for r in range(1, n_rows + 1)]
    for row in members:
        for a, b in itertools.pairwise(row):
            edges.append((int(a), int(b)))
            kinds.append(0)
    for r in range(n_rows - 1):
        lower, upper = members[r], members[r + 1]
        blocks = _blocks(len(lower), len(upper))
        col_min = np.full(len(upper), np.inf)
        for block in blocks:  # (n_block, n_upper) at a time
            d = np.linalg.norm(xy[lower[block], None] - xy[None, upper], axis=-1)
            col_min = np.minimum(col_min, d.min(axis=0))
        for block in blocks:
            d = np.linalg.norm(xy[lower[block], None] - xy[None, upper], axis=-1)
            link = (d <= d.min(axis=1, keepdims=True) * 1.05) | (d <= col_min[None, :] * 1.05)
            for i, j in zip(*np.nonzero(link), strict=True):
                edges.append((int(lower[block][i]), int(upper[j])))
                kinds.append(1)
    for r in range(n_rows - 2):
        lower, upper = members[r], members[r + 2]
        for block in _blocks(len(lower), len(upper)):
            dx = np.abs(xy[lower[block], None, 0] - xy[None, upper, 0])
            for i, j in zip(*np.nonzero(dx <= ROW_TOLERANCE_MM), strict=True):
                edges.append((int(lower[block][i]), int(upper[j])))
                kinds.append(2)
    e = np.array(edges, dtype=np.int64).reshape(-1, 2)
    k = np.array(kinds, dtype=np.int8)
    e.flags.writeable = False
    k.flags.writeable = False
    return e, k


def validate_layout_geometry(name: str, labels: tuple[str, ...], xy_mm: NDArray[np.float64],
                             dot_diameter_mm: float, tape_width_mm: float, stretch: float) -> None:
    """Raise :class:`LayoutError` for layouts no tracker can use."""
    if not labels:
        raise LayoutError(f"layout {name!r} has no dots")
    if len(labels) > MAX_DOTS:
        raise LayoutError(f"layout {name!r} has {len(labels)} dots; at most {MAX_DOTS} are supported")
    seen: set[str] = set()
    for label in labels:
        if not _LABEL.match(label):
            raise LayoutError(f"layout {name!r}: dot label {label!r} is not usable by every exporter; labels are "
                              "1..32 ASCII letters, digits, '_', '.' or '-'")
        if label in seen:
            raise LayoutError(f"layout {name!r}: duplicate dot label {label!r}")
        seen.add(label)
    if not np.all(np.isfinite(xy_mm)) or np.any(np.abs(xy_mm) > MAX_COORDINATE_MM):
        raise LayoutError(
            f"layout {name!r}: dot coordinates must be finite numbers within ±{MAX_COORDINATE_MM:g} mm"
        )
    for value, what in ((dot_diameter_mm, "dot_diameter"), (tape_width_mm, "tape_width")):
        if not (math.isfinite(value) and 0 < value <= MAX_COORDINATE_MM):
            raise LayoutError(
                f"layout {name!r}: {what} must be a positive number up to {MAX_COORDINATE_MM:g} mm, got {value}"
            )
    if not (math.isfinite(stretch) and 0 <= stretch < 1):
        raise LayoutError(f"layout {name!r}: stretch must be in [0, 1), got {stretch}")
    if len(np.unique(np.round(xy_mm[:, 1] / ROW_TOLERANCE_MM))) < 2 or np.ptp(xy_mm[:, 1]) <= ROW_TOLERANCE_MM:
        raise LayoutError(f"layout {name!r}: needs at least two rows of dots (distinct y)")
    if len(labels) > 1:
        i, j, d = closest_pair(xy_mm)
        if d < dot_diameter_mm:
            raise LayoutError(
                f"layout {name!r}: dots {labels[i]!r} and {labels[j]!r} overlap "
                f"({d:.2f} mm apart, dot diameter {dot_diameter_mm} mm)"
            )


def _blocks(n_rows: int, n_cols: int) -> list[slice]:
    """Slices of ``range(n_rows)`` so that each block times ``n_cols`` stays near ``_BLOCK_ELEMENTS``."""
    step = max(1, _BLOCK_ELEMENTS // max(n_cols, 1))
    return [slice(k, min(k + step, n_rows)) for k in range(0, n_rows, step)]


def close_pairs(xy_mm: NDArray[np.float64], radius_mm: float) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Dot pairs ``i < j`` that may lie within ``radius_mm``, in ``np.triu_indices`` order (KD-tree;
    a little slack: callers apply their exact test). Memory grows with the pairs found, not D²."""
    slack = radius_mm * 1e-9 + 1e-9
    pairs = cKDTree(xy_mm).query_pairs(radius_mm + slack, output_type="ndarray").astype(np.int64).reshape(-1, 2)
    pairs = np.sort(pairs, axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order, 0], pairs[order, 1]


def closest_pair(xy_mm: NDArray[np.float64]) -> tuple[int, int, float]:
    """The closest two dots ``(i, j, distance_mm)``, ``i < j`` (the first such pair in ``triu`` order),
    with the distance computed as ``np.linalg.norm`` of the difference. KD-tree, O(D log D)."""
    _, index = np.unique(xy_mm, axis=0, return_inverse=True)
    index = index.ravel()
    if len(np.unique(index)) < len(index):  # two dots at one place
        counts = np.bincount(index)
        i = int(np.flatnonzero(counts[index] > 1)[0])
        j = int(np.flatnonzero(index == index[i])[1])
        return i, j, 0.0
    nearest, _ = cKDTree(xy_mm).query(xy_mm, k=2)
    i, j = close_pairs(xy_mm, float(nearest[:, 1].min()))
    d = np.linalg.norm(xy_mm[i] - xy_mm[j], axis=1)
    k = int(np.argmin(d))
    return int(i[k]), int(j[k]), float(d[k])


def kinesio_layout(rows: int = 9, *, name: str | None = None, pitch_mm: float = 22.0,
                   dot_diameter_mm: float = 10.0, tape_width_mm: float = 50.0) -> TapeLayout:
    """The built-in ``kinesio-5cm`` tape: rows of 2 and 3 holes alternating, 2-hole rows at the ends.

    ``rows`` must be odd (the tape starts and ends with a 2-hole row) and at least 3.
    """
    if rows < 3 or rows % 2 == 0:
        raise LayoutError(f"kinesio-5cm needs an odd row count ≥ 3 (it starts and ends with a 2-hole row), got {rows}")
    if rows > 999:
        raise LayoutError(f"kinesio-5cm row count {rows} is too large (at most 999)")
    labels: list[str] = []
    xy: list[tuple[float, float]] = []
    for r in range(1, rows + 1):
        y = (r - 1) * pitch_mm
        cols = (("L", -7.5), ("R", 7.5)) if r % 2 == 1 else (("L", -15.0), ("C", 0.0), ("R", 15.0))
        for col, x in cols:
            labels.append(f"R{r:02d}{col}" if rows < 100 else f"R{r:03d}{col}")
            xy.append((x, y))
    return TapeLayout(name or "kinesio-5cm", tuple(labels), np.array(xy), dot_diameter_mm, tape_width_mm)
