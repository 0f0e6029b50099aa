"""Tracking a whole session: chunks, executors, resume, assembly of the track file.

Work is split into contiguous chunks of ``config.chunk_frames`` frames. Each finished chunk is saved
atomically in ``<TRACK>.partial/``; rerunning the same command after Ctrl-C or a kill loads the
finished chunks and computes only the rest, so the final track equals an uninterrupted run's.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
import shutil
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spinemocap.calibration.scale import TapeScale
from spinemocap.config import TrackConfig
from spinemocap.errors import ConfigError, Interrupted, OutputError, UserInterrupt
from spinemocap.geometry import Rig
from spinemocap.io._files import NpzReader, array_bytes_bound, float_array, integer_array
from spinemocap.io.atomic import fsync_path, write_atomic, write_text_atomic
from spinemocap.io.layout_file import layout_to_json, resolve_layout
from spinemocap.io.lock import output_lock
from spinemocap.io.outputs import check_output_file
from spinemocap.io.session import log_session, open_session_for
from spinemocap.io.track import FrameRecord, Track, make_meta, write_track
from spinemocap.layout import TapeLayout
from spinemocap.pipeline import (
    ChunkResult,
    FramePipeline,
    Implementations,
    learn_from_session,
    track_chunk,
)
from spinemocap.plugin.registry import Registry
from spinemocap.stages.temporal import fill_gaps
from spinemocap.types import DotStatus

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Progress:
    done: int
    total: int
    failed: int
    resumed: int = 0


ProgressCallback = Callable[[Progress], None]


def _chunks(frames: range, size: int) -> list[list[int]]:
    items = list(frames)
    return [items[i: i + size] for i in range(0, len(items), size)]


def _fingerprint(session: Path, config: TrackConfig, layout_json: str, calibration: str) -> str:
    payload = json.dumps({"session": str(session.resolve()), "config": _work_config(config),
                          "layout": layout_json, "calibration": calibration}, sort_keys=True)
    return hashlib.sha256(payload.encode()).hexdigest()


def _work_config(config: TrackConfig) -> dict[str, Any]:
    """The config fields that change results (not how the work is executed)."""
    return config.model_dump(exclude={"jobs", "executor", "scheduler"}, mode="json")


def _save_chunk(path: Path, chunk: ChunkResult, fingerprint: str) -> None:
    """Save a finished chunk durably (fsynced, renamed into place), tied to the run's fingerprint."""
    records = np.frombuffer(json.dumps(list(chunk.records)).encode(), dtype=np.uint8)
    stamp = np.frombuffer(fingerprint.encode("ascii"), dtype=np.uint8)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as handle:
            np.savez(handle, fingerprint=stamp, frames=chunk.frames, positions_m=chunk.positions_m,
                     status=chunk.status, n_cams=chunk.n_cams, residual_px=chunk.residual_px,
                     residual_mm=chunk.residual_mm, records=records)

    write_atomic(path, write)


class _BadChunk(Exception):
    """A chunk file that is not a finished chunk of this run (it is recomputed)."""


def _load_chunk(path: Path, *, fingerprint: str, frames: Sequence[int], n_dots: int) -> ChunkResult | None:
    """A finished chunk of this run, validated; None if absent, damaged, or from another configuration.

    A chunk is accepted only when it carries this run's fingerprint, lists exactly ``frames``, and
    every array has its shape and valid values; anything else (an empty or truncated file left by a
    power loss, a chunk of another configuration) is removed and recomputed.
    """
    if not path.exists() and not path.is_symlink():
        return None
    try:
        return _read_chunk(path, fingerprint=fingerprint, frames=frames, n_dots=n_dots)
    except (_BadChunk, OSError, ValueError):
        try:
            path.unlink()
        except OSError:
            pass
        return None


def _read_chunk(path: Path, *, fingerprint: str, frames: Sequence[int], n_dots: int) -> ChunkResult:
    from spinemocap.errors import InputError
    from spinemocap.types import DotStatus

    if path.is_symlink() or not path.is_file():
        raise _BadChunk("not a regular file")
    t = len(frames)
    raw = path.read_bytes()
    try:
        archive = NpzReader(raw, path=path, error=InputError, kind="chunk")
        stamp = archive.array("fingerprint", max_bytes=array_bytes_bound((64,), 1))
        if stamp.dtype != np.uint8 or stamp.tobytes() != fingerprint.encode("ascii"):
            raise _BadChunk("another run's chunk")
        shapes = {"frames": (t,), "positions_m": (t, n_dots, 3), "status": (t, n_dots), "n_cams": (t, n_dots),
                  "residual_px": (t, n_dots), "residual_mm": (t, n_dots)}
        arrays = {name: archive.array(name, max_bytes=array_bytes_bound(want)) for name, want in shapes.items()}
        if any(arrays[name].shape != want for name, want in shapes.items()):
            raise _BadChunk("shapes")
        got_frames = integer_array(arrays["frames"], "frames", path=path, error=InputError, dtype=np.int64, low=0)
        if got_frames.tolist() != list(frames):
            raise _BadChunk("frames")
        status = integer_array(arrays["status"], "status", path=path, error=InputError, dtype=np.int8, low=0,
                               high=len(DotStatus) - 1)
        n_cams = integer_array(arrays["n_cams"], "n_cams", path=path, error=InputError, dtype=np.int16, low=0)
        floats = {name: float_array(arrays[name], name, path=path, error=InputError, non_negative=name != "positions_m")
                  for name in ("positions_m", "residual_px", "residual_mm")}
        records_raw = archive.array("records", max_bytes=array_bytes_bound((t, 1_000_000), 1))
    except InputError as exc:
        raise _BadChunk(str(exc)) from None
    if records_raw.dtype != np.uint8 or records_raw.ndim != 1:
        raise _BadChunk("records")
    try:
        records = json.loads(records_raw.tobytes())
        checked = [FrameRecord.model_validate(r) for r in records] if isinstance(records, list) else None
    except (ValueError, RecursionError, UnicodeDecodeError):
        raise _BadChunk("records") from None
    if checked is None or [r.frame for r in checked] != list(frames):
        raise _BadChunk("records")
    return ChunkResult(got_frames, floats["positions_m"], status, n_cams, floats["residual_px"],
                       floats["residual_mm"], tuple(records))


def _build(kind: str, factory: Callable[..., Any], options: dict[str, Any], name: str) -> Any:
    try:
        return factory(**options)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{kind} {name!r}: bad options {sorted(options)}: {exc}") from None


def build_tape_detector(config: TrackConfig, registry: Registry) -> Any:
    """The configured tape detector, not yet adapted to a session."""
    return _build("tape detector", registry.tape_detectors.get(config.tape_detector).factory,
                  config.tape_detector_options, config.tape_detector)


def build_pipeline(config: TrackConfig, rig: Rig, layout: TapeLayout, registry: Registry, *,
                   tape_detector: Any = None) -> FramePipeline:
    """The configured stage implementations, from ``registry``, ready to run frames."""
    implementations = Implementations(
        tape_detector=tape_detector if tape_detector is not None else build_tape_detector(config, registry),
        dot_detector=_build("dot detector", registry.dot_detectors.get(config.dot_detector).factory,
                            config.dot_detector_options, config.dot_detector),
        solver=_build("solver", registry.solvers.get(config.solver).factory, {}, config.solver),
        mrf=_build("MRF variant", registry.mrf_variants.get(config.mrf).factory, config.mrf_options, config.mrf),
        warm_mrf=_warm_variant(config, registry),
    )
    return FramePipeline(config, rig, layout, implementations)


def _warm_variant(config: TrackConfig, registry: Registry) -> Any:
    """The configured MRF variant accepting any warm start (``template.warm_min_fraction = 0``), for
    the temporal refits of cold-started frames; None in per-frame mode, without ``backward_refit``,
    or for a variant without that option."""
    if not (config.temporal and config.backward_refit):
        return None
    options = {**config.mrf_options}
    options["template"] = {**options.get("template", {}), "warm_min_fraction": 0.0}
    try:
        return registry.mrf_variants.get(config.mrf).factory(**options)
    except (TypeError, ValueError):
        return None


def _session_pipeline(session: str | Path, config: TrackConfig, registry: Registry, *,
                      tape_detector: Any = None) -> FramePipeline:
    with open_session_for(session, config) as s:
        rig = s.rig
    layout = resolve_layout(config.layout, rows=config.rows, layouts=registry.layouts)
    return build_pipeline(config, rig, layout, registry, tape_detector=tape_detector)


_WORKER_PIPELINE: dict[tuple[str, str, str], FramePipeline] = {}


def _worker_chunk(session: str, config_json: str, frames: list[int], tape_detector: bytes | None = None) -> ChunkResult:
    """Process-pool / Dask task: build the registry and pipeline once per worker process, then run a chunk.

    ``tape_detector`` is the learned detector, pickled once by the parent: the worker keys its
    cached pipeline on those bytes and unpickles them only when it builds one (an unpickled
    object is new with every task, so keying on it rebuilt the pipeline for every chunk).
    """
    import cv2

    cv2.setNumThreads(1)
    config = TrackConfig.model_validate_json(config_json)
    key = (session, config_json, hashlib.sha256(tape_detector).hexdigest() if tape_detector is not None else "")
    pipeline = _WORKER_PIPELINE.get(key)
    if pipeline is None:
        detector = pickle.loads(tape_detector) if tape_detector is not None else None
        pipeline = _session_pipeline(session, config, Registry.load(), tape_detector=detector)
        _WORKER_PIPELINE.clear()
        _WORKER_PIPELINE[key] = pipeline
    return track_chunk(session, config, frames, pipeline)


def session_rate_hz(session: Any, config: TrackConfig) -> float | None:
    """``--fps``, else the session's rate, else None: tracking needs no rate; the track stores it as
    unknown and the steps that need one (a temporal filter here, export) ask for ``--fps``."""
    if config.fps is not None:
        return config.fps
    if session.fps:
        return float(session.fps)
    return None


def run_track(session_path: str | Path, out_path: str | Path, config: TrackConfig, *,
              progress: ProgressCallback | None = None, restart: bool = False,
              registry: Registry | None = None) -> Track:
    """Track a session and write the track file; resumes a partial run of the same command.

    ``registry`` gives the plugins (built with :meth:`Registry.load` when not given); worker
    processes build their own. The output is checked and locked before any work (a second run on
    the same output fails at once); Ctrl-C raises :class:`~spinemocap.errors.Interrupted` saying
    how to resume.
    """
    session_path = Path(session_path)
    out_path = Path(out_path)
    check_output_file(out_path, option="--output")
    partial = out_path.with_name(out_path.name + ".partial")
    if partial.is_symlink() or (partial.exists() and not partial.is_dir()):
        raise OutputError(f"{partial.name} (where a partial run is kept) is not a folder this program made "
                          "(a file or a symbolic link); move it away", path=partial)
    registry = Registry.load() if registry is None else registry
    with open_session_for(session_path, config) as session:
        rig = session.rig
        rate_hz = session_rate_hz(session, config)
        frames = config.frames.indices(session.n_frames)
        log_session(session, fps_option=config.fps)
    if len(frames) == 0:
        raise ConfigError(f"no frames to track: range {config.frames.start}:{config.frames.stop} is outside "
                          f"the session's {session.n_frames} frames")
    check_filter(config, rate_hz)
    layout = resolve_layout(config.layout, rows=config.rows, layouts=registry.layouts)
    log.info("tracking %s: %d frames (%d:%d:%d of %d), cameras %s, layout %s, frame rate %s", session_path,
             len(frames), frames.start, frames.stop, frames.step, session.n_frames, ", ".join(rig.names), layout.name,
             "unknown" if rate_hz is None else f"{rate_hz:g} Hz")
    log.debug("tracking configuration: %s", json.dumps(_work_config(config), sort_keys=True))
    from spinemocap.io.calibration import rig_to_toml

    fingerprint = _fingerprint(session_path, config, layout_to_json(layout), rig_to_toml(rig))
    with output_lock(out_path):
        return _run_locked(session_path, out_path, partial, config, fingerprint, rig, rate_hz, frames, layout,
                           registry, progress=progress, restart=restart)


def check_filter(config: TrackConfig, rate_hz: float | None) -> None:
    """Raise :class:`ConfigError` naming ``filter.cutoff_hz`` if the filter cannot run at this rate
    (or there is no rate: the session states none and ``--fps`` was not given)."""
    if config.filter is None:
        return
    from spinemocap.filtering import butterworth_sos

    if rate_hz is None:
        raise ConfigError(f"filter.cutoff_hz = {config.filter.cutoff_hz:g} Hz needs the frame rate, and the session "
                          "states none (image folders and no 'fps' in the calibration's [metadata]); give it with "
                          "--fps")
    try:
        butterworth_sos(rate_hz / config.frames.step, config.filter.cutoff_hz, config.filter.order)
    except ValueError as exc:
        raise ConfigError(f"filter.cutoff_hz = {config.filter.cutoff_hz:g}: {exc}") from None


def _run_locked(session_path: Path, out_path: Path, partial: Path, config: TrackConfig, fingerprint: str, rig: Rig,
                rate_hz: float | None, frames: range, layout: TapeLayout, registry: Registry, *,
                progress: ProgressCallback | None, restart: bool) -> Track:
    if restart and partial.exists():
        shutil.rmtree(partial)
    stamp = partial / "run.json"
    if partial.exists():
        try:
            same = json.loads(stamp.read_text())["fingerprint"] == fingerprint
        except (OSError, ValueError, KeyError, TypeError):
            same = False
        if not same:
            shutil.rmtree(partial)
    partial.mkdir(parents=True, exist_ok=True)
    write_text_atomic(stamp, json.dumps({"fingerprint": fingerprint, "config": _work_config(config)}))

    tape_detector, learn_note = session_tape_detector(session_path, config, frames, registry)
    if config.check_tape_scale:
        check_session_tape_scale(session_path, config, frames, layout, registry, tape_detector=tape_detector)
    chunks = _chunks(frames, config.chunk_frames)
    done: dict[int, ChunkResult] = {}
    for chunk in chunks:
        loaded = _load_chunk(partial / f"chunk_{chunk[0]:09d}.npz", fingerprint=fingerprint, frames=chunk,
                             n_dots=layout.n_dots)
        if loaded is not None:
            done[chunk[0]] = loaded
    resumed = sum(len(c.frames) for c in done.values())
    todo = [c for c in chunks if c[0] not in done]
    if resumed:
        log.info("resuming: %d of %d frames are already done in %s", resumed, len(frames), partial)
    log.debug("%d chunks of up to %d frames to run (executor %s, %d jobs)", len(todo), config.chunk_frames,
              config.executor, config.jobs)

    def report() -> None:
        if progress is not None:
            n = sum(len(c.frames) for c in done.values())
            failed = sum(1 for c in done.values() for r in c.records if r["state"] == "failed")
            progress(Progress(n, len(frames), failed, resumed))

    report()
    live = {"frames": 0, "failed": 0}

    def on_frame(result: Any) -> None:  # serial runs report every frame, not just every chunk
        live["frames"] += 1
        live["failed"] += 0 if result.ok else 1
        if progress is not None:
            n = sum(len(c.frames) for c in done.values()) + live["frames"]
            failed = sum(1 for c in done.values() for r in c.records if r["state"] == "failed") + live["failed"]
            progress(Progress(n, len(frames), failed, resumed))

    try:
        for chunk_result in _execute(session_path, config, todo, registry, layout, progress_frame=on_frame,
                                     tape_detector=tape_detector):
            live["frames"] = live["failed"] = 0
            _save_chunk(partial / f"chunk_{int(chunk_result.frames[0]):09d}.npz", chunk_result, fingerprint)
            log_chunk(chunk_result)
            done[int(chunk_result.frames[0])] = chunk_result
            report()
    except (KeyboardInterrupt, UserInterrupt):
        saved = sum(len(c.frames) for c in done.values())
        raise Interrupted(f"interrupted: {saved} of {len(frames)} frames are saved in {partial}; run the same "
                          "command again to resume (--restart starts over)") from None

    ordered = [done[c[0]] for c in chunks]
    positions = np.concatenate([c.positions_m for c in ordered])
    status = np.concatenate([c.status for c in ordered])
    if config.temporal:
        before = int(np.sum(status == DotStatus.GAP_FILLED))
        positions, status = fill_gaps(positions, status, max_gap_frames=config.max_gap_frames)
        log.debug("gap filling (up to %d frames): %d dot-frames filled", config.max_gap_frames,
                  int(np.sum(status == DotStatus.GAP_FILLED)) - before)
    if config.filter is not None and rate_hz is not None:  # check_filter refused a filter without a rate
        from spinemocap.filtering import butterworth_zero_lag

        log.debug("low-pass filter: %g Hz, order %d, at %g Hz", config.filter.cutoff_hz, config.filter.order,
                  rate_hz / config.frames.step)

        positions = butterworth_zero_lag(positions, rate_hz / config.frames.step, config.filter.cutoff_hz,
                                         order=config.filter.order)
    records = [FrameRecord.model_validate(r) for c in ordered for r in c.records]
    _log_summary(records, status)
    meta = make_meta(session=session_path, rate_hz=rate_hz, up_axis=config.up_axis, layout=layout, rig=rig,
                     config={**config.model_dump(mode="json"), "tape_detector_adaptation": learn_note},
                     frames=records)
    track = Track(meta=meta, frames=np.concatenate([c.frames for c in ordered]), positions_m=positions,
                  status=status, n_cams=np.concatenate([c.n_cams for c in ordered]),
                  residual_px=np.concatenate([c.residual_px for c in ordered]),
                  residual_mm=np.concatenate([c.residual_mm for c in ordered]))
    write_track(out_path, track)
    log.info("wrote %s", out_path)
    shutil.rmtree(partial, ignore_errors=True)
    fsync_path(out_path.parent)
    return track


def log_chunk(chunk: ChunkResult) -> None:
    """Log a finished chunk: each failed frame with its reason (info), the chunk's stage times (debug).

    Logged in the process that collects the chunks, so it works for every executor (worker processes
    and Dask workers do not share the command's log handlers).
    """
    failed = [r for r in chunk.records if r["state"] == "failed"]
    for record in failed:
        log.info("frame %d failed: %s", record["frame"], record["reason"])
    if log.isEnabledFor(logging.DEBUG) and len(chunk.frames):
        times: dict[str, float] = {}
        for record in chunk.records:
            for stage, seconds in record["timings_s"].items():
                times[stage] = times.get(stage, 0.0) + seconds
        n = len(chunk.records)
        per_frame = ", ".join(f"{stage} {1000 * total / n:.0f}" for stage, total in times.items())
        log.debug("frames %d–%d: %d tracked, %d failed; ms per frame: %s", int(chunk.frames[0]),
                  int(chunk.frames[-1]), n - len(failed), len(failed), per_frame or "none")


def _log_summary(records: Sequence[FrameRecord], status: np.ndarray) -> None:
    failed = [r for r in records if r.state == "failed"]
    counts = {s.name.lower(): int(np.sum(status == s)) for s in DotStatus}
    log.info("tracked %d of %d frames (%d failed); dot-frames by status: %s", len(records) - len(failed),
             len(records), len(failed), ", ".join(f"{k} {v}" for k, v in counts.items()))
    reasons: dict[str, int] = {}
    for record in failed:
        reasons[record.reason] = reasons.get(record.reason, 0) + 1
    for reason, n in sorted(reasons.items(), key=lambda item: -item[1]):
        log.debug("failed ×%d: %s", n, reason)


def session_tape_detector(session_path: Path, config: TrackConfig, frames: Sequence[int],
                          registry: Registry) -> tuple[Any, str]:
    """Build the tape detector and (if configured) learn it from a few evenly spaced frames.

    The learned detector is sent to every worker (processes, Dask) as it is.
    """
    detector = build_tape_detector(config, registry)
    if not config.learn_tape_colour or "weights" in config.tape_detector_options:
        return detector, "none (disabled or weights given)"
    with open_session_for(session_path, config) as session:
        detector, note = learn_from_session(detector, session, frames, config.learn_frames)
    if note.startswith("not learned"):
        log.warning("tape detector %s: %s; tracking with its default colours", config.tape_detector, note)
    else:
        log.info("tape detector %s: %s", config.tape_detector, note)
    return detector, note


def check_session_tape_scale(session_path: Path, config: TrackConfig, frames: Sequence[int], layout: TapeLayout,
                             registry: Registry, *, tape_detector: Any = None, n_frames: int = 3) -> TapeScale | None:
    """Measure the tape in ``n_frames`` evenly spaced frames with the session's calibration and fail with
    the fix (``--translation-unit``) when its holes are implausibly far from the layout's spacing
    (:mod:`spinemocap.calibration.scale`); frames without enough holes say nothing. Returns the measurement."""
    from spinemocap.calibration.scale import check_tape_scale, measure_tape_scale
    from spinemocap.io.session import FrameReadError
    from spinemocap.stages.candidates import triangulate_candidates
    from spinemocap.stages.detect import detect_frame

    spots = np.rint(np.linspace(0, len(frames) - 1, min(n_frames, len(frames)))).astype(int)
    picks = sorted({frames[k] for k in spots})
    measured = []
    with open_session_for(session_path, config) as session:
        pipeline = build_pipeline(config, session.rig, layout, registry, tape_detector=tape_detector)
        for _, images in session.iter_frames(picks):
            if isinstance(images, FrameReadError):
                continue
            found = detect_frame(images, pipeline.tape_detector, pipeline.dot_detector)
            if sum(1 for d in found.dots if len(d)) >= 2:
                measured.append((found, triangulate_candidates(session.rig, found, pipeline.candidate_params)))
        scale = measure_tape_scale(session.rig, layout, measured)
    calibration = config.calibration if config.calibration is not None else str(session_path / "calibration.toml")
    check_tape_scale(scale, translation_unit=config.translation_unit, calibration=calibration)
    return scale


def _execute(session: Path, config: TrackConfig, chunks: list[list[int]], registry: Registry, layout: TapeLayout,
             progress_frame: Callable[[Any], None] | None, tape_detector: Any = None) -> Iterator[ChunkResult]:
    if not chunks:
        return
    config_json = config.model_dump_json()
    if config.executor == "dask":
        yield from _execute_dask(str(session), config, config_json, chunks, tape_detector)
        return
    if config.jobs == 1:
        with open_session_for(session, config) as s:
            rig = s.rig
        pipeline = build_pipeline(config, rig, layout, registry, tape_detector=tape_detector)
        for chunk in chunks:
            yield track_chunk(str(session), config, chunk, pipeline, on_frame=progress_frame)
        return
    import multiprocessing

    detector_bytes = _pickled(tape_detector)
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=config.jobs, mp_context=context, initializer=_worker_init,
                               initargs=(os.getpid(),))
    try:
        pending: set[Future[ChunkResult]] = {
            pool.submit(_worker_chunk, str(session), config_json, c, detector_bytes) for c in chunks
        }
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                yield future.result()
    except BaseException:
        # Ctrl-C, an error, or the consumer stopped: do not wait for running chunks; stop the workers.
        workers = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for worker in workers:
            worker.terminate()
        for worker in workers:
            worker.join(5)
        raise
    pool.shutdown(wait=True)


def _pickled(value: Any) -> bytes | None:
    return None if value is None else pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)


_PARENT_POLL_S = 0.5


def _worker_init(parent_pid: int) -> None:
    """In each worker process: ignore Ctrl-C (the parent handles it) and exit when the parent is gone.

    A parent killed with ``kill -9`` cannot stop its workers; each worker watches its parent and
    exits within ``_PARENT_POLL_S`` once it has died (its parent process id changes).
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        import time

        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(_PARENT_POLL_S)

    threading.Thread(target=watch, name="spinemocap-parent-watch", daemon=True).start()


def _execute_dask(session: str, config: TrackConfig, config_json: str, chunks: list[list[int]],
                  tape_detector: Any = None) -> Iterator[ChunkResult]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError("executor 'dask' needs the dask extra: pip install 'spinemocap[dask]'") from None
    if not config.scheduler:
        raise ConfigError("executor 'dask' needs --scheduler ADDRESS (e.g. tcp://127.0.0.1:8786)")
    try:
        client = Client(config.scheduler, timeout=10)
    except OSError as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {config.scheduler}: {exc}") from None
    try:
        detector_bytes = _pickled(tape_detector)
        futures = [client.submit(_worker_chunk, session, config_json, c, detector_bytes, pure=False) for c in chunks]
        for future in as_completed(futures):
            yield future.result()
    finally:
        client.close()
