"""The conditions benchmark: the whole pipeline over a matrix of capture conditions.

Every condition is a set of :func:`spinemocap.synth.make_capture` settings: the *reference* (a
realistic lab recording: Fitzpatrick III skin, blue matte tape, 1 ms exposure integrated, sensor
noise, JPEG files, a calibration 0.3 px off, 5 % tape stretch and 3 mm skin sliding), then one
factor changed at a time, then a few hard combinations. Each capture is tracked as a new user
would (``spinemocap track`` with the default configuration, which learns the tape colour from
the session) and evaluated against its ground truth.

Per condition: 3D error of the estimated dot-frames (mean, median, p95, max; mm), completeness
(estimated / all dot-frames), label accuracy (estimates nearer their own ground-truth dot than
any other), **false points per frame** — estimates that are not their dot: farther than
``gate_mm`` (5 mm) from it or nearer another dot (a wrong label) — failed frames (the fit
failed), and the mean error split by how many cameras saw the dot.

The reference body is the smooth procedural torso (no furrow, no arms): ``reference-relief``
gives it a 9 mm furrow with paraspinal muscles, scapulae, iliac crests and skin folds, and the
``body`` rows film the ``anny`` body model (its own furrow, arms beside the torso that move with
the motion and hide dots from the side cameras; they need ``pip install 'spinemocap[body]'`` and
are reported unavailable without it). :func:`describe_conditions` lists every row with what it
changes (docs/benchmarks.md#conditions).
"""

from __future__ import annotations

import inspect
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spinemocap.errors import SpinemocapError, UsageError
from spinemocap.evaluation.tracks import VIEW_BINS, Evaluation

ProgressFn = Callable[[str], None]
GATE_MM = 5.0
BEGIN, END = "<!-- conditions:begin -->", "<!-- conditions:end -->"
SECTION = "## Conditions"

REFERENCE: dict[str, Any] = {
    "body": "procedural", "preset": "small", "motion": "hip-circles", "skin_tone": "fitzpatrick-3",
    "tape_colour": "blue", "tape_pattern": "plain", "tape_finish_name": "matte", "background": "dark",
    "lighting": "studio", "motion_blur": True, "exposure_ms": 1.0, "noise_scale": 1.0, "image_format": "jpg",
    "jpeg_quality": 92, "video": False, "calibration_error_px": 0.3, "tape_stretch": 0.05, "skin_slide_mm": 3.0,
    "occluders": "none", "n_cams": None, "rate_hz": None, "rolling_shutter_ms": 0.0, "desync_ms": 0.0,
    "start_s": 0.0, "video_codec": "mp4v", "video_bitrate_mbps": None, "furrow_mm": None, "rows": None,
    "tape_start_m": None, "shadows": False, "body_build": "average",
}


@dataclass(frozen=True, slots=True)
class Condition:
    """A named change of the reference (``changes``) in group ``factor``; ``quick``: in the quick
    matrix; ``note``: what the row is for, where its name does not say it."""

    name: str
    factor: str
    changes: dict[str, Any] = field(default_factory=dict)
    quick: bool = False
    note: str = ""

    def settings(self) -> dict[str, Any]:
        unknown = set(self.changes) - set(REFERENCE)
        if unknown:
            raise UsageError(f"condition {self.name}: unknown settings {', '.join(sorted(unknown))}")
        return {**REFERENCE, **self.changes}


_BEND = {"start_s": 1.5}  # the deepest part of the bends
CONDITIONS: tuple[Condition, ...] = (
    Condition("reference", "reference", quick=True),
    Condition("reference-relief", "reference", {"furrow_mm": 9.0}, quick=True,
              note="the procedural torso with a real back's relief: a 9 mm spinal furrow (straight-edge depth), "
                   "paraspinal bulges, scapulae, iliac crests, skin folds"),
    Condition("skin-fitzpatrick-1", "skin", {"skin_tone": "fitzpatrick-1"}),
    Condition("skin-fitzpatrick-6", "skin", {"skin_tone": "fitzpatrick-6"}, quick=True),
    Condition("tape-black", "tape", {"tape_colour": "black"}, quick=True),
    Condition("tape-white", "tape", {"tape_colour": "white"}, quick=True),
    Condition("tape-beige", "tape", {"tape_colour": "beige"}, quick=True),
    Condition("tape-pink", "tape", {"tape_colour": "pink"}),
    Condition("tape-red", "tape", {"tape_colour": "red"}),
    Condition("tape-green", "tape", {"tape_colour": "green"}),
    Condition("tape-stripes", "tape", {"tape_pattern": "stripes"}, quick=True,
              note="printed tape: white diagonal stripes on blue"),
    Condition("tape-glossy", "tape", {"tape_finish_name": "glossy"}),
    Condition("background-bright", "background", {"background": "bright"}, quick=True),
    Condition("background-cluttered", "background", {"background": "cluttered"}, quick=True),
    Condition("light-single", "lighting", {"lighting": "single"}, quick=True),
    Condition("light-many", "lighting", {"lighting": "many"}),
    Condition("light-single-shadows", "lighting", {"lighting": "single", "shadows": True},
              note="one light that casts shadows (shadow maps; on the armless torso only its own relief)"),
    Condition("exposure-8ms", "camera", {"exposure_ms": 8.0}, note="motion blur integrated over 8 ms"),
    Condition("rolling-shutter-10ms", "camera", {"rolling_shutter_ms": 10.0}, quick=True,
              note="top-to-bottom readout over 10 ms"),
    Condition("desync-5ms", "camera", {"desync_ms": 5.0}, quick=True,
              note="each camera up to 5 ms off camera 1 (uniform)"),
    Condition("noise-x4", "camera", {"noise_scale": 4.0}),
    Condition("jpeg-q50", "camera", {"jpeg_quality": 50}, quick=True),
    Condition("mp4-1.5mbps", "camera", {"video": True, "video_codec": "mp4v", "video_bitrate_mbps": 1.5},
              note="MPEG-4 part 2 video, 1.5 Mbit/s requested per camera (≈ 2.7 achieved on small)"),
    Condition("calibration-1px", "camera", {"calibration_error_px": 1.0}, quick=True,
              note="calibration.toml 1 px RMS off the true one (the reference: 0.3 px)"),
    Condition("cameras-3", "camera", {"n_cams": 3}, quick=True),
    Condition("cameras-2", "camera", {"n_cams": 2}, quick=True),
    Condition("cameras-12", "camera", {"n_cams": 12}),
    Condition("hd720", "camera", {"preset": "hd720"}, note="1280×720 cameras"),
    Condition("forward-bend-70", "motion", {"motion": "forward-bend", **_BEND}, quick=True,
              note="from 1.5 s: around the deepest point of a 70° trunk flexion"),
    Condition("extension", "motion", {"motion": "extension", **_BEND}, note="from 1.5 s: the deepest extension"),
    Condition("lateral-bend", "motion", {"motion": "lateral-bend"}),
    Condition("serve", "motion", {"motion": "serve"}),
    Condition("golf-swing-200fps", "motion", {"motion": "golf-swing", "rate_hz": 200.0, "start_s": 0.9},
              quick=True, note="at 200 fps from 0.9 s: the downswing (~10 rad/s)"),
    Condition("walking", "motion", {"motion": "walking"}),
    Condition("jogging", "motion", {"motion": "jogging"}, quick=True),
    Condition("stretch-10-slide-8mm", "skin motion", {"tape_stretch": 0.10, "skin_slide_mm": 8.0},
              note="tape stretch up to 10 % (reference 5 %), skin sliding 8 mm (reference 3 mm)"),
    Condition("occluders-moderate", "occlusion", {"occluders": "moderate"},
              note="5000 falling and 8 rolling balls (the paper's moderate occlusion)"),
    Condition("occluders-heavy", "occlusion", {"occluders": "heavy"}, quick=True,
              note="10000 falling and 18 rolling balls (the paper's heavy occlusion)"),
    Condition("tape-62-dots", "tape", {"rows": 25, "tape_start_m": 0.04}, quick=True,
              note="a long tape: 25 rows (62 dots), starting 4 cm along the back (17 cm in the reference)"),
    Condition("body-anny", "body", {"body": "anny"},
              note="the anny body model: its own furrow and scapulae, arms hanging beside the torso"),
    Condition("body-anny-jogging", "body", {"body": "anny", "motion": "jogging"},
              note="anny jogging: arms swinging past the flanks hide dots from the side cameras"),
    Condition("body-obese", "body", {"body_build": "obese"}, note="the procedural torso 1.22 × wider, 1.45 × deeper"),
    Condition("black-on-dark-cluttered", "hard", {"skin_tone": "fitzpatrick-6", "tape_colour": "black",
                                                  "background": "cluttered"}, quick=True),
    Condition("serve-blur-8ms", "hard", {"motion": "serve", "exposure_ms": 8.0}, quick=True),
    Condition("budget-lab", "hard", {"n_cams": 3, "video": True, "video_codec": "mp4v",
                                     "video_bitrate_mbps": 1.5, "calibration_error_px": 1.0, "desync_ms": 5.0,
                                     "rolling_shutter_ms": 10.0},
              note="three cheap cameras: 1.5 Mbit/s MPEG-4, 1 px calibration, 5 ms desync, rolling shutter"),
    Condition("anny-jogging-shadows-dark-skin", "hard", {"body": "anny", "motion": "jogging", "lighting": "single",
                                                      "shadows": True, "skin_tone": "fitzpatrick-6"},
              note="anny jogging under one shadow-casting light, dark skin"),
)


def describe_conditions(conditions: tuple[Condition, ...] = CONDITIONS) -> str:
    """A markdown table of the rows: factor, what each changes from :data:`REFERENCE`, quick or not."""

    def value(v: Any) -> str:
        return f"{v:g}" if isinstance(v, float) else str(v)

    lines = ["| condition | factor | changes from the reference | quick | what it is |", "|---|---|---|:-:|---|"]
    for c in conditions:
        changes = ", ".join(f"`{k}={value(v)}`" for k, v in c.changes.items()) or "(none)"
        lines.append(f"| {c.name} | {c.factor} | {changes} | {'yes' if c.quick else ''} | {c.note} |")
    return "\n".join(lines) + "\n"


def select_conditions(*, quick: bool, only: tuple[str, ...] = ()) -> tuple[Condition, ...]:
    """The quick or full matrix, or the conditions named in ``only`` (unknown names fail)."""
    if only:
        known = {c.name: c for c in CONDITIONS}
        missing = [n for n in only if n not in known]
        if missing:
            raise UsageError(f"unknown condition {missing[0]!r}; choose one of: {', '.join(known)}")
        return tuple(known[n] for n in only)
    return tuple(c for c in CONDITIONS if c.quick or not quick)


@dataclass(frozen=True, slots=True, eq=False)
class ConditionResult:
    """One tracked condition; ``evaluation`` None with ``unavailable`` saying why."""

    condition: Condition
    session: Path
    evaluation: Evaluation | None
    unavailable: str
    failed_frames: int
    visibility: list[int]
    render_s: float
    track_s: float

    def false_points_per_frame(self, gate_mm: float = GATE_MM) -> float:
        ev = self.evaluation
        if ev is None or not len(ev.frames):
            return float("nan")
        wrong = ev.estimated & ((np.nan_to_num(ev.errors_mm, nan=np.inf) > gate_mm) | ~ev.label_correct)
        return float(wrong.sum() / len(ev.frames))

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.condition.name, "factor": self.condition.factor, "settings": self.condition.settings(),
                "session": str(self.session), "evaluation": None if self.evaluation is None else
                self.evaluation.to_dict(), "unavailable": self.unavailable, "failed_frames": self.failed_frames,
                "false_points_per_frame": self.false_points_per_frame(), "gate_mm": GATE_MM,
                "visibility_0_1_2_3_4plus": self.visibility, "render_s": self.render_s, "track_s": self.track_s}


def _capture_kwargs(settings: dict[str, Any]) -> dict[str, Any]:
    from spinemocap.synth import make_capture

    kwargs = {k: v for k, v in settings.items() if v is not None}
    body = kwargs.pop("body")
    accepted = inspect.signature(make_capture).parameters
    if body != "procedural":
        if "body" not in accepted:
            raise UsageError(f"body {body!r} is not available in this build (only 'procedural')")
        kwargs["body"] = body
    return kwargs


def _render(session: Path, settings: dict[str, Any], n_frames: int, seed: int, reuse: bool) -> float:
    from spinemocap.synth import make_capture

    stamp = session / "condition.json"
    wanted = {"settings": settings, "frames": n_frames, "seed": seed}
    if reuse and stamp.is_file() and (session / "ground_truth" / "ground_truth.json").is_file():
        try:
            if json.loads(stamp.read_text(encoding="utf-8")) == wanted:
                return 0.0
        except ValueError:
            pass
    t0 = time.perf_counter()
    make_capture(session, n_frames=n_frames, seed=seed, overwrite=True, **_capture_kwargs(settings))
    stamp.write_text(json.dumps(wanted, indent=1), encoding="utf-8")
    return time.perf_counter() - t0


def run_condition(condition: Condition, work_dir: Path, *, n_frames: int, seed: int, reuse: bool = True,
                  config_values: dict[str, Any] | None = None) -> ConditionResult:
    """Render (or reuse), track and evaluate one condition under ``work_dir/<name>``."""
    from spinemocap.config import resolve_config
    from spinemocap.evaluation.tracks import evaluate_track
    from spinemocap.io.ground_truth import load_ground_truth
    from spinemocap.tracking import run_track

    session = work_dir / condition.name
    settings = condition.settings()
    try:
        render_s = _render(session, settings, n_frames, seed, reuse)
    except SpinemocapError as exc:
        return ConditionResult(condition, session, None, f"render: {' '.join(str(exc).split())}", 0, [], 0.0, 0.0)
    visibility = [int(v) for v in load_ground_truth(session).visibility_counts()]
    t0 = time.perf_counter()
    try:
        layout = {"rows": settings["rows"]} if settings["rows"] is not None else {}  # the tape the user wears
        config = resolve_config({**(config_values or {}), **layout, "frames": {"start": 0, "stop": n_frames}})
        track = run_track(session, session / "track.npz", config, restart=True)
        evaluation = evaluate_track(track, session)
    except (SpinemocapError, ImportError) as exc:
        return ConditionResult(condition, session, None, f"{type(exc).__name__}: {' '.join(str(exc).split())}", 0,
                               visibility, render_s, time.perf_counter() - t0)
    return ConditionResult(condition, session, evaluation, "", len(track.failed_frames), visibility, render_s,
                           time.perf_counter() - t0)


def run_conditions(conditions: tuple[Condition, ...], work_dir: str | Path, *, n_frames: int, seed: int = 0,
                   reuse: bool = True, config_values: dict[str, Any] | None = None,
                   progress: ProgressFn | None = None) -> list[ConditionResult]:
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    if any(c.settings()["body"] == "anny" for c in conditions):
        from spinemocap.synth.anny_body import import_before_rendering

        import_before_rendering()  # before the first render of the process, or anny crashes it
    results = []
    for i, condition in enumerate(conditions):
        if progress is not None:
            progress(f"[{i + 1}/{len(conditions)}] {condition.name}")
        results.append(run_condition(condition, work, n_frames=n_frames, seed=seed, reuse=reuse,
                                     config_values=config_values))
    return results


def _f(value: float, digits: int = 2) -> str:
    return "–" if not np.isfinite(value) else f"{value:.{digits}f}"


COLUMNS: tuple[str, ...] = ("condition", "factor", "mean mm", "median", "p95", "max", "complete", "labels",
                            "false/frame", "failed", *(f"{v} cams" for v in VIEW_BINS[1:]))


def table_rows(results: list[ConditionResult]) -> list[list[str]]:
    rows = []
    for r in results:
        ev = r.evaluation
        if ev is None:
            rows.append([r.condition.name, r.condition.factor, f"unavailable: {r.unavailable}"]
                        + [""] * (len(COLUMNS) - 3))
            continue
        o, views = ev.overall, ev.by_views()
        rows.append([r.condition.name, r.condition.factor, _f(o.mean_mm), _f(o.median_mm), _f(o.p95_mm),
                     _f(o.max_mm), _f(ev.completeness, 3), _f(ev.label_accuracy, 3),
                     _f(r.false_points_per_frame(), 1), str(r.failed_frames),
                     *(_f(views[v].mean_mm) for v in VIEW_BINS[1:])])
    return rows


def format_table(results: list[ConditionResult]) -> list[str]:
    """A plain-text table for the terminal."""
    rows = [list(COLUMNS), *table_rows(results)]
    widths = [max(len(r[i]) for r in rows if len(r) > i) for i in range(len(COLUMNS))]
    return ["  ".join(cell.ljust(w) if i < 2 else cell.rjust(w) for i, (cell, w) in enumerate(zip(r, widths,
                                                                                               strict=False)))
            for r in rows]


def markdown(results: list[ConditionResult], *, command: str, machine: str, n_frames: int) -> str:
    ref = REFERENCE
    lines = [f"Command: `{command}` ({n_frames} frames per condition; machine: {machine}).", "",
             "Reference condition: " + ", ".join(f"{k} {v}" for k, v in ref.items() if v is not None) + ".",
             "Each other row changes what its name says. Errors in mm over the estimated dot-frames; "
             f"*false/frame*: estimates farther than {GATE_MM:g} mm from their dot or nearer another dot, per "
             "frame; *failed*: frames whose fit failed; *k cams*: mean error of dots seen by k cameras.", "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(COLUMNS) - 2)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in table_rows(results)]
    return "\n".join(lines) + "\n"


PICTURES: dict[str, str] = {"black-on-dark-cluttered": "conditions_black_tape_dark_skin_cluttered.png",
                            "background-cluttered": "conditions_cluttered.png",
                            "serve-blur-8ms": "conditions_motion_blur.png",
                            "tape-stripes": "conditions_striped_tape.png"}


def save_pictures(results: list[ConditionResult], image_dir: str | Path, *, camera: int = 2,
                  margin_px: int = 110) -> list[Path]:
    """Crops of frame 0 of one camera around the tape for the conditions in :data:`PICTURES`."""
    import cv2

    from spinemocap.io.ground_truth import load_ground_truth
    from spinemocap.io.session import open_session

    out = []
    for r in results:
        if r.condition.name not in PICTURES:
            continue
        gt = load_ground_truth(r.session)
        with open_session(r.session) as session:
            image = session.read_frame(0)[camera]
        px = gt.projected_px[0, :, camera]
        px = px[np.isfinite(px).all(axis=1)]
        h, w = image.shape[:2]
        u0, v0 = (np.maximum(px.min(axis=0) - margin_px, 0)).astype(int)
        u1, v1 = np.minimum(px.max(axis=0) + margin_px, (w - 1, h - 1)).astype(int)
        path = Path(image_dir) / PICTURES[r.condition.name]
        path.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), np.ascontiguousarray(image[v0:v1 + 1, u0:u1 + 1, ::-1]))
        out.append(path)
    return out
