"""Frozen values passed between pipeline stages (docs/architecture.md#data-flow).

Axis order: cameras, frames, points, coordinates. Internally metres, one world frame.
Stage-specific values live beside their stage (e.g. ``stages/candidates.py``); the values here
cross several stages or reach exporters.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from spinemocap._arrays import set_frozen
from spinemocap.optim.lp import LpStatus

FloatArray = NDArray[np.float64]


class DotStatus(IntEnum):
    """How a dot's 3D position in one frame was obtained (stored as int8)."""

    MISSING = 0
    """No estimate."""
    MEASURED = 1
    """Seen (and triangulated) by at least two cameras."""
    INFERRED_ONE_VIEW = 2
    """Seen by one camera; depth and the rest from the tape model (MRF2)."""
    INFERRED_MODEL = 3
    """Seen by no camera; placed by its neighbours and the images (MRF2)."""
    GAP_FILLED = 4
    """Filled in time from neighbouring frames (temporal layer)."""


class FitFailure(IntEnum):
    """Why a frame's model fit was rejected (``docs/model_fitting.md``, sanity checks)."""

    NONE = 0
    NOTHING_TO_FIT = 1
    """Fewer than three feasible points and no usable previous frame."""
    FOLDED = 2
    """A long edge shorter than its two solid edges allow, or rows out of order along the tape."""
    FLIPPED = 3
    """The rows run against the up axis, or left and right are swapped against the cameras."""
    TORN = 4
    """A solid edge shorter than half or longer than twice its layout length."""


@dataclass(frozen=True, slots=True, eq=False)
class Dots2D:
    """Blobs found in one image.

    centres_px : (N, 2) sub-pixel centres, distorted pixels ``(u, v)``
    diameter_px : (N,) equivalent diameter
    score : (N,) quality in [0, 1] (1 = a clean, whole, convex hole)
    """

    centres_px: FloatArray
    diameter_px: FloatArray
    score: FloatArray

    def __post_init__(self) -> None:
        set_frozen(self, "centres_px", np.asarray(self.centres_px, dtype=float).reshape(-1, 2), shape=(None, 2))
        n = len(self.centres_px)
        set_frozen(self, "diameter_px", self.diameter_px, shape=(n,))
        set_frozen(self, "score", self.score, shape=(n,))

    def __len__(self) -> int:
        return len(self.centres_px)

    @classmethod
    def empty(cls) -> Dots2D:
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros(0))


@dataclass(frozen=True, slots=True, eq=False)
class TapeFit:
    """Every dot of the layout in one frame, after model fitting.

    positions_m : (D, 3) world positions (NaN where status is MISSING)
    status : (D,) :class:`DotStatus` values
    n_cams : (D,) number of cameras whose blob supports the dot
    residual_px : (D,) mean reprojection residual to supporting blobs (NaN if none)
    energies : named energy terms of the final state (numbers only)
    failure : why the fit was rejected (:class:`FitFailure`; ``NONE`` for a kept fit)
    template_source : how the template was initialised: ``"search"``, ``"warm"`` (previous frame),
        ``"plain"``, or ``""`` when no template was placed
    camera_residual_px : (C, D) pixel distance of each dot to its blob in each camera, NaN where the
        camera does not support the dot; ``(0, D)`` when not computed (a fit with nothing to fit)
    """

    positions_m: FloatArray
    status: NDArray[np.int8]
    n_cams: NDArray[np.int16]
    residual_px: FloatArray
    energies: dict[str, float] = field(default_factory=dict)
    failure: FitFailure = FitFailure.NONE
    template_source: str = ""
    camera_residual_px: FloatArray | None = None

    def __post_init__(self) -> None:
        set_frozen(self, "positions_m", self.positions_m, shape=(None, 3))
        n = len(self.positions_m)
        set_frozen(self, "camera_residual_px",
                   np.zeros((0, n)) if self.camera_residual_px is None else self.camera_residual_px, shape=(None, n))
        set_frozen(self, "status", self.status, dtype=np.int8, shape=(n,))
        set_frozen(self, "n_cams", self.n_cams, dtype=np.int16, shape=(n,))
        set_frozen(self, "residual_px", self.residual_px, shape=(n,))
        object.__setattr__(self, "energies", dict(self.energies))
        object.__setattr__(self, "failure", FitFailure(self.failure))

    @property
    def ok(self) -> bool:
        return self.failure == FitFailure.NONE


@dataclass(frozen=True, slots=True, eq=False)
class Trajectories:
    """Labelled 3D dot trajectories: what exporters consume.

    labels : (D,) dot labels of the layout
    positions_m : (T, D, 3) world positions in metres, NaN where missing
    status : (T, D) :class:`DotStatus`
    n_cams : (T, D) cameras that saw each dot
    residual_mm : (T, D) per-point residual in mm (NaN where unknown)
    rate_hz : camera frame rate
    first_frame : session frame index of row 0 (frame i of the session is row i − first_frame)
    up_axis : world up axis, "x", "y" or "z" (sign allowed, e.g. "-y")
    """

    labels: tuple[str, ...]
    positions_m: FloatArray
    status: NDArray[np.int8]
    n_cams: NDArray[np.int16]
    residual_mm: FloatArray
    rate_hz: float
    first_frame: int = 0
    up_axis: str = "z"

    def __post_init__(self) -> None:
        object.__setattr__(self, "labels", tuple(self.labels))
        d = len(self.labels)
        set_frozen(self, "positions_m", self.positions_m, shape=(None, d, 3))
        t = len(self.positions_m)
        set_frozen(self, "status", self.status, dtype=np.int8, shape=(t, d))
        set_frozen(self, "n_cams", self.n_cams, dtype=np.int16, shape=(t, d))
        set_frozen(self, "residual_mm", self.residual_mm, shape=(t, d))
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        object.__setattr__(self, "rate_hz", float(self.rate_hz))
        object.__setattr__(self, "first_frame", int(self.first_frame))

    @property
    def n_frames(self) -> int:
        return len(self.positions_m)

    @property
    def times_s(self) -> FloatArray:
        return (self.first_frame + np.arange(self.n_frames)) / self.rate_hz


@dataclass(frozen=True, slots=True, eq=False)
class FrameDetections:
    """2D detections of one frame in every camera of the rig (same order as the rig).

    dots : per camera, the blobs found
    masks : per camera, the tape mask ``(H, W)`` bool, or None if not kept
    """

    dots: tuple[Dots2D, ...]
    masks: tuple[NDArray[np.bool_] | None, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "dots", tuple(self.dots))
        object.__setattr__(self, "masks", tuple(self.masks))
        if len(self.dots) != len(self.masks):
            raise ValueError("dots and masks must have one entry per camera")


@dataclass(frozen=True, slots=True, eq=False)
class CandidatePoints:
    """3D candidate points from mutual triangulation and merging (docs/edge_selection.md#1-mutual-triangulation-and-merging).

    positions_m : (P, 3)
    blob_ids : (P, C) index of the supporting blob in each camera's :class:`Dots2D`, −1 if none
    normals : (P, 3) unit normals: negative mean viewing direction of the supporting cameras
    reproj_px : (P,) largest reprojection error over the supporting views
    diagnostics : counts of the stage (blobs, two-view candidates, merged points, …; str/int/float)
    """

    positions_m: FloatArray
    blob_ids: NDArray[np.int32]
    normals: FloatArray
    reproj_px: FloatArray
    diagnostics: dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        set_frozen(self, "positions_m", np.asarray(self.positions_m, dtype=float).reshape(-1, 3), shape=(None, 3))
        n = len(self.positions_m)
        blob_ids = np.asarray(self.blob_ids, dtype=np.int32)
        if blob_ids.ndim != 2 or len(blob_ids) != n:
            raise ValueError(f"blob_ids must have shape ({n}, C), got {blob_ids.shape}")
        set_frozen(self, "blob_ids", blob_ids, dtype=np.int32)
        set_frozen(self, "normals", np.asarray(self.normals, dtype=float).reshape(n, 3), shape=(n, 3))
        set_frozen(self, "reproj_px", self.reproj_px, shape=(n,))
        object.__setattr__(self, "diagnostics", dict(self.diagnostics))

    def __len__(self) -> int:
        return len(self.positions_m)

    @property
    def n_views(self) -> NDArray[np.int64]:
        """Number of cameras supporting each point, (P,)."""
        return np.sum(self.blob_ids >= 0, axis=1)


@dataclass(frozen=True, slots=True, eq=False)
class EdgeSelection:
    """Candidate edges and the subset chosen by the binary LP (docs/edge_selection.md).

    points : the candidate points
    edges : (E, 2) candidate edges, indices into ``points``
    selected : (E,) bool, the LP's choice
    diagnostics : counts, LP status, n_e used, solve time (str/int/float values, as the track stores them)
    lp_status : the final solver status, or None when no program was solved (nothing to select from)
    """

    points: CandidatePoints
    edges: NDArray[np.int64]
    selected: NDArray[np.bool_]
    diagnostics: dict[str, object] = field(default_factory=dict)
    lp_status: LpStatus | None = None

    def __post_init__(self) -> None:
        set_frozen(self, "edges", np.asarray(self.edges, dtype=np.int64).reshape(-1, 2), dtype=np.int64,
                   shape=(None, 2))
        set_frozen(self, "selected", self.selected, dtype=bool, shape=(len(self.edges),))
        object.__setattr__(self, "diagnostics", dict(self.diagnostics))

    @property
    def selected_edges(self) -> NDArray[np.int64]:
        return self.edges[self.selected]

    @property
    def selected_points(self) -> NDArray[np.int64]:
        """Indices of points used by at least one selected edge (the feasible set F)."""
        return np.unique(self.selected_edges.ravel())
