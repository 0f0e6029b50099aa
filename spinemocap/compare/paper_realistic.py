"""The paper's comparisons on realistic bodies: the MoSh-style body-model fit, the plane baselines
and the tape, on anny captures of bending motions (``spinemocap benchmark paper``).

For each motion (default ``forward-bend`` and ``extension``) one anny capture is rendered (or
reused) into ``WORK/anny-<motion>/`` at a low frame rate so that its frames span the motion
(default 20 frames at 10 Hz: 2 s of the 3–3.6 s bend), tracked with the full pipeline and
evaluated; on its ground truth run

* the plane baselines with keypoints as the paper places them, under two stated assumptions
  (pairs at the tape's first and last rows and evenly between: on the skin ±40 mm beside the
  tape's centre line, judged against the patches, :func:`~spinemocap.compare.planes.keypoints_from_mesh`;
  or the rows' outermost dots, judged against the infinite planes,
  :func:`~spinemocap.compare.planes.keypoints_from_dots`), one-sided Hausdorff of the true dots;
* the MoSh-style fit (:mod:`spinemocap.compare.mosh_fit`, body model ``anny``) on
  ``mosh_frames`` evenly spaced frames, markers from the true body surface with 1 mm noise, and
  again with 10 mm soft-tissue sliding; the tape's own error on the same frames beside it.

:func:`markdown_realistic` writes the section between ``<!-- paper-realistic:begin -->`` and
``<!-- paper-realistic:end -->`` of ``docs/benchmarks.md``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from spinemocap.compare.mosh_fit import MoshFitResult
from spinemocap.compare.planes import (
    PLANE_COUNTS,
    PlaneBaseline,
    keypoints_from_dots,
    keypoints_from_mesh,
    plane_baseline,
)
from spinemocap.evaluation.tracks import ErrorStats, Evaluation

ProgressFn = Callable[[str], None]
REALISTIC_MOTIONS: tuple[str, ...] = ("forward-bend", "extension")
BEGIN, END = "<!-- paper-realistic:begin -->", "<!-- paper-realistic:end -->"
SECTION = "### The paper's comparisons on realistic bodies (anny): MoSh with a body model, planes, the tape"
PAPER_MOSH_MM = 24.75
PAPER_TAPE_STUDIO_MM = 4.12
PAPER_TAPE_SYNTHETIC_MM = 5.55
PAPER_PLANES_MM = {1: 37.67, 2: 21.89, 3: 10.29}


@dataclass(frozen=True, slots=True, eq=False)
class RealisticRun:
    """One motion on an anny capture: planes, MoSh-style fits and the tape."""

    motion: str
    session: Path
    rate_hz: float
    n_frames: int
    planes: tuple[PlaneBaseline, ...]
    mosh: tuple[MoshFitResult, ...]
    ours: Evaluation | None
    ours_unavailable: str
    timings_s: dict[str, float]
    studio: Evaluation | None = None  # the track against triangulated synthetic clicks (studio protocol)
    studio_sigma_mm: float = float("nan")  # the clicks' own 3D uncertainty
    studio_every: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"motion": self.motion, "session": str(self.session), "rate_hz": self.rate_hz,
                "frames": self.n_frames, "planes": [p.to_dict() for p in self.planes],
                "mosh": [m.to_dict() for m in self.mosh],
                "ours": None if self.ours is None else self.ours.to_dict(), "ours_unavailable": self.ours_unavailable,
                "studio": None if self.studio is None else self.studio.to_dict(),
                "studio_sigma_mm": self.studio_sigma_mm, "studio_every": self.studio_every,
                "timings_s": self.timings_s}


def _render_anny(session: Path, *, preset: str, n_frames: int, rate_hz: float, motion: str, seed: int,
                 reuse: bool) -> float:
    from spinemocap.synth import make_capture

    meta_path = session / "ground_truth" / "ground_truth.json"
    if reuse and meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except ValueError:
            meta = {}
        cap = meta.get("capture", {})
        if (meta.get("n_frames") == n_frames and math.isclose(float(meta.get("rate_hz", 0)), rate_hz)
                and all(cap.get(k) == v for k, v in {"preset": preset, "seed": seed, "motion": motion,
                                                     "occluders": "none", "body": "anny"}.items())):
            return 0.0
    t0 = time.perf_counter()
    make_capture(session, preset=preset, n_frames=n_frames, occluders="none", motion=motion, seed=seed, body="anny",
                 rate_hz=rate_hz, overwrite=True)
    return time.perf_counter() - t0


def run_realistic(work_dir: str | Path, *, preset: str = "small", n_frames: int = 20, rate_hz: float = 10.0,
                  motions: tuple[str, ...] = REALISTIC_MOTIONS, seed: int = 0, track: bool = True,
                  config_values: dict[str, Any] | None = None, reuse: bool = True, mosh_frames: int = 5,
                  adam_iterations: int = 120, lbfgs_iterations: int = 30,
                  soft_tissue_mm: tuple[float, ...] = (0.0, 10.0), lateral_mm: float = 40.0,
                  annotate_every: int = 5, annotation_noise_px: float = 0.5,
                  progress: ProgressFn | None = None) -> tuple[RealisticRun, ...]:
    """Run the realistic-body experiments (module docstring) under ``work_dir``."""
    from spinemocap.compare.body_model import load_body_model
    from spinemocap.compare.markers import markers_from_ground_truth
    from spinemocap.compare.mesh_file import mesh_from_ground_truth
    from spinemocap.compare.mosh_fit import mosh_experiment
    from spinemocap.compare.paper import _track
    from spinemocap.io.ground_truth import load_ground_truth
    from spinemocap.io.layout_file import resolve_layout

    say = progress or (lambda _msg: None)
    work = Path(work_dir)
    model = load_body_model("anny")
    runs = []
    for motion in motions:
        session = work / f"anny-{motion}"
        timings: dict[str, float] = {}
        say(f"anny capture '{motion}' ({preset}, {n_frames} frames at {rate_hz:g} Hz, seed {seed})")
        timings["render"] = _render_anny(session, preset=preset, n_frames=n_frames, rate_hz=rate_hz, motion=motion,
                                         seed=seed, reuse=reuse)
        gt = load_ground_truth(session)
        if track:
            say(f"tracking anny '{motion}'")
            ours, why, timings["track"], _failed = _track(session, n_frames, dict(config_values or {}))
        else:
            ours, why = None, "tracking skipped (--no-track)"
        say(f"plane baselines and MoSh-style fits on anny '{motion}'")
        t0 = time.perf_counter()
        mesh = mesh_from_ground_truth(session)
        layout = resolve_layout(str(gt.directory / gt.meta.layout_file))
        frames = np.arange(gt.n_frames, dtype=np.int64)
        planes = tuple(plane_baseline(frames, gt.dots_m, keypoints_from_mesh(mesh, 0, gt.dots_m[0], layout, n,
                                                                             lateral_mm=lateral_mm),
                                      keypoint_source=f"skin, ±{lateral_mm:g} mm beside the tape")
                       for n in PLANE_COUNTS)
        planes += tuple(plane_baseline(frames, gt.dots_m, keypoints_from_dots(gt.dots_m, layout, n),
                                       keypoint_source="the tape's outermost dots", bounded=False)
                        for n in PLANE_COUNTS)
        timings["planes"] = time.perf_counter() - t0
        rows = np.unique(np.rint(np.linspace(0, gt.n_frames - 1, min(mosh_frames, gt.n_frames))).astype(np.int64))
        tape = None
        if ours is not None:
            on = np.isin(ours.frames, rows)
            tape = ErrorStats.of(ours.errors_mm[on][ours.estimated[on]])
        fits = []
        for sta in soft_tissue_mm:
            t0 = time.perf_counter()
            markers = markers_from_ground_truth(session, noise_mm=1.0, soft_tissue_mm=sta, seed=seed, frames=rows)
            fits.append(mosh_experiment(model, markers, np.asarray(gt.dots_m[rows], dtype=float), tape=tape,
                                        adam_iterations=adam_iterations, lbfgs_iterations=lbfgs_iterations))
            timings[f"mosh_sta{sta:g}"] = time.perf_counter() - t0
        studio, sigma = _studio(session, every=annotate_every, noise_px=annotation_noise_px, seed=seed) \
            if ours is not None else (None, float("nan"))
        runs.append(RealisticRun(motion, session, gt.rate_hz, gt.n_frames, planes, tuple(fits), ours, why, timings,
                                 studio, sigma, annotate_every))
    return tuple(runs)


def _studio(session: Path, *, every: int, noise_px: float, seed: int) -> tuple[Evaluation | None, float]:
    """The session's track against the paper's studio ground truth made synthetic: clicks on every
    ``every``-th frame (true hole centres + ``noise_px``), triangulated with the session's calibration."""
    from spinemocap.evaluation.annotations import (
        annotations_from_ground_truth,
        evaluate_against_annotations,
    )
    from spinemocap.io.track import read_track

    track_path = session / "track.npz"
    if not track_path.is_file():
        return None, float("nan")
    clicks = annotations_from_ground_truth(session, every=every, noise_px=noise_px, seed=seed)
    evaluation, points = evaluate_against_annotations(read_track(track_path), clicks)
    ok = points.views >= 2
    return evaluation, float(np.nanmean(points.sigma_mm[ok])) if ok.any() else float("nan")


def _mm(v: float) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.2f}"


def markdown_realistic(runs: tuple[RealisticRun, ...], *, command: str = "") -> str:
    """The realistic-body table and what differs from the paper, as Markdown."""
    if not runs:
        return "Not run (`--no-realistic`).\n"
    r0 = runs[0]
    fit0 = r0.mosh[0].fit if r0.mosh else None
    seconds = sum(sum(r.timings_s.values()) for r in runs)
    lines = [f"anny captures (`--body anny`, average build, seed as below), preset `small`, {r0.n_frames} frames at "
             f"{r0.rate_hz:g} Hz ({r0.n_frames / r0.rate_hz:g} s of each motion), no occluders; "
             f"{seconds:.0f} s" + (f" for `{command}`" if command else "") + ". Timings: "
             + "; ".join(f"{r.motion}: " + ", ".join(f"{k} {v:.0f} s" for k, v in r.timings_s.items()) for r in runs)
             + ".", ""]
    if fit0 is not None:
        lines += [f"MoSh-style fit: body model `{fit0.model}`, {len(fit0.marker_names)} markers "
                  f"({', '.join(fit0.marker_names)}), {len(fit0.frames)} frames evenly spaced, "
                  f"{r0.mosh[0].settings['adam_iterations']} Adam + {r0.mosh[0].settings['lbfgs_iterations']} "
                  "L-BFGS iterations, tape registered on the first fitted frame (errors include that frame).", ""]
    lines += ["| motion | method | measure | paper (mm) | this run (mm) |", "|---|---|---|---:|---:|"]
    for r in runs:
        if r.ours is None:
            lines.append(f"| {r.motion} | tape tracking (ours) | mean dot error | {PAPER_TAPE_STUDIO_MM:.2f} studio, "
                         f"{PAPER_TAPE_SYNTHETIC_MM:.2f} synthetic | n/a: {r.ours_unavailable} |")
        else:
            o = r.ours.overall
            lines.append(f"| {r.motion} | tape tracking (ours), all {r.n_frames} frames | mean dot error (median "
                         f"{_mm(o.median_mm)}, p95 {_mm(o.p95_mm)}; completeness {r.ours.completeness:.3f}) | "
                         f"{PAPER_TAPE_STUDIO_MM:.2f} studio, {PAPER_TAPE_SYNTHETIC_MM:.2f} synthetic | {_mm(o.mean_mm)} |")
        if r.studio is not None:
            s = r.studio.overall
            lines.append(f"| {r.motion} | tape tracking (ours) against clicks, every {r.studio_every}th frame "
                         f"(the paper's studio protocol: true centres + 0.5 px noise, triangulated) | mean dot "
                         f"error (median {_mm(s.median_mm)}, p95 {_mm(s.p95_mm)}; the clicks' own 3D uncertainty "
                         f"{_mm(r.studio_sigma_mm)}) | {PAPER_TAPE_STUDIO_MM:.2f} studio | {_mm(s.mean_mm)} |")
        for m in r.mosh:
            o = m.overall
            sta = m.markers_source.split("noise")[-1].lstrip(", ") or "no soft-tissue sliding"
            tape = "" if m.tape is None else f"; tape on the same frames {_mm(m.tape.mean_mm)}"
            lines.append(f"| {r.motion} | MoSh-style: `{m.fit.model}` fitted to {len(m.fit.marker_names)} markers "
                         f"(1 mm noise, {sta}), tape carried by the body | mean dot error (median {_mm(o.median_mm)}, "
                         f"p95 {_mm(o.p95_mm)}; marker RMS {np.mean(m.fit.marker_rms_mm):.2f}{tape}) | "
                         f"{PAPER_MOSH_MM:.2f} studio | {_mm(o.mean_mm)} |")
        for p in r.planes:
            d = p.to_dict()
            kind = "patches" if p.bounded else "infinite planes"
            lines.append(f"| {r.motion} | {p.n_planes} plane{'s' if p.n_planes > 1 else ''} through {d['keypoints']} "
                         f"keypoints ({p.keypoint_source}) | one-sided Hausdorff, true dots → {kind}, mean over "
                         f"frames (max {d['hausdorff_max_mm']:.2f}; mean dot distance {d['mean_distance_mm']:.2f}) | "
                         f"{PAPER_PLANES_MM[p.n_planes]:.2f} | {d['hausdorff_mean_mm']:.2f} |")
    lines += [
        "",
        "What differs from the paper:",
        "",
        "* **MoSh**: the paper fitted SMPL to a studio subject's Vicon markers (a real body that no body model "
        "matches exactly, real soft tissue, markers of finite size); here anny is fitted to markers read on the "
        "surface of an anny body (the subject lies in the model's own shape and pose space, up to Loop subdivision "
        "and the six phenotype values), so the fit's error is a lower bound: marker noise, the pose prior and "
        "the sparse markers, plus the optional soft-tissue sliding. Shape uses anny's 6 phenotype values only "
        "(no local changes); marker placement is fixed by the landmark rules, not estimated as in MoSh.",
        "* **Tape**: the tape is tracked on the capture's renders with the default pipeline; the paper's 4.12 mm "
        "is against manual annotations in the studio, its 5.55 mm on its own synthetic renders.",
        "* **Planes**: the paper does not say where its keypoints sat; assumed here: pairs at the tape's first and "
        "last rows and evenly between, either on the skin ±40 mm beside the tape's centre line (patches) or the "
        "rows' outermost dots (infinite planes) (docs/comparisons.md). With keypoints beside the tape the back's "
        "curvature *across* the tape (the spine line against the chord between the pair) sets a floor that more "
        "planes along the spine cannot lower; with the outermost dots the along-spine bending shows the 1 → 2 → 3 "
        "trend. The 9-row tape spans 176 mm of the back; on a longer tape or a deeper bend the errors grow "
        "(the paper's sequence and tape length are not reproduced).",
    ]
    return "\n".join(lines) + "\n"
