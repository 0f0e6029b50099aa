"""Per-frame and per-sequence orchestration (docs/architecture.md#data-flow): images → labelled 3D dots.

:class:`FramePipeline` holds the stage implementations chosen by a :class:`TrackConfig` and runs
one frame; :func:`track_chunk` runs a contiguous chunk of frames with warm starts (temporal mode)
and is the unit of work for local processes and Dask. Warm starts restart at chunk boundaries in
every executor, so serial, parallel, distributed and resumed runs give identical results.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.config import TrackConfig
from spinemocap.errors import ConfigError, PluginError, SpinemocapError
from spinemocap.geometry import Rig
from spinemocap.io.session import Session
from spinemocap.layout import TapeLayout
from spinemocap.plugin.protocols import DotDetector, LpSolver, MrfVariant, TapeDetector
from spinemocap.types import DotStatus, TapeFit

Image = NDArray[np.uint8]


@dataclass(frozen=True, slots=True, eq=False)
class FrameResult:
    """The outcome of one frame: a fit, or the reason it failed."""

    frame: int
    fit: TapeFit | None
    reason: str = ""
    diagnostics: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.fit is not None


@dataclass(frozen=True, slots=True)
class Implementations:
    """The plugin implementations one configuration runs (built from the registry by the caller)."""

    tape_detector: TapeDetector
    dot_detector: DotDetector
    solver: LpSolver
    mrf: MrfVariant
    warm_mrf: MrfVariant | None = None  # the same MRF variant taking any warm start (temporal refits)


def _params(cls: type, options: dict[str, Any], what: str) -> Any:
    try:
        return cls(**options)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{what}: {exc}") from None


class FramePipeline:
    """The stages of one configuration, ready to run frames (build one per process)."""

    def __init__(self, config: TrackConfig, rig: Rig, layout: TapeLayout, implementations: Implementations) -> None:
        from spinemocap.stages.candidates import CandidateParams
        from spinemocap.stages.edges import EdgeParams

        self.config = config
        self.rig = rig
        self.layout = layout
        self.tape_detector = implementations.tape_detector
        self.dot_detector = implementations.dot_detector
        self.solver = implementations.solver
        self.mrf = implementations.mrf
        self.warm_mrf = implementations.warm_mrf
        self.candidate_params = _params(CandidateParams, config.candidate_options, "candidate_options")
        edge_options = {**config.edge_options, **config.solver_options}
        self.edge_params = _params(EdgeParams, edge_options, "edge_options/solver_options")

    def run(self, frame: int, images: Sequence[Image], previous: TapeFit | None = None, *,
            force_warm: bool = False) -> FrameResult:
        """Track one frame, warm-started from ``previous``; ``force_warm`` takes the previous fit as the
        template even when it explains few of the frame's points (with ``warm_mrf``)."""
        from spinemocap.stages.candidates import triangulate_candidates
        from spinemocap.stages.detect import detect_frame
        from spinemocap.stages.edges import select_edges
        from spinemocap.stages.fit.problem import FitProblem

        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        detections = detect_frame(images, self.tape_detector, self.dot_detector, keep_masks=True)
        t1 = time.perf_counter()
        timings["detect"] = t1 - t0
        n_blobs = [len(d) for d in detections.dots]
        diagnostics: dict[str, Any] = {"blobs": n_blobs}
        if sum(1 for n in n_blobs if n > 0) < 2:
            return FrameResult(frame, None, "no tape: fewer than two cameras found holes", diagnostics, timings)
        points = triangulate_candidates(self.rig, detections, self.candidate_params)
        t2 = time.perf_counter()
        timings["candidates"] = t2 - t1
        selection = select_edges(points, self.layout, self.solver, self.edge_params)
        t3 = time.perf_counter()
        timings["edges"] = t3 - t2
        diagnostics.update({k: _plain(v) for k, v in selection.diagnostics.items()})
        if not selection.selected.any():
            status = "not_run" if selection.lp_status is None else selection.lp_status.value
            return FrameResult(frame, None, f"no tape edges selected (LP: {status})", diagnostics, timings)
        gray = tuple(_gray(im) for im in images)
        t_gray = time.perf_counter()
        timings["grey"] = t_gray - t3
        t3 = t_gray
        problem = FitProblem(layout=self.layout, rig=self.rig, selection=selection, detections=detections,
                             images_gray=gray, masks=detections.masks, up_axis=self.config.up_axis)
        mrf = self.warm_mrf if force_warm and self.warm_mrf is not None else self.mrf
        fit = mrf.fit(problem, previous=previous)
        t4 = time.perf_counter()
        timings["fit"] = t4 - t3
        diagnostics["energies"] = energies_record(fit)
        diagnostics.update(camera_residuals_record(fit))
        fit_diagnostics = getattr(self.mrf, "last_diagnostics", None)  # optional (TapeFitter has it)
        if isinstance(fit_diagnostics, dict) and fit_diagnostics:
            diagnostics["fit"] = _plain(fit_diagnostics)
        if not np.any(fit.status != DotStatus.MISSING):
            return FrameResult(frame, None, "model fit failed", diagnostics, timings)
        return FrameResult(frame, fit, "", diagnostics, timings)


def learn_tape_detector(detector: Any, images: Sequence[Image]) -> tuple[Any, str]:
    """Adapt a detector with a ``learn(images)`` method to a session; returns it and a note.

    A detector that cannot learn (no tape in these frames) is returned unchanged, with the reason.
    """
    learn = getattr(detector, "learn", None)
    if learn is None:
        return detector, "detector does not learn"
    try:
        return learn(list(images)), f"learned from {len(images)} images"
    except ValueError as exc:
        return detector, f"not learned: {exc}"


def learn_from_session(detector: Any, session: Session, frames: Sequence[int], n_frames: int) -> tuple[Any, str]:
    """Adapt ``detector`` to an open session from ``n_frames`` evenly spaced ``frames`` (all cameras).

    Deterministic for a session and frame range, so a resumed run learns the same model. Unreadable
    frames are skipped; returns the detector (learned or as it was) and a note saying which.
    """
    from spinemocap.io.session import FrameReadError

    spots = np.rint(np.linspace(0, len(frames) - 1, min(n_frames, len(frames)))).astype(int)
    picks = sorted({frames[k] for k in spots})
    images: list[Image] = []
    for _, frame_images in session.iter_frames(picks):
        if not isinstance(frame_images, FrameReadError):
            images.extend(frame_images)
    if not images:
        return detector, "not learned: no readable frames"
    learned, note = learn_tape_detector(detector, images)
    return learned, f"{note} (frames {picks})"


def energies_record(fit: TapeFit) -> dict[str, float]:
    """A fit's energies and outcome as the track file stores them (numbers only): the energy terms,
    ``template_source`` (0 search, 1 warm, 2 plain; absent when no template was placed),
    ``fit_ok`` (1/0) and ``fit_failure`` (:class:`~spinemocap.types.FitFailure` code)."""
    record = {k: float(v) for k, v in fit.energies.items()}
    if fit.template_source:
        record["template_source"] = _TEMPLATE_SOURCES.get(fit.template_source, -1.0)
    record["fit_ok"] = float(fit.ok)
    record["fit_failure"] = float(fit.failure)
    return record


_TEMPLATE_SOURCES = {"search": 0.0, "warm": 1.0, "plain": 2.0}


def camera_residuals_record(fit: TapeFit) -> dict[str, list[Any]]:
    """Per camera (rig order), as the track file stores them: ``camera_dots``, the dots the camera
    supports, and ``camera_residual_px``, their median reprojection residual (``None`` for none)."""
    dist = np.asarray(fit.camera_residual_px)  # (C, D), NaN where the camera does not support the dot
    if dist.shape[0] == 0:
        return {}
    finite = np.isfinite(dist)
    medians = [float(np.median(row[ok])) if ok.any() else None for row, ok in zip(dist, finite, strict=True)]
    return {"camera_dots": [int(n) for n in finite.sum(axis=1)], "camera_residual_px": medians}


def _gray(image: Image) -> NDArray[np.float32]:
    """RGB uint8 → grey float32 in [0, 1] (ITU-R 601 weights, as OpenCV; ~10× faster than numpy)."""
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) * np.float32(1.0 / 255.0)


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


@dataclass(frozen=True, slots=True, eq=False)
class ChunkResult:
    """Results of a contiguous run of frames, as arrays plus per-frame records."""

    frames: NDArray[np.int64]
    positions_m: NDArray[np.float64]
    status: NDArray[np.int8]
    n_cams: NDArray[np.int16]
    residual_px: NDArray[np.float64]
    residual_mm: NDArray[np.float64]
    records: tuple[dict[str, Any], ...]


def residual_mm_of(fit: TapeFit, rig: Rig) -> NDArray[np.float64]:
    """Back-project pixel residuals to mm at the dot: residual · depth / focal, mean over cameras."""
    depth = np.stack([cam.depth_m(fit.positions_m) / cam.matrix[0, 0] for cam in rig])  # (C, D) m/px
    with np.errstate(invalid="ignore"):
        scale = np.nanmean(np.where(depth > 0, depth, np.nan), axis=0)
    return np.asarray(fit.residual_px * scale * 1000.0, dtype=float)


def run_frame(pipeline: FramePipeline, index: int, images: Sequence[Image], previous: TapeFit | None, *,
              force_warm: bool = False) -> FrameResult:
    """:meth:`FramePipeline.run`, with any error but a misconfiguration recorded as the frame's failure."""
    try:
        return pipeline.run(index, images, previous, force_warm=force_warm)
    except (PluginError, ConfigError):
        raise  # the whole run is misconfigured: stop at once
    except SpinemocapError as exc:
        return FrameResult(index, None, f"{type(exc).__name__}: {exc}")
    except Exception as exc:  # a bug in one frame must not lose the run; debug re-raises
        if os.environ.get("SPINEMOCAP_DEBUG") == "1":
            raise
        return FrameResult(index, None, f"internal error ({type(exc).__name__}): {exc}")


def _cold_started(result: FrameResult) -> bool:
    """A frame fitted without a warm start (its template came from the search), or whose fit failed."""
    if result.fit is None:
        return result.reason == "model fit failed"
    return result.fit.template_source == "search"


def _refit_from(pipeline: FramePipeline, images: Sequence[Image], result: FrameResult,
               other: TapeFit | None, *, what: str) -> FrameResult:
    """``result`` of a cold-started frame, or its refit with the warm start from ``other`` (a
    neighbouring frame's fit) forced, when that explains the frame better (a lower MRF2 energy, or
    a fit where there was none); ``what`` names the neighbour in the record."""
    if other is None:
        return result
    again = run_frame(pipeline, result.frame, images, other, force_warm=True)
    if again.fit is None:
        return result
    energy = again.fit.energies.get("mrf2", np.inf)
    if result.fit is not None and not energy < result.fit.energies.get("mrf2", np.inf):
        return result
    diagnostics = {**again.diagnostics, f"refit_from_{what}": True}
    timings = {k: again.timings_s.get(k, 0.0) + result.timings_s.get(k, 0.0)
               for k in set(again.timings_s) | set(result.timings_s)}
    return FrameResult(result.frame, again.fit, again.reason, diagnostics, timings)


def track_chunk(session_path: str, config: TrackConfig, frames: Sequence[int], pipeline: FramePipeline,
                on_frame: Callable[[FrameResult], None] | None = None) -> ChunkResult:
    """Track ``frames`` (contiguous work unit) of a session; warm-started within the chunk if temporal."""
    from spinemocap.io.session import FrameReadError, open_session_for

    with open_session_for(session_path, config) as session:
        n_dots = pipeline.layout.n_dots
        t = len(frames)
        positions = np.full((t, n_dots, 3), np.nan)
        status = np.zeros((t, n_dots), np.int8)
        n_cams = np.zeros((t, n_dots), np.int16)
        residual_px = np.full((t, n_dots), np.nan)
        residual_mm = np.full((t, n_dots), np.nan)
        records: list[dict[str, Any]] = []

        def commit(row: int, result: FrameResult) -> None:
            if result.fit is not None:
                fit = result.fit
                positions[row] = fit.positions_m
                status[row] = fit.status
                n_cams[row] = fit.n_cams
                residual_px[row] = fit.residual_px
                residual_mm[row] = residual_mm_of(fit, pipeline.rig)
            records.append({"frame": int(result.frame), "state": "ok" if result.ok else "failed",
                            "reason": result.reason, "diagnostics": _plain(result.diagnostics),
                            "timings_s": {k: float(v) for k, v in result.timings_s.items()}})
            if on_frame is not None:
                on_frame(result)

        previous: TapeFit | None = None
        pending: tuple[int, Sequence[Image], FrameResult] | None = None  # a cold-started frame, refitted next
        for row, (index, images) in enumerate(session.iter_frames(list(frames))):
            if isinstance(images, FrameReadError):
                result = FrameResult(index, None, f"unreadable frame: {images}")
            else:
                result = run_frame(pipeline, index, images, previous if config.temporal else None)
                if pipeline.warm_mrf is not None and previous is not None and _cold_started(result):
                    result = _refit_from(pipeline, images, result, previous, what="previous")
            if pending is not None:
                commit(pending[0], _refit_from(pipeline, pending[1], pending[2], result.fit, what="next"))
                pending = None
            if config.temporal and config.backward_refit and not isinstance(images, FrameReadError) \
                    and _cold_started(result):
                pending = (row, tuple(np.array(image, copy=True) for image in images), result)
            else:
                commit(row, result)
            if result.fit is not None:
                previous = result.fit
        if pending is not None:
            commit(pending[0], pending[2])
        return ChunkResult(np.asarray(list(frames), dtype=np.int64), positions, status, n_cams, residual_px,
                           residual_mm, tuple(records))
