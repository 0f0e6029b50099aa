"""The method presets side by side: ``paper`` vs ``default``, and each deviation switched alone.

    python benchmarks/bench_methods.py --work /tmp/methods --frames 6 --occluders moderate
    python benchmarks/bench_methods.py --work /tmp/methods --frames 6 --occluders none --no-ablation

Renders one ``small`` capture (``spinemocap synth --preset small``, seed 3) unless it is already in
``--work``, tracks it with ``--method default`` and ``--method paper``, then once per deviation in
:data:`DEVIATIONS`: ``default`` with that one group of options set to the paper's values, and
``paper`` with it set to the default's (both read from the preset files, never written here).
Prints Markdown tables (mean / median / p95 mm, completeness, label accuracy, failed frames, s per
frame from the track's own stage timings) and writes every number to ``--work/results.json``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from spinemocap.config import resolve_config
from spinemocap.evaluation.tracks import evaluate_track
from spinemocap.methods import method_values
from spinemocap.synth import make_capture
from spinemocap.tracking import run_track

DEVIATIONS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("dot detector (arc fits / whole-hole centroids)", ("dot_detector_options.arcs", "dot_detector_options.min_arc")),
    ("merge (re-triangulate / average)", ("candidate_options.merge",)),
    ("shared-blob resolution (on / off)", ("candidate_options.resolve_shared_blobs",)),
    ("unseen-point pruning (on / off)", ("candidate_options.prune_unseen",)),
    ("edge count (one solve / decreasing-n_e loop)", ("edge_options.edge_count",)),
    ("LP objective (support / c_e only)", ("edge_options.objective", "edge_options.support_weight",
                                         "edge_options.point_cost", "edge_options.cost_weight")),
    ("neighbour lower bound (relaxed by 2 / unrelaxed)", ("edge_options.lower_bound_relax",)),
    ("n_e (layout graph, 65 / paper's formula, 61)", ("edge_options.n_e_formula",)),
    ("template (row-offset search / plain laying)", ("mrf_options.template.search",)),
    ("MRF1 cloud (F + left-out candidates / F)", ("mrf_options.supplement_cloud",)),
    ("MRF optimiser (Levenberg–Marquardt / particle BP)", ("mrf", "mrf_options.mrf1.k_nearest", "mrf_options.mrf1.schedule",
                                            "mrf_options.mrf2.blob_rays", "mrf_options.mrf2.mobility",
                                            "mrf_options.mrf2.k_nearest", "mrf_options.mrf2.schedule")),
    ("Θ_d, stretch smoothness (on / off)", ("mrf_options.mrf1.weights.theta_stretch",)),
    ("Θ_h, handedness (on / off)", ("mrf_options.mrf1.weights.theta_hand",)),
    ("θ_b, blob term (on / off)", ("mrf_options.mrf2.weights.blob_weight", "mrf_options.mrf2.weights.blob_score_power")),
    ("measured dots (on / off)", ("mrf_options.mrf2.weights.measured_residual_ratio",
                                "mrf_options.mrf2.weights.relief_window_mm")),
    ("temporal mode (warm start, gap filling / per frame)", ("temporal", "mrf_options.template.warm_start")),
)
"""Each deviation of ``default`` from ``paper``: a name, "(default's choice / paper's choice)", and the
option paths it covers (docs/methods.md)."""


def get(values: dict[str, Any], path: str) -> Any:
    for key in path.split("."):
        values = values[key]
    return values


def subset(values: dict[str, Any], paths: tuple[str, ...]) -> dict[str, Any]:
    """The nested dict of ``values`` holding only ``paths``."""
    out: dict[str, Any] = {}
    for path in paths:
        *parents, leaf = path.split(".")
        node = out
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = get(values, path)
    return out


def run(session: Path, work: Path, name: str, values: dict[str, Any]) -> dict[str, Any]:
    config = resolve_config(values, {"frames": None})
    out = work / f"{name}.npz"
    out.unlink(missing_ok=True)
    start = time.perf_counter()
    track = run_track(session, out, config, restart=True)
    wall = time.perf_counter() - start
    ev = evaluate_track(track, session)
    per_frame = [sum(r.timings_s.values()) for r in track.meta.frames]
    solves = [r.diagnostics.get("lp_solves", 0) for r in track.meta.frames]
    return {
        "name": name, "mean_mm": ev.overall.mean_mm, "median_mm": ev.overall.median_mm, "p95_mm": ev.overall.p95_mm,
        "completeness": ev.completeness, "labels": ev.label_accuracy, "failed": len(track.failed_frames),
        "s_per_frame": float(np.mean(per_frame)), "wall_s": wall, "lp_solves_per_frame": float(np.mean(solves)),
    }


def table(rows: list[dict[str, Any]], first: str) -> str:
    def f(v: float, digits: int = 2) -> str:
        return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"

    lines = [f"| {first} | mean mm | median | p95 | complete | labels | failed | s/frame | LP solves/frame |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['label'].replace('|', '/')} | {f(r['mean_mm'])} | {f(r['median_mm'])} | {f(r['p95_mm'])} | "
                     f"{f(r['completeness'], 3)} | {f(r['labels'], 3)} | {r['failed']} | {f(r['s_per_frame'])} | "
                     f"{f(r['lp_solves_per_frame'], 1)} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--occluders", default="moderate")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--no-ablation", action="store_true")
    parser.add_argument("--only", nargs="*", help="run only the deviations whose name contains one of these")
    args = parser.parse_args()
    work = args.work
    session = work / f"small-{args.frames}-{args.occluders}-seed{args.seed}"
    if not (session / "calibration.toml").exists():
        make_capture(session, preset="small", n_frames=args.frames, occluders=args.occluders, seed=args.seed)
    work.mkdir(parents=True, exist_ok=True)
    paper, default = method_values("paper"), method_values("default")
    results: dict[str, Any] = {"session": str(session), "frames": args.frames, "occluders": args.occluders}
    main_rows = []
    for name in ("default", "paper"):
        row = run(session, work, name, {"method": name})
        row["label"] = f"`--method {name}`"
        main_rows.append(row)
    literal = subset(paper, ("candidate_options.prune_dominated",))
    literal["candidate_options"]["prune_dominated"] = False
    row = run(session, work, "paper-literal", {"method": "paper", **literal})
    row["label"] = "`paper`, literally (no dominated-ghost pruning)"
    main_rows.append(row)
    results["presets"] = main_rows
    print(f"capture: {session.name}\n")
    print(table(main_rows, "method"))
    if args.no_ablation:
        (work / "results.json").write_text(json.dumps(results, indent=1))
        return
    ablation = []
    for label, paths in DEVIATIONS:
        if args.only and not any(o in label for o in args.only):
            continue
        slug = "".join(c if c.isalnum() else "-" for c in label)[:40]
        a = run(session, work, "default+" + slug, {"method": "default", **subset(paper, paths)})
        b = run(session, work, "paper+" + slug, {"method": "paper", **subset(default, paths)})
        ablation.append({"deviation": label, "options": list(paths), "default_with_paper_choice": a,
                         "paper_with_default_choice": b})
        print(f"{label}: default→paper {a['mean_mm']:.2f} mm labels {a['labels']:.3f}; "
              f"paper→default {b['mean_mm']:.2f} mm labels {b['labels']:.3f}", flush=True)
    results["ablation"] = ablation
    (work / "results.json").write_text(json.dumps(results, indent=1))
    rows_a = [{**r["default_with_paper_choice"], "label": r["deviation"]} for r in ablation]
    rows_b = [{**r["paper_with_default_choice"], "label": r["deviation"]} for r in ablation]
    print("\n`default` with one deviation undone (the paper's choice):\n")
    print(table(rows_a, "deviation, set to the paper's choice in `default`"))
    print("\n`paper` with one deviation made (the default's choice):\n")
    print(table(rows_b, "deviation, set to the default's choice in `paper`"))


if __name__ == "__main__":
    main()
