"""Benchmark of tape-model fitting (template + MRF1 + MRF2) on rendered synthetic captures.

Usage::

    python benchmarks/bench_mrf.py [--preset paper] [--frames 20] [--occluders none,moderate,heavy]
                                   [--detections detected,oracle] [--variants fast,pbp] [--work DIR]

For every occlusion preset a capture is rendered (``spinemocap.synth.make_capture``, cached in
``--work``), and every frame goes through the real chain up to the fitting stage: 2D detections,
mutual triangulation + merging, edge cloud and the binary LP (HiGHS). Two sources of 2D detections:

* ``detected`` — the built-in detectors (``classical`` tape with its colour learned once from the
  occluder-free capture, ``spinemocap detector train``, as docs/detection.md advises for scenes full
  of skin-coloured balls; ``centroid`` dots);
* ``oracle`` — the ground-truth projections of every visible hole centre with 0.15 px Gaussian
  noise and the ground-truth tape masks: isolates the fitting stage from detector failures.

Each variant is run per frame (no previous frame) and in temporal mode (warm start from its own
previous fit); ``plain`` rows use the paper's initialisation (no row-offset search). Printed per
row: 3D error (mean, median, p95, max; mm), completeness, label accuracy, the fraction of frames
with any wrong label (row shift / swap), the error split by how many cameras saw the dot, and CPU
milliseconds per frame of each stage (this process's CPU time, so other load on the machine
inflates it less than wall time).

A second table (``--shift-frames``, geometric simulation, no rendering) measures recovery from a
start one row (22 mm) off along the tape and turned by 3°: the robustness of particle BP.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from spinemocap.evaluation.tracks import VIEW_BINS, evaluate_positions
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.layout import TapeLayout
from spinemocap.pipeline import _gray
from spinemocap.plugin.registry import Registry
from spinemocap.stages.candidates import CandidateParams, triangulate_candidates
from spinemocap.stages.detect import detect_frame
from spinemocap.stages.edges import EdgeParams, select_edges
from spinemocap.stages.fit.mrf1 import mrf1_continuous, mrf1_particle_bp
from spinemocap.stages.fit.problem import FitProblem
from spinemocap.stages.fit.template import initialise_template
from spinemocap.synth import make_capture
from spinemocap.synth.fit_problems import BackPose, SimScenario, simulate_fit_problem
from spinemocap.synth.observe import arc_rig
from spinemocap.types import Dots2D, DotStatus, FrameDetections, TapeFit

STAGES = ("template", "mrf1", "mrf2", "labels")


def problems(session: Path, layout: TapeLayout, source: str, frames: list[int], registry: Registry,
             rng: np.random.Generator, tape_weights: Path | None = None) -> list[FitProblem]:
    gt = load_ground_truth(session)
    options = {} if tape_weights is None else {"weights": str(tape_weights)}
    tape = registry.tape_detectors.get("classical").factory(**options)
    dots = registry.dot_detectors.get("centroid").factory()
    solver = registry.solvers.get("highs").factory()
    out = []
    with open_session(session) as s:
        for idx, images in s.iter_frames(frames):
            if isinstance(images, Exception):
                raise images
            if source == "oracle":
                found, masks = [], []
                for c in range(len(s.rig)):
                    vis = gt.visible[idx, :, c]
                    px = gt.projected_px[idx, vis, c] + rng.normal(0.0, 0.15, (int(vis.sum()), 2))
                    found.append(Dots2D(px, np.full(len(px), 10.0), np.ones(len(px))))
                    masks.append(gt.tape_mask(c, idx))
                det = FrameDetections(tuple(found), tuple(masks))
            else:
                det = detect_frame(images, tape, dots, keep_masks=True)
            points = triangulate_candidates(s.rig, det, CandidateParams())
            selection = select_edges(points, layout, solver, EdgeParams())
            out.append(FitProblem(layout=layout, rig=s.rig, selection=selection, detections=det,
                                  images_gray=tuple(_gray(im) for im in images), masks=det.masks))
    return out


def run_variant(fitter: Any, probs: list[FitProblem], temporal: bool) -> tuple[list[TapeFit], dict[str, float]]:
    fits: list[TapeFit] = []
    cpu = {k: 0.0 for k in STAGES}
    previous: TapeFit | None = None
    for p in probs:
        fit = fitter.fit(p, previous=previous if temporal else None)
        for k in STAGES:
            cpu[k] += fitter.last_cpu_s.get(k, 0.0)
        fits.append(fit)
        if np.any(fit.status != DotStatus.MISSING):
            previous = fit
    return fits, {k: 1000.0 * v / len(probs) for k, v in cpu.items()}


def summarise(fits: list[TapeFit], truth: np.ndarray, views: np.ndarray) -> dict[str, Any]:
    pos = np.stack([f.positions_m for f in fits])
    status = np.stack([f.status for f in fits])
    ev = evaluate_positions(np.arange(len(fits)), pos, status, truth, views)
    o = ev.overall
    by = ev.by_views()
    return {"mean": o.mean_mm, "median": o.median_mm, "p95": o.p95_mm, "max": o.max_mm,
            "complete": ev.completeness, "labels": ev.label_accuracy,
            "shift_frames": ev.frames_with_label_errors / len(fits),
            "failed": sum(1 for f in fits if f.energies.get("fit_ok", 1.0) == 0.0),
            "by_views": {k: (v.mean_mm, v.n) for k, v in by.items()}}


def fmt(x: float, nd: int = 2) -> str:
    return "–" if not np.isfinite(x) else f"{x:.{nd}f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--occluders", default="none,moderate,heavy")
    parser.add_argument("--detections", default="detected,oracle")
    parser.add_argument("--variants", default="fast,pbp")
    parser.add_argument("--motion", default="hip-circles")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", default="/tmp/bench_mrf")
    parser.add_argument("--shift-frames", type=int, default=10)
    parser.add_argument("--length-frames", type=int, default=5,
                        help="geometric frames per tape length for the 9- vs 25-row speed table (0: skip)")
    parser.add_argument("--only-tables", default="",
                        help="comma list of extra tables to run alone: shift, length")
    args = parser.parse_args()
    if args.only_tables:
        if "shift" in args.only_tables:
            shift_table(args.shift_frames, args.seed)
        if "length" in args.only_tables:
            length_table(args.length_frames, args.seed)
        return
    registry = Registry.load()
    work = Path(args.work)
    frames = list(range(args.frames))
    rows: list[tuple[str, str, str, dict[str, Any], dict[str, float]]] = []

    def capture(occ: str) -> Path:
        session = work / f"{args.preset}_{occ}_{args.motion}_{args.seed}_{args.frames}"
        if not (session / "calibration.toml").exists():
            t0 = time.perf_counter()
            make_capture(session, preset=args.preset, n_frames=args.frames, occluders=occ, motion=args.motion,
                         seed=args.seed, overwrite=True)
            print(f"rendered {session.name} in {time.perf_counter() - t0:.0f} s", flush=True)
        return session

    weights: Path | None = None
    if "detected" in args.detections.split(","):
        weights = work / f"tape_{args.preset}_{args.seed}.npz"
        if not weights.exists():
            from spinemocap.cli.main import run

            code = run(["detector", "train", str(capture("none")), "--detector", "classical", "--out", str(weights)])
            if code != 0:
                raise SystemExit(f"detector train failed with exit code {code}")
    for occ in args.occluders.split(","):
        session = capture(occ)
        gt = load_ground_truth(session)
        from spinemocap.io.layout_file import resolve_layout

        layout = resolve_layout("kinesio-5cm", layouts=Registry.load().layouts)
        truth, views = gt.dots_m[frames], gt.visible[frames].sum(axis=-1)
        for source in args.detections.split(","):
            probs = problems(session, layout, source, frames, registry, np.random.default_rng(args.seed),
                             weights if source == "detected" else None)
            for name in args.variants.split(","):
                factory = registry.mrf_variants.get(name).factory
                modes = [("per-frame", factory(), False), ("temporal", factory(), True),
                         ("plain init", factory(template={"search": False}), False)]
                for mode, fitter, temporal in modes:
                    if name == "pbp" and mode == "temporal":
                        continue
                    fits, cpu = run_variant(fitter, probs, temporal)
                    rows.append((occ, source, f"{name} {mode}", summarise(fits, truth, views), cpu))
                    r = rows[-1][3]
                    print(f"  {occ:9s} {source:9s} {name} {mode:10s} mean {fmt(r['mean'])} labels "
                          f"{fmt(r['labels'], 4)} shift frames {fmt(r['shift_frames'], 3)} "
                          f"cpu {sum(cpu.values()):.0f} ms", flush=True)
    print()
    print(f"Fitting on `{args.preset}` captures ({args.frames} frames, motion {args.motion}, seed {args.seed}); "
          "errors in mm; CPU ms per frame")
    print()
    head = ("| occluders | 2D | variant | mean | median | p95 | max | complete | labels | frames with a "
            "wrong label | " + " | ".join(f"{b} cams" for b in VIEW_BINS)
            + " | template | MRF1 | MRF2 | labels | total |")
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for occ, source, variant, r, cpu in rows:
        cams = " | ".join(f"{fmt(m)} ({n})" if n else "–" for m, n in r["by_views"].values())
        print(f"| {occ} | {source} | {variant} | {fmt(r['mean'])} | {fmt(r['median'])} | {fmt(r['p95'])} | "
              f"{fmt(r['max'])} | {fmt(r['complete'], 3)} | {fmt(r['labels'], 4)} | {fmt(100 * r['shift_frames'], 1)} % "
              f"| {cams} | " + " | ".join(f"{cpu[k]:.1f}" for k in STAGES) + f" | {sum(cpu.values()):.1f} |")
    if args.shift_frames:
        shift_table(args.shift_frames, args.seed)
    if args.length_frames:
        length_table(args.length_frames, args.seed)


def length_table(n: int, seed: int) -> None:
    """CPU time per stage for a 9-row (22-dot) and a 25-row (62-dot) tape, geometric simulation."""
    from spinemocap.layout import kinesio_layout

    registry = Registry.load()
    print()
    print(f"CPU ms per frame by tape length ({n} simulated frames each, 2 % blobs missed, images and masks)")
    print()
    print("| tape | variant | template | MRF1 | MRF2 | labels | total | mean error mm | labels right |")
    print("|---|---|---|---|---|---|---|---|---|")
    for rows in (9, 25):
        layout = kinesio_layout(rows)
        rig = arc_rig(6, radius_m=2.5 if rows == 9 else 3.2)
        rng = np.random.default_rng(seed)
        sims = [simulate_fit_problem(layout, rig, BackPose(twist_deg=rng.uniform(-15, 15),
                                                           bend_radius_m=rng.uniform(0.6, 1.2)),
                                     SimScenario(miss_rate=0.02), rng) for _ in range(n)]
        for name in ("fast", "pbp"):
            fitter = registry.mrf_variants.get(name).factory()
            cpu = {k: 0.0 for k in STAGES}
            errs, right = [], 0
            for sim in sims:
                fit = fitter.fit(sim.problem)
                for k in STAGES:
                    cpu[k] += 1000.0 * fitter.last_cpu_s.get(k, 0.0) / n
                errs.append(np.linalg.norm(fit.positions_m - sim.truth_m, axis=1).mean() * 1000)
                d = np.linalg.norm(fit.positions_m[:, None] - sim.truth_m[None], axis=-1)
                right += bool(np.all(np.argmin(np.nan_to_num(d, nan=1e9), axis=1) == np.arange(layout.n_dots)))
            print(f"| {layout.n_dots} dots | {name} | " + " | ".join(f"{cpu[k]:.1f}" for k in STAGES)
                  + f" | {sum(cpu.values()):.1f} | {np.mean(errs):.2f} | {right} / {n} |")


def shift_table(n: int, seed: int) -> None:
    """Recovery of MRF1 from a start one row off (22 mm along the tape, turned 3°)."""
    layout = kinesio_layout_9()
    rig = arc_rig(6)
    rng = np.random.default_rng(seed)
    ok = {"particle BP": 0, "continuous": 0}
    cpu = {"particle BP": 0.0, "continuous": 0.0}
    for _ in range(n):
        pose = BackPose(twist_deg=rng.uniform(-20, 20), lateral_deg=rng.uniform(-15, 15),
                        bend_radius_m=rng.uniform(0.4, 1.2))
        sim = simulate_fit_problem(layout, rig, pose, SimScenario(images=False, masks=False), rng)
        init = initialise_template(sim.problem)
        if init is None:
            continue
        a = np.deg2rad(3.0)
        nrm = init.normals.mean(axis=0) / np.linalg.norm(init.normals.mean(axis=0))
        k = np.array([[0, -nrm[2], nrm[1]], [nrm[2], 0, -nrm[0]], [-nrm[1], nrm[0], 0]])
        rot = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
        c = init.positions_mm.mean(axis=0)
        off = dataclasses.replace(init, positions_mm=(init.positions_mm - c) @ rot.T + c + 22.0 * init.tangents)
        cloud = sim.problem.feasible().positions_mm
        for name, fn in (("particle BP", mrf1_particle_bp), ("continuous", mrf1_continuous)):
            t0 = time.process_time()
            pos = fn(cloud, off, layout).positions_mm
            cpu[name] += time.process_time() - t0
            d = np.linalg.norm(pos[:, None] - sim.truth_m[None] * 1000, axis=-1)
            ok[name] += bool(np.all(np.argmin(d, axis=1) == np.arange(layout.n_dots)))
    print()
    print(f"MRF1 from a start one row off (22 mm along, 3° turned), {n} simulated frames")
    print()
    print("| optimiser | recovered | CPU ms per frame |")
    print("|---|---|---|")
    for name in ok:
        print(f"| {name} | {ok[name]} / {n} | {1000 * cpu[name] / n:.0f} |")


def kinesio_layout_9() -> TapeLayout:
    from spinemocap.layout import kinesio_layout

    return kinesio_layout(9)


if __name__ == "__main__":
    main()
