"""Benchmark of candidates + edge cloud + binary program (docs/edge_selection.md); prints tables.

Sources of frames:

* ``--capture DIR`` (repeatable): rendered synthetic captures (``spinemocap synth``) with ground
  truth; blobs come from the built-in detectors (``classical`` + ``centroid``), each blob's true dot
  from matching it to the projected visible holes (3 px).
* ``--make-captures DIR``: render the four standard captures there first (``paper`` preset,
  no / heavy occluders, 22 and 62 dots) unless they exist.
* ``--sim``: geometric simulation (``spinemocap.synth.observe``): clean, spurious blobs, occlusion.

Times are CPU seconds of the calling thread (``time.thread_time``; every backend runs with one
thread), so they are comparable on a loaded machine; wall-clock medians are printed beside.

Usage::

    python benchmarks/bench_edges.py --make-captures /tmp/caps --sim --study
    python benchmarks/bench_edges.py --capture /tmp/caps/paper_none_9 --solvers highs gurobi pyomo
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402
from collections.abc import Iterable, Sequence  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

from spinemocap.evaluation.edges import point_dot_ids, score_edges  # noqa: E402
from spinemocap.geometry import Rig  # noqa: E402
from spinemocap.layout import TapeLayout, kinesio_layout  # noqa: E402
from spinemocap.plugin.protocols import LpSolver  # noqa: E402
from spinemocap.plugin.registry import Registry  # noqa: E402
from spinemocap.stages.candidates import CandidateParams, triangulate_candidates  # noqa: E402
from spinemocap.stages.edges import EdgeParams, select_edges  # noqa: E402
from spinemocap.types import Dots2D, FrameDetections  # noqa: E402


@dataclass
class Frame:
    rig: Rig
    detections: FrameDetections
    truth_ids: list[NDArray[np.int64]]


@dataclass
class FrameSet:
    name: str
    layout: TapeLayout
    frames: list[Frame] = field(default_factory=list)


CAPTURES = (("none", 9), ("heavy", 9), ("none", 25), ("heavy", 25))


def make_captures(root: Path, n_frames: int) -> list[Path]:
    from spinemocap.synth import make_capture

    paths = []
    for occluders, rows in CAPTURES:
        out = root / f"paper_{occluders}_{rows}"
        if not out.exists():
            print(f"rendering {out} ({n_frames} frames) …", flush=True)
            start_m = 0.05 if rows > 9 else 0.17  # a 25-row tape is 53 cm long: start it lower
            make_capture(out, preset="paper", n_frames=n_frames, occluders=occluders, seed=7,
                         rows=None if rows == 9 else rows, motion="hip-circles", tape_start_m=start_m)
        paths.append(out)
    return paths


def load_capture(path: Path, detections: str = "detector", noise_px: float = 0.3) -> FrameSet:
    """Frames of a rendered capture; blobs from the built-in detectors (``detections="detector"``)
    or, to measure this stage alone, the projected visible holes with Gaussian noise and the
    ground-truth tape masks (``"truth"``)."""
    from spinemocap.evaluation.detections import match_dots
    from spinemocap.io.calibration import read_calibration
    from spinemocap.io.ground_truth import load_ground_truth
    from spinemocap.io.layout_file import resolve_layout
    from spinemocap.io.session import open_session
    from spinemocap.stages.detect import detect_frame

    gt = load_ground_truth(path)
    rig = read_calibration(path / "calibration.toml")
    layout = resolve_layout(str(gt.directory / gt.meta.layout_file))
    if detections == "truth":
        out = FrameSet(f"{path.name} (true blobs)", layout)
        rng = np.random.default_rng(0)
        for f in range(gt.n_frames):
            dots, masks, truth = [], [], []
            for c in range(len(rig)):
                ids = np.flatnonzero(gt.visible[f, :, c])
                centres = gt.projected_px[f, ids, c] + rng.normal(0.0, noise_px, (len(ids), 2))
                dots.append(Dots2D(centres, np.full(len(ids), 10.0), np.ones(len(ids))))
                masks.append(gt.tape_mask(c, f))
                truth.append(ids.astype(np.int64))
            out.frames.append(Frame(rig, FrameDetections(tuple(dots), tuple(masks)), truth))
        return out
    registry = Registry.load(load_entry_points=False)
    tape = registry.tape_detectors.get("classical").factory()
    dots = registry.dot_detectors.get("centroid").factory()
    out = FrameSet(f"{path.name} (detector)", layout)
    with open_session(path) as session:
        for f in range(gt.n_frames):
            det = detect_frame(session.read_frame(f), tape, dots, keep_masks=True)
            truth = []
            for c in range(len(rig)):
                projected = np.where(gt.visible[f, :, c, None], gt.projected_px[f, :, c], np.nan)
                ids = np.full(len(det.dots[c]), -1, dtype=np.int64)
                found, dot, _ = match_dots(det.dots[c].centres_px, projected, radius_px=3.0)
                ids[found] = dot
                truth.append(ids)
            out.frames.append(Frame(rig, det, truth))
    return out


SIM_SCENARIOS = {"clean": (0.05, 0.0, 0), "spurious": (0.1, 0.0, 10), "occluded": (0.1, 0.3, 10)}


def simulated(rows: int, scenario: str, n_frames: int) -> FrameSet:
    from spinemocap.synth.observe import arc_rig, observe, tape_on_back

    rig = arc_rig()
    layout = kinesio_layout(rows)
    miss, occ, spurious = SIM_SCENARIOS[scenario]
    out = FrameSet(f"sim {scenario} {layout.n_dots} dots", layout)
    for seed in range(n_frames):
        rng = np.random.default_rng(1000 + seed)
        pose = tape_on_back(layout, twist_deg=rng.uniform(-20, 20), bend_radius_m=rng.uniform(0.4, 1.0),
                            lateral_deg=rng.uniform(-10, 10))
        occluded = rng.random((len(rig), layout.n_dots)) < occ
        obs = observe(rig, pose, noise_px=0.3, miss_rate=miss, n_spurious=spurious, occluded=occluded, rng=rng)
        out.frames.append(Frame(rig, obs.detections, list(obs.truth_ids)))
    return out


@dataclass
class Row:
    precision: list[float] = field(default_factory=list)
    recall: list[float] = field(default_factory=list)
    cpu_s: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    lp_cpu_s: list[float] = field(default_factory=list)
    solves: list[int] = field(default_factory=list)
    statuses: dict[str, int] = field(default_factory=dict)
    empty: int = 0


def run(frames: FrameSet, solver: LpSolver, params: EdgeParams,
        candidate_params: CandidateParams = CandidateParams()) -> Row:
    row = Row()
    for frame in frames.frames:
        t_wall, t_cpu = time.perf_counter(), time.thread_time()
        points = triangulate_candidates(frame.rig, frame.detections, candidate_params)
        t_lp = time.thread_time()
        sel = select_edges(points, frames.layout, solver, params)
        end = time.thread_time()
        row.wall_s.append(time.perf_counter() - t_wall)
        row.cpu_s.append(end - t_cpu)
        row.lp_cpu_s.append(end - t_lp)
        row.solves.append(int(sel.diagnostics["lp_solves"]))  # type: ignore[call-overload]
        status = str(sel.diagnostics["lp_status"])
        row.statuses[status] = row.statuses.get(status, 0) + 1
        score = score_edges(sel, point_dot_ids(points, frame.truth_ids), frames.layout)
        if score.n_selected == 0:
            row.empty += 1
        else:
            row.precision.append(score.precision)
        row.recall.append(score.recall if score.n_reachable else 1.0)
    return row


def _ms(values: Sequence[float], q: float) -> str:
    return f"{1000 * float(np.quantile(values, q)):.1f}" if len(values) else "–"


HEADER = ("| frames | config | solver | precision (min) | recall (min) | empty | CPU ms median / p99 "
          "| edges + LP CPU ms median | wall ms median | solves | LP status |\n"
          "|---|---|---|---|---|---|---|---|---|---|---|")


def table_row(frames: FrameSet, config: str, solver: str, row: Row) -> str:
    p = f"{np.mean(row.precision):.3f} ({np.min(row.precision):.3f})" if row.precision else "–"
    r = f"{np.mean(row.recall):.3f} ({np.min(row.recall):.3f})"
    statuses = ", ".join(f"{k} {v}" for k, v in sorted(row.statuses.items()))
    return (f"| {frames.name} ({len(frames.frames)}) | {config} | {solver} | {p} | {r} | {row.empty} | "
            f"{_ms(row.cpu_s, 0.5)} / {_ms(row.cpu_s, 0.99)} | {_ms(row.lp_cpu_s, 0.5)} | "
            f"{_ms(row.wall_s, 0.5)} | {int(np.median(row.solves))}–{max(row.solves)} | {statuses} |")


STUDY: dict[str, EdgeParams] = {
    "default (support, lo−2)": EdgeParams(),
    "lexicographic count (lo−2)": EdgeParams(objective="lexicographic"),
    "decreasing n_e loop (lo−2)": EdgeParams(objective="lexicographic", edge_count="decreasing"),
    "paper: count + 1/|Ω|, 6..12": EdgeParams(objective="lexicographic", support_weight=0.0, point_cost=0.0,
                                             cost_weight=1.0, lower_bound_relax=0),
    "paper cost, lo−2": EdgeParams(objective="lexicographic", support_weight=0.0, point_cost=0.0,
                                  cost_weight=1.0),
    "default, gap 1e-6": EdgeParams(mip_gap=1e-6, time_limit_s=20.0),
}


def stress(solver: LpSolver) -> list[str]:
    """No tape, a single camera, thousands of spurious blobs: empty, diagnosed, bounded."""
    from spinemocap.synth.observe import arc_rig, observe, tape_on_back

    rig, layout = arc_rig(), kinesio_layout(9)
    pose = tape_on_back(layout)
    n = len(rig)
    rng = np.random.default_rng(0)
    cases = {
        "no tape (no blobs)": FrameDetections(tuple(Dots2D.empty() for _ in range(n)), (None,) * n),
        "single camera": FrameDetections(
            (observe(rig, pose, rng=rng).detections.dots[2], *(Dots2D.empty() for _ in range(n - 1))),
            (None,) * n),
        "3000 spurious blobs / camera": observe(rig, pose, n_spurious=3000, spurious_near_tape=False,
                                                rng=rng).detections,
        "600 spurious blobs / camera": observe(rig, pose, n_spurious=600, spurious_near_tape=False,
                                               rng=rng).detections,
        "150 spurious blobs on the tape / camera": observe(rig, pose, n_spurious=150, rng=rng).detections,
    }
    lines = ["| case | wall s | candidates | selected edges | LP status | reason |", "|---|---|---|---|---|---|"]
    for name, det in cases.items():
        start = time.perf_counter()
        points = triangulate_candidates(rig, det)
        sel = select_edges(points, layout, solver)
        d = sel.diagnostics
        lines.append(f"| {name} | {time.perf_counter() - start:.2f} | {len(points)} | {d['n_selected_edges']} | "
                     f"{d['lp_status']} | {d['reason'] or '–'} |")
    return lines


def main(argv: Iterable[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capture", type=Path, action="append", default=[])
    parser.add_argument("--make-captures", type=Path)
    parser.add_argument("--frames", type=int, default=10, help="frames per rendered capture / simulated set")
    parser.add_argument("--detections", nargs="+", default=["detector", "truth"],
                        choices=["detector", "truth"], help="blobs of rendered captures")
    parser.add_argument("--sim", action="store_true")
    parser.add_argument("--study", action="store_true", help="compare formulations (HiGHS)")
    parser.add_argument("--solvers", nargs="+", default=["highs", "gurobi", "pyomo"])
    args = parser.parse_args(None if argv is None else list(argv))

    registry = Registry.load(load_entry_points=False)
    solvers: dict[str, LpSolver] = {}
    for name in args.solvers:
        entry = registry.solvers.entry(name)
        if entry.available:
            solvers[name] = entry.record.factory()
        else:
            print(f"solver {name}: unavailable ({entry.unavailable_reason})")
    captures = list(args.capture)
    if args.make_captures:
        captures += make_captures(args.make_captures, args.frames)
    sets = [load_capture(p, mode) for p in captures for mode in args.detections]
    if args.sim:
        sets += [simulated(rows, scenario, args.frames) for rows in (9, 25) for scenario in SIM_SCENARIOS]

    print(f"\nCPU: {os.cpu_count()} logical cores, load average {os.getloadavg()[0]:.1f}; one thread per solve\n")
    print(HEADER)
    for frames in sets:
        for name, solver in solvers.items():
            print(table_row(frames, "default", name, run(frames, solver, EdgeParams())), flush=True)
    if args.study and "highs" in solvers:
        print("\nFormulations (HiGHS):\n")
        print(HEADER)
        for frames in sets:
            for config, params in STUDY.items():
                print(table_row(frames, config, "highs", run(frames, solvers["highs"], params)), flush=True)
    if "highs" in solvers:
        print("\nDegenerate frames (HiGHS):\n")
        print("\n".join(stress(solvers["highs"])))


if __name__ == "__main__":
    main()
