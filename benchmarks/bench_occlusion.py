"""Accuracy of the whole `spinemocap track` under the paper's occlusion regimes; prints Markdown.

    python benchmarks/bench_occlusion.py --preset small --frames 20 [--colour trained|session]

``--colour trained`` (default): the tape's colour model is trained once, as a lab would per tape
colour, with `spinemocap detector train --detector classical` on a separate, unoccluded capture
(another seed), and each session is tracked with `--weights`. ``--colour session``: what
`spinemocap track SESSION` does with no options — the colour is learned from frames of the
(occluded) session itself. Each occlusion preset is rendered once, tracked and evaluated against
ground truth.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from spinemocap.cli.main import run
from spinemocap.config import resolve_config
from spinemocap.evaluation.tracks import evaluate_track
from spinemocap.synth import make_capture
from spinemocap.tracking import run_track

PAPER = {"none": 5.55, "moderate": 6.17, "heavy": 7.89}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--preset", default="small")
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--mrf", default="fast")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--occlusion", nargs="*", default=["none", "moderate", "heavy"])
    parser.add_argument("--colour", choices=("trained", "session"), default="trained")
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "spinemocap-bench-occlusion")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    train = args.work / f"train-{args.preset}"
    if not (train / "calibration.toml").exists():
        make_capture(train, preset=args.preset, n_frames=4, seed=args.seed + 1000)
    weights = args.work / f"tape-colour-{args.preset}.npz"
    if args.colour == "trained" and run(["detector", "train", str(train), "--detector", "classical",
                                         "--out", str(weights)]) != 0:
        raise SystemExit("training the colour model failed")
    options = {"tape_detector_options": {"weights": str(weights)}} if args.colour == "trained" else {}
    print(f"### tracking under occlusion: preset `{args.preset}`, {args.frames} frames, mrf `{args.mrf}`, "
          f"motion hip-circles, seed {args.seed}, tape colour {args.colour}\n")
    print("| occlusion | paper mean mm | mean mm | median mm | p95 mm | completeness | label accuracy | "
          "failed frames | error by cameras 0 / 1 / 2 / 3 / 4+ (mm) | s/frame |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|---:|")
    for occlusion in args.occlusion:
        session = args.work / f"{args.preset}-{occlusion}-{args.frames}-{args.seed}"
        if not (session / "calibration.toml").exists():
            make_capture(session, preset=args.preset, n_frames=args.frames, occluders=occlusion, seed=args.seed)
        config = resolve_config({"mrf": args.mrf, **options})
        t0 = time.perf_counter()
        track = run_track(session, args.work / f"{session.name}-{args.colour}.track.npz", config, restart=True)
        seconds = (time.perf_counter() - t0) / len(track.frames)
        ev = evaluate_track(track, session)
        o = ev.overall
        views = " / ".join("–" if s.n == 0 else f"{s.mean_mm:.2f}" for s in ev.by_views().values())
        print(f"| {occlusion} | {PAPER.get(occlusion, float('nan')):.2f} | {o.mean_mm:.3f} | {o.median_mm:.3f} | "
              f"{o.p95_mm:.3f} | {ev.completeness:.3f} | {ev.label_accuracy:.4f} | {len(track.failed_frames)} | "
              f"{views} | {seconds:.2f} |")


if __name__ == "__main__":
    main()
