"""Tracking a whole session: chunks, executors, resume, assembly of the track file.

Work is split into contiguous chunks of ``config.chunk_frames`` frames. Each finished chunk is saved
atomically in ``<TRACK>.partial/``; rerunning the same command after Ctrl-C or a kill loads the
finished chunks and computes only the rest, so the final track equals an uninterrupted run's.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spinemocap.config import TrackConfig
from spinemocap.errors import ConfigError, SessionError
from spinemocap.geometry import Rig
from spinemocap.io.atomic import write_atomic, write_text_atomic
from spinemocap.io.layout_file import layout_to_json, resolve_layout
from spinemocap.io.session import open_session_for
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


def _save_chunk(path: Path, chunk: ChunkResult) -> None:
    records = np.frombuffer(json.dumps(list(chunk.records)).encode(), dtype=np.uint8)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as handle:
            np.savez(handle, frames=chunk.frames, positions_m=chunk.positions_m, status=chunk.status,
                     n_cams=chunk.n_cams, residual_px=chunk.residual_px, residual_mm=chunk.residual_mm,
                     records=records)

    write_atomic(path, write)


def _load_chunk(path: Path) -> ChunkResult | None:
    try:
        with np.load(path, allow_pickle=False) as data:
            return ChunkResult(data["frames"], data["positions_m"], data["status"], data["n_cams"],
                               data["residual_px"], data["residual_mm"],
                               tuple(json.loads(data["records"].tobytes())))
    except (OSError, ValueError, KeyError):
        return None  # an unfinished or damaged chunk is simply recomputed


def _build(kind: str, factory: Callable[..., Any], options: dict[str, Any], name: str) -> Any:
    try:
        return factory(**options)
    except TypeError as exc:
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
    )
    return FramePipeline(config, rig, layout, implementations)


def _session_pipeline(session: str | Path, config: TrackConfig, registry: Registry, *,
                      tape_detector: Any = None) -> FramePipeline:
    with open_session_for(session, config) as s:
        rig = s.rig
    layout = resolve_layout(config.layout, rows=config.rows, layouts=registry.layouts)
    return build_pipeline(config, rig, layout, registry, tape_detector=tape_detector)


_WORKER_PIPELINE: dict[tuple[str, str, int], FramePipeline] = {}


def _worker_chunk(session: str, config_json: str, frames: list[int], tape_detector: Any = None) -> ChunkResult:
    """Process-pool / Dask task: build the registry and pipeline once per worker process, then run a chunk."""
    import cv2

    cv2.setNumThreads(1)
    config = TrackConfig.model_validate_json(config_json)
    key = (session, config_json, id(tape_detector) if tape_detector is not None else 0)
    pipeline = _WORKER_PIPELINE.get(key)
    if pipeline is None:
        pipeline = _session_pipeline(session, config, Registry.load(), tape_detector=tape_detector)
        _WORKER_PIPELINE.clear()
        _WORKER_PIPELINE[key] = pipeline
    return track_chunk(session, config, frames, pipeline)


def session_rate_hz(session: Any, config: TrackConfig) -> float:
    if config.fps is not None:
        return config.fps
    if session.fps:
        return float(session.fps)
    raise SessionError("the session states no frame rate (image folders and no 'fps' in the calibration's "
                       "[metadata]); give it with --fps", path=session.path)


def run_track(session_path: str | Path, out_path: str | Path, config: TrackConfig, *,
              progress: ProgressCallback | None = None, restart: bool = False,
              registry: Registry | None = None) -> Track:
    """Track a session and write the track file; resumes a partial run of the same command.

    ``registry`` gives the plugins (built with :meth:`Registry.load` when not given); worker
    processes build their own.
    """
    session_path = Path(session_path)
    out_path = Path(out_path)
    registry = Registry.load() if registry is None else registry
    with open_session_for(session_path, config) as session:
        rig = session.rig
        rate_hz = session_rate_hz(session, config)
        frames = config.frames.indices(session.n_frames)
    if len(frames) == 0:
        raise ConfigError(f"no frames to track: range {config.frames.start}:{config.frames.stop} is outside "
                          f"the session's {session.n_frames} frames")
    layout = resolve_layout(config.layout, rows=config.rows, layouts=registry.layouts)
    from spinemocap.io.calibration import rig_to_toml

    fingerprint = _fingerprint(session_path, config, layout_to_json(layout), rig_to_toml(rig))
    partial = out_path.with_name(out_path.name + ".partial")
    if restart and partial.exists():
        shutil.rmtree(partial)
    stamp = partial / "run.json"
    if partial.exists():
        try:
            same = json.loads(stamp.read_text())["fingerprint"] == fingerprint
        except (OSError, ValueError, KeyError):
            same = False
        if not same:
            shutil.rmtree(partial)
    partial.mkdir(parents=True, exist_ok=True)
    write_text_atomic(stamp, json.dumps({"fingerprint": fingerprint, "config": _work_config(config)}))

    tape_detector, learn_note = session_tape_detector(session_path, config, frames, registry)
    chunks = _chunks(frames, config.chunk_frames)
    done: dict[int, ChunkResult] = {}
    for chunk in chunks:
        loaded = _load_chunk(partial / f"chunk_{chunk[0]:09d}.npz")
        if loaded is not None and list(loaded.frames) == chunk:
            done[chunk[0]] = loaded
    resumed = sum(len(c.frames) for c in done.values())
    todo = [c for c in chunks if c[0] not in done]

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

    for chunk_result in _execute(session_path, config, todo, registry, layout, progress_frame=on_frame,
                                 tape_detector=tape_detector):
        live["frames"] = live["failed"] = 0
        _save_chunk(partial / f"chunk_{int(chunk_result.frames[0]):09d}.npz", chunk_result)
        done[int(chunk_result.frames[0])] = chunk_result
        report()

    ordered = [done[c[0]] for c in chunks]
    positions = np.concatenate([c.positions_m for c in ordered])
    status = np.concatenate([c.status for c in ordered])
    if config.temporal:
        positions, status = fill_gaps(positions, status, max_gap_frames=config.max_gap_frames)
    if config.filter is not None:
        from spinemocap.filtering import butterworth_zero_lag

        positions = butterworth_zero_lag(positions, rate_hz / config.frames.step, config.filter.cutoff_hz,
                                         order=config.filter.order)
    records = [FrameRecord.model_validate(r) for c in ordered for r in c.records]
    meta = make_meta(session=session_path, rate_hz=rate_hz, up_axis=config.up_axis, layout=layout, rig=rig,
                     config={**config.model_dump(mode="json"), "tape_detector_adaptation": learn_note},
                     frames=records)
    track = Track(meta=meta, frames=np.concatenate([c.frames for c in ordered]), positions_m=positions,
                  status=status, n_cams=np.concatenate([c.n_cams for c in ordered]),
                  residual_px=np.concatenate([c.residual_px for c in ordered]),
                  residual_mm=np.concatenate([c.residual_mm for c in ordered]))
    write_track(out_path, track)
    shutil.rmtree(partial, ignore_errors=True)
    return track


def session_tape_detector(session_path: Path, config: TrackConfig, frames: Sequence[int],
                          registry: Registry) -> tuple[Any, str]:
    """Build the tape detector and (if configured) learn it from a few evenly spaced frames.

    The learned detector is sent to every worker (processes, Dask) as it is.
    """
    detector = build_tape_detector(config, registry)
    if not config.learn_tape_colour or "weights" in config.tape_detector_options:
        return detector, "none (disabled or weights given)"
    with open_session_for(session_path, config) as session:
        return learn_from_session(detector, session, frames, config.learn_frames)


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

    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=config.jobs, mp_context=context) as pool:
        pending: set[Future[ChunkResult]] = {
            pool.submit(_worker_chunk, str(session), config_json, c, tape_detector) for c in chunks
        }
        try:
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    yield future.result()
        except BaseException:
            for future in pending:
                future.cancel()
            raise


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
        futures = [client.submit(_worker_chunk, session, config_json, c, tape_detector, pure=False) for c in chunks]
        for future in as_completed(futures):
            yield future.result()
    finally:
        client.close()
