"""The paper's experiments on synthetic captures: occlusion, plane baselines, MoSh-style fit, ours.

:func:`run_paper_benchmark` renders (or reuses) one capture per occlusion preset, tracks each
with the full pipeline (:func:`spinemocap.tracking.run_track`) and evaluates it against its ground
truth, and runs the baselines on the unoccluded capture's ground truth. If the pipeline cannot
run (a stage or plugin missing), "ours" is recorded as unavailable with the reason — never
estimated. :mod:`spinemocap.compare.tables` turns the result into the tables and plots.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.compare.mesh_compare import compare_with_mesh
from spinemocap.compare.mesh_file import mesh_from_ground_truth
from spinemocap.compare.mosh import MoshStyleResult, mosh_style_baseline
from spinemocap.compare.planes import (
    PLANE_COUNTS,
    PlaneBaseline,
    keypoints_from_dots,
    keypoints_from_mesh,
    plane_baseline,
)
from spinemocap.errors import SpinemocapError
from spinemocap.evaluation.tracks import Evaluation

ProgressFn = Callable[[str], None]
OCCLUSION_PRESETS: tuple[str, ...] = ("none", "moderate", "heavy")


@dataclass(frozen=True, slots=True, eq=False)
class OcclusionRun:
    """One capture of the occlusion experiment.

    visibility : (5,) dot-frames seen by 0, 1, 2, 3, 4+ cameras (ground truth)
    ours : the evaluation of the tracked capture, or None with ``ours_unavailable`` saying why
    """

    occluders: str
    n_balls: int
    session: Path
    visibility: NDArray[np.int64]
    ours: Evaluation | None
    ours_unavailable: str
    render_s: float
    track_s: float
    failed_frames: int = 0


@dataclass(frozen=True, slots=True, eq=False)
class PaperResults:
    """Everything the paper tables need (see :mod:`spinemocap.compare.tables`)."""

    settings: dict[str, Any]
    occlusion: tuple[OcclusionRun, ...]
    planes: tuple[PlaneBaseline, ...]
    mosh: tuple[MoshStyleResult, ...]
    mesh_self_check_max_mm: float
    seconds_total: float
    timings_s: dict[str, float] = field(default_factory=dict)
    realistic: tuple[Any, ...] = ()
    """:class:`~spinemocap.compare.paper_realistic.RealisticRun` per motion (anny bodies)."""

    def run(self, occluders: str) -> OcclusionRun | None:
        return next((r for r in self.occlusion if r.occluders == occluders), None)

    def to_dict(self) -> dict[str, Any]:
        runs = []
        for r in self.occlusion:
            runs.append({"occluders": r.occluders, "n_balls": r.n_balls, "session": str(r.session),
                         "visibility_0_1_2_3_4plus": [int(v) for v in r.visibility],
                         "ours": None if r.ours is None else r.ours.to_dict(), "ours_unavailable": r.ours_unavailable,
                         "failed_frames": r.failed_frames, "render_s": r.render_s, "track_s": r.track_s})
        return {"settings": self.settings, "occlusion": runs, "planes": [p.to_dict() for p in self.planes],
                "mosh_style": [m.to_dict() for m in self.mosh], "mesh_self_check_max_mm": self.mesh_self_check_max_mm,
                "seconds_total": self.seconds_total, "timings_s": self.timings_s,
                "realistic": [r.to_dict() for r in self.realistic]}


def _capture_matches(session: Path, wanted: dict[str, Any], n_frames: int) -> bool:
    meta_path = session / "ground_truth" / "ground_truth.json"
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    capture = meta.get("capture", {})
    return bool(meta.get("n_frames") == n_frames and all(capture.get(k) == v for k, v in wanted.items()))


def _render(session: Path, *, preset: str, n_frames: int, occluders: str, motion: str, seed: int,
            reuse: bool) -> float:
    from spinemocap.synth import make_capture

    wanted = {"preset": preset, "seed": seed, "motion": motion, "occluders": occluders}
    if reuse and _capture_matches(session, wanted, n_frames):
        return 0.0
    t0 = time.perf_counter()
    make_capture(session, preset=preset, n_frames=n_frames, occluders=occluders, motion=motion, seed=seed,
                 overwrite=True)
    return time.perf_counter() - t0


def _track(session: Path, n_frames: int, config_values: dict[str, Any]) -> tuple[Evaluation | None, str, float, int]:
    """Track and evaluate; returns (evaluation, reason it is unavailable, seconds, failed frames)."""
    t0 = time.perf_counter()
    try:
        from spinemocap.config import resolve_config
        from spinemocap.evaluation.tracks import evaluate_track
        from spinemocap.tracking import run_track

        config = resolve_config({**config_values, "frames": {"start": 0, "stop": n_frames}})
        track = run_track(session, session / "track.npz", config, restart=True)
        evaluation = evaluate_track(track, session)
    except (SpinemocapError, ImportError) as exc:
        return None, f"{type(exc).__name__}: {' '.join(str(exc).split())}", time.perf_counter() - t0, 0
    return evaluation, "", time.perf_counter() - t0, len(track.failed_frames)


def _train_colour_model(work: Path, preset: str, seed: int) -> Path:
    """Train the classical detector's tape-colour model on a 4-frame unoccluded capture (seed + 1000)."""
    from spinemocap.plugin.registry import Registry
    from spinemocap.synth import make_capture

    train = work / "colour-training"
    if not (train / "calibration.toml").exists():
        make_capture(train, preset=preset, n_frames=4, seed=seed + 1000, overwrite=True)
    weights = work / "tape-colour.npz"
    detector: Any = Registry.load().tape_detectors.get("classical").factory()
    detector.train([train], weights)
    return weights


def run_paper_benchmark(work_dir: str | Path, *, preset: str = "small", n_frames: int = 30, seed: int = 0,
                        motion: str = "hip-circles", occlusion: tuple[str, ...] = OCCLUSION_PRESETS,
                        track: bool = True, config_values: dict[str, Any] | None = None, reuse: bool = True,
                        lateral_mm: float = 40.0, n_markers: int = 12, soft_tissue_mm: tuple[float, ...] = (0.0, 10.0),
                        realistic: dict[str, Any] | None = None, progress: ProgressFn | None = None) -> PaperResults:
    """Run every experiment of the paper's tables on synthetic captures under ``work_dir``.

    Captures are reused when ``work_dir/<occlusion>/`` already holds one made with the same
    settings (``reuse``); tracks are always recomputed. ``realistic`` (keyword arguments of
    :func:`~spinemocap.compare.paper_realistic.run_realistic`, or None to skip) adds the
    body-model MoSh fit and the planes on anny captures.
    """
    if realistic is not None:
        from spinemocap.synth.anny_body import import_before_rendering

        import_before_rendering()  # anny must load before the first OpenGL render of the process
    say = progress or (lambda _msg: None)
    t_start = time.perf_counter()
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    runs = []
    from spinemocap.io.ground_truth import load_ground_truth

    config_values = dict(config_values or {})
    if track and "tape_detector_options" not in config_values:
        say("tape colour model from a separate unoccluded capture (as a lab trains one per tape colour)")
        config_values["tape_detector_options"] = {"weights": str(_train_colour_model(work, preset, seed))}
    for occ in occlusion:
        session = work / occ
        say(f"capture '{occ}' ({preset}, {n_frames} frames, seed {seed})")
        render_s = _render(session, preset=preset, n_frames=n_frames, occluders=occ, motion=motion, seed=seed,
                           reuse=reuse)
        gt = load_ground_truth(session)
        if track:
            say(f"tracking '{occ}'")
            ours, why, track_s, failed = _track(session, n_frames, config_values)
        else:
            ours, why, track_s, failed = None, "tracking skipped (--no-track)", 0.0, 0
        balls = gt.meta.capture.get("n_balls", 0)
        runs.append(OcclusionRun(occ, int(balls) if isinstance(balls, int | float) else 0, session,
                                 gt.visibility_counts(),
                                 ours, why, render_s, track_s, failed))
        timings[f"render_{occ}"] = render_s
        timings[f"track_{occ}"] = track_s

    t0 = time.perf_counter()
    base = runs[0].session if runs[0].occluders == "none" else work / "none"
    if not (base / "ground_truth").exists():
        say("capture 'none' for the baselines")
        _render(base, preset=preset, n_frames=n_frames, occluders="none", motion=motion, seed=seed, reuse=reuse)
    gt = load_ground_truth(base)
    mesh = mesh_from_ground_truth(base)
    frames = np.arange(gt.n_frames, dtype=np.int64)
    layout_path = gt.directory / gt.meta.layout_file
    from spinemocap.io.layout_file import resolve_layout

    layout = resolve_layout(str(layout_path))
    say("plane baselines, MoSh-style fit, mesh self-check")
    planes = tuple(plane_baseline(frames, gt.dots_m, keypoints_from_mesh(mesh, 0, gt.dots_m[0], layout, n,
                                                                         lateral_mm=lateral_mm),
                                  keypoint_source=f"mesh, ±{lateral_mm:g} mm beside the tape") for n in PLANE_COUNTS)
    planes += tuple(plane_baseline(frames, gt.dots_m, keypoints_from_dots(gt.dots_m, layout, n),
                                   keypoint_source="the tape's outermost dots", bounded=False) for n in PLANE_COUNTS)
    mosh = tuple(mosh_style_baseline(mesh, gt.dots_m, n_markers=n_markers, soft_tissue_mm=sta, rate_hz=gt.rate_hz,
                                     seed=seed) for sta in soft_tissue_mm)
    self_check = compare_with_mesh(mesh, frames, gt.dots_m, gt.labels, reference_frame=0,
                                   registered_from="ground truth, frame 0")
    timings["baselines"] = time.perf_counter() - t0
    settings = {"preset": preset, "frames": n_frames, "seed": seed, "motion": motion, "occlusion": list(occlusion),
                "track": track, "config": dict(config_values or {}), "lateral_mm": lateral_mm,
                "markers": n_markers, "soft_tissue_mm": list(soft_tissue_mm), "dots": len(gt.labels),
                "cameras": len(gt.camera_names), "layout": gt.meta.layout_name, "rate_hz": gt.rate_hz}
    realistic_runs: tuple[Any, ...] = ()
    if realistic is not None:
        from spinemocap.compare.paper_realistic import run_realistic

        t0 = time.perf_counter()
        realistic_runs = run_realistic(work, preset=preset, seed=seed, track=track, config_values=config_values,
                                       reuse=reuse, lateral_mm=lateral_mm, progress=say, **realistic)
        timings["realistic"] = time.perf_counter() - t0
        settings["realistic"] = dict(realistic)
    return PaperResults(settings, tuple(runs), planes, mosh, float(np.nanmax(self_check.distances_mm)),
                        time.perf_counter() - t_start, timings, realistic_runs)
