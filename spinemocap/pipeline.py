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
from contextlib import ExitStack, closing
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.config import TrackConfig
from spinemocap.errors import ConfigError, PluginError, SpinemocapError
from spinemocap.geometry import Rig
from spinemocap.io.session import Session
from spinemocap.layout import TapeLayout
from spinemocap.plugin.protocols import DotDetector, LpSolver, MrfVariant, TapeDetector
from spinemocap.stages.grey import GreyOnDemand, grey_image
from spinemocap.stages.roi import RegionParams, RegionPredictor, detect_frame_in_regions
from spinemocap.stages.skip_lp import SkipParams, predict_positions, select_from_previous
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


@dataclass(slots=True)
class ChunkMemory:
    """What the frames of a chunk pass on in temporal mode (docs/tracking.md#speed): the predicted
    tape regions, the last two fits of consecutive frames and the frames since the LP last ran."""

    regions: RegionPredictor | None = None
    fits: list[tuple[int, TapeFit]] = field(default_factory=list)
    frames_since_lp: int = 0

    def remember(self, frame: int, fit: TapeFit | None) -> None:
        if fit is None or not fit.ok:
            self.fits.clear()
            if self.regions is not None:
                self.regions.reset()  # a failed frame: search the whole images next
            return
        self.fits = [*self.fits[-1:], (frame, fit)]

    def replace(self, frame: int, fit: TapeFit) -> None:
        """``frame``'s fit, refitted: it replaces the one remembered (a refit that won)."""
        if self.fits and self.fits[-1][0] == frame and fit.ok:
            self.fits[-1] = (frame, fit)

    def predicted(self, frame: int, skip: SkipParams) -> NDArray[np.float64] | None:
        """Where the dots are expected in ``frame`` (constant velocity), or None: run the LP."""
        if not self.fits or self.fits[-1][0] != frame - 1 or self.frames_since_lp >= skip.recheck_frames - 1:
            return None
        before = self.fits[0][1].positions_m if len(self.fits) == 2 and self.fits[0][0] == frame - 2 else None
        return predict_positions(self.fits[-1][1].positions_m, before)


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
        speed = config.speed
        self.region_params = RegionParams(margin=speed.roi_margin, margin_px=speed.roi_margin_px,
                                          refresh_frames=speed.roi_refresh_frames,
                                          absent_frames=speed.roi_absent_frames) if speed.roi else None
        self.skip_params = SkipParams(recheck_frames=speed.skip_lp_recheck_frames) if speed.skip_lp else None

    def new_memory(self) -> ChunkMemory | None:
        """What the frames of one chunk pass on to the next (temporal mode), None in per-frame mode."""
        if not self.config.temporal:
            return None
        regions = None if self.region_params is None else RegionPredictor(len(self.rig), self.region_params)
        return ChunkMemory(regions=regions)

    def run(self, frame: int, images: Sequence[Image], previous: TapeFit | None = None,
            memory: ChunkMemory | None = None, *, force_warm: bool = False) -> FrameResult:
        """Track one frame; ``previous`` warm-starts the fit, ``memory`` (:meth:`new_memory`) enables
        the temporal shortcuts of ``config.speed`` and is updated; ``force_warm`` takes the previous
        fit as the template even when it explains few of the frame's points (with ``warm_mrf``)."""
        result = self._run(frame, images, previous, memory, force_warm)
        if memory is not None:
            memory.remember(frame, result.fit)
        return result

    def _run(self, frame: int, images: Sequence[Image], previous: TapeFit | None,
             memory: ChunkMemory | None, force_warm: bool = False) -> FrameResult:
        from spinemocap.stages.candidates import triangulate_candidates
        from spinemocap.stages.detect import detect_frame
        from spinemocap.stages.edges import select_edges
        from spinemocap.stages.fit.problem import FitProblem

        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        diagnostics: dict[str, Any] = {}
        images = [_read_only(image) for image in images]
        if memory is not None and memory.regions is not None:
            detections, in_region = detect_frame_in_regions(images, self.tape_detector, self.dot_detector,
                                                            memory.regions)
            diagnostics["roi_cameras"] = int(sum(in_region))
        else:
            detections = detect_frame(images, self.tape_detector, self.dot_detector, keep_masks=True)
        t1 = time.perf_counter()
        timings["detect"] = t1 - t0
        n_blobs = [len(d) for d in detections.dots]
        diagnostics["blobs"] = n_blobs
        if sum(1 for n in n_blobs if n > 0) < 2:
            return FrameResult(frame, None, "no tape: fewer than two cameras found holes", diagnostics, timings)
        points = triangulate_candidates(self.rig, detections, self.candidate_params)
        t2 = time.perf_counter()
        timings["candidates"] = t2 - t1
        selection = None
        skip = self.skip_params
        predicted = None if memory is None or skip is None else memory.predicted(frame, skip)
        if predicted is not None and skip is not None:
            selection = select_from_previous(points, self.layout, predicted, self.edge_params, skip)
        if selection is None:
            selection = select_edges(points, self.layout, self.solver, self.edge_params)
            if memory is not None:
                memory.frames_since_lp = 0
        elif memory is not None:
            memory.frames_since_lp += 1
        t3 = time.perf_counter()
        timings["edges"] = t3 - t2
        diagnostics.update({k: _plain(v) for k, v in selection.diagnostics.items()})
        if not selection.selected.any():
            status = "not_run" if selection.lp_status is None else selection.lp_status.value
            return FrameResult(frame, None, f"no tape edges selected (LP: {status})", diagnostics, timings)
        gray = tuple(GreyOnDemand(im) if self.config.speed.grey_on_demand else _gray(im) for im in images)
        t_gray = time.perf_counter()
        timings["grey"] = t_gray - t3
        t3 = t_gray
        problem = FitProblem(layout=self.layout, rig=self.rig, selection=selection, detections=detections,
                             images_gray=gray, masks=detections.masks,  # type: ignore[arg-type]
                             up_axis=self.config.up_axis)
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
    return grey_image(image)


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


def run_frame(pipeline: FramePipeline, index: int, images: Sequence[Image], previous: TapeFit | None,
              memory: ChunkMemory | None = None, *, force_warm: bool = False) -> FrameResult:
    """:meth:`FramePipeline.run`, with any error but a misconfiguration recorded as the frame's failure."""
    try:
        return pipeline.run(index, images, previous, memory, force_warm=force_warm)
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
    from spinemocap.io.prefetch import prefetch
    from spinemocap.io.session import FrameReadError, open_session_for

    # the reader thread is stopped (ExitStack) before the session's videos are released
    with open_session_for(session_path, config) as session, ExitStack() as stack:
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
        memory = pipeline.new_memory()  # the temporal shortcuts' state (the refit below does not use it)
        reading = session.iter_frames(list(frames))
        if config.speed.reader_thread:
            reading = stack.enter_context(closing(prefetch(reading)))
        pending: tuple[int, Sequence[Image], FrameResult] | None = None  # a cold-started frame, refitted next
        for row, (index, images) in enumerate(reading):
            if isinstance(images, FrameReadError):
                result = FrameResult(index, None, f"unreadable frame: {images}")
            else:
                result = run_frame(pipeline, index, images, previous if config.temporal else None, memory)
                if pipeline.warm_mrf is not None and previous is not None and _cold_started(result):
                    result = _refit_from(pipeline, images, result, previous, what="previous")
                    if memory is not None and result.fit is not None:
                        memory.replace(index, result.fit)
            if memory is not None and result.fit is None:
                memory.remember(index, None)  # unreadable or raised: the next frame starts afresh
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


def _read_only(image: Image) -> Image:
    """A read-only view of ``image``: no stage changes a frame, and what one detector measured of it
    (its noise level) another may reuse."""
    view = np.asarray(image).view()
    view.flags.writeable = False
    return view
