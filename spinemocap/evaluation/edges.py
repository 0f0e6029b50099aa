"""Scoring candidate points and selected edges against ground-truth blob → dot ids.

Used by the tests and ``benchmarks/bench_edges.py``; works for any source of ground truth that says,
per camera and blob, which layout dot it shows (−1 for a spurious blob).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spinemocap.layout import TapeLayout
from spinemocap.types import CandidatePoints, EdgeSelection

IntArray = NDArray[np.int64]


def point_dot_ids(points: CandidatePoints, truth_ids: Sequence[ArrayLike]) -> IntArray:
    """The layout dot each candidate point is, (P,), −1 for a ghost.

    A point is dot ``d`` when more than half of its blobs show ``d`` (a point with one blob of a
    neighbouring dot mixed in, which still reprojects below ``th1``, lies within millimetres of
    ``d``); otherwise it is a ghost (wrong cross-camera pairing, or spurious blobs).

    Parameters
    ----------
    points : CandidatePoints
    truth_ids : per camera, ``(N_c,)`` dot index of every blob (−1 spurious)
    """
    blob_ids = points.blob_ids
    n_points, n_cams = blob_ids.shape
    dots = np.full((n_points, n_cams), -2, dtype=np.int64)  # −2: camera not used
    for c in range(n_cams):
        seen = blob_ids[:, c] >= 0
        dots[seen, c] = np.asarray(truth_ids[c], dtype=np.int64)[blob_ids[seen, c]]
    views = np.sum(dots != -2, axis=1)
    out = np.full(n_points, -1, dtype=np.int64)
    for c in range(n_cams):  # a strict majority, if any, is among the points' own dots
        candidate = dots[:, c]
        votes = np.sum(dots == candidate[:, None], axis=1)
        win = (candidate >= 0) & (2 * votes > views) & (out < 0)
        out[win] = candidate[win]
    return out


@dataclass(frozen=True, slots=True)
class EdgeScore:
    """Selected-edge precision and recall.

    A selected edge is *correct* when both points are real dots and the dot pair is an edge of the
    layout's LP graph. Recall is over the LP-graph edges whose two dots are both candidate points
    (edges the program could have chosen).
    """

    n_selected: int
    n_correct: int
    n_reachable: int
    n_found: int
    n_ghost_points_selected: int

    @property
    def precision(self) -> float:
        return self.n_correct / self.n_selected if self.n_selected else float("nan")

    @property
    def recall(self) -> float:
        return self.n_found / self.n_reachable if self.n_reachable else float("nan")


def score_edges(selection: EdgeSelection, dot_of_point: ArrayLike, layout: TapeLayout) -> EdgeScore:
    """Score ``selection`` given each point's true dot ``dot_of_point (P,)`` (−1 ghost)."""
    dot = np.asarray(dot_of_point, dtype=np.int64)
    n = layout.n_dots
    truth = np.zeros((n, n), dtype=bool)
    e = layout.lp_edges
    truth[e[:, 0], e[:, 1]] = truth[e[:, 1], e[:, 0]] = True
    sel = selection.selected_edges
    da, db = dot[sel[:, 0]], dot[sel[:, 1]]
    real = (da >= 0) & (db >= 0)
    correct = np.zeros(len(sel), dtype=bool)
    correct[real] = truth[da[real], db[real]]
    present = np.zeros(n, dtype=bool)
    present[dot[dot >= 0]] = True
    reachable = present[e[:, 0]] & present[e[:, 1]]
    found_pairs = {(min(a, b), max(a, b)) for a, b in zip(da[correct], db[correct], strict=True)}
    used_points = selection.selected_points
    return EdgeScore(
        n_selected=len(sel), n_correct=int(correct.sum()), n_reachable=int(reachable.sum()),
        n_found=len(found_pairs), n_ghost_points_selected=int(np.sum(dot[used_points] < 0)),
    )
