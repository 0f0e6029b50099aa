"""Calibration: `calibrate board` on rendered board recordings, and tracking with a perturbed calibration,
with and without `track --refine-calibration`; prints tables (docs/benchmarks.md, "Calibration").

    python benchmarks/bench_calibration.py board --preset half --frames 40 [--out DIR]
    python benchmarks/bench_calibration.py refine --preset small --frames 40 --motion forward-bend [--world-error] [--out DIR]

``board``: camera-centre errors against the true rig (in the origin board's frame, and after the best
similarity transform, which separates the calibration from the pose of the one origin board).
``refine``: mean 3D error (``evaluate_track``) of tracks made with the exact calibration, with the test
bed's calibration error (``synth --calibration-error-px``: internal error only, the world frame exact at
the tape) and with it refined (``track --refine-calibration``); ``--world-error`` adds a perturbation
whose world frame is off too (``calibration.perturb.perturb_rig``). Columns: raw; "world", how far the
calibration's world-frame error moves the tape (``calibration.gauge.scene_gauge``: from the calibration
and the holes' true images, not from the track); "aligned", the track with that world-frame error
taken out; "shape", after the best similarity of the track itself onto the ground truth.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _similarity_aligned(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a (N, 3)`` moved by the similarity transform that best fits it onto ``b`` (Umeyama)."""
    ma, mb = a.mean(0), b.mean(0)
    u, s, vt = np.linalg.svd((b - mb).T @ (a - ma))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    scale = np.trace(np.diag(s) @ d) / np.sum((a - ma) ** 2)
    return scale * (a - ma) @ rot.T + mb


def _cli(*args: object) -> tuple[str, float]:
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "spinemocap.cli.main", *map(str, args), "-q"], capture_output=True,
                          text=True)
    if done.returncode:
        raise SystemExit(done.stderr)
    return done.stdout, time.perf_counter() - t0


def board(args: argparse.Namespace, out: Path) -> None:
    from spinemocap.io.anipose_toml import read_anipose_toml
    from spinemocap.synth.board import make_board_capture

    t0 = time.perf_counter()
    info = make_board_capture(out / "board", preset=args.preset, n_frames=args.frames, seed=args.seed)
    render_s = time.perf_counter() - t0
    b = info.board
    stdout, calib_s = _cli("calibrate", "board", out / "board", "-o", out / "calibration.toml", "--square-mm",
                           b.square_m * 1000, "--marker-mm", b.marker_m * 1000, "--origin", "wall", "--origin-frame", 0)
    print(stdout)
    rig, truth = read_anipose_toml(out / "calibration.toml"), info.rig_in_board_frame
    raw = np.linalg.norm(rig.centres_m - truth.centres_m, axis=1) * 1000
    aligned = np.linalg.norm(_similarity_aligned(rig.centres_m, truth.centres_m) - truth.centres_m, axis=1) * 1000
    focal = [100 * (a.matrix[0, 0] / t.matrix[0, 0] - 1) for a, t in zip(rig, truth, strict=True)]
    print(f"{args.preset} ({truth[0].size_px[0]}×{truth[0].size_px[1]}), {args.frames} board poses: render "
          f"{render_s:.0f} s, calibrate {calib_s:.0f} s")
    print(f"{'camera':<8}{'centre mm':>11}{'aligned mm':>12}{'focal %':>9}")
    for cam, r, a, f in zip(truth, raw, aligned, focal, strict=True):
        print(f"{cam.name:<8}{r:>11.3f}{a:>12.3f}{f:>9.3f}")
    print(f"{'max':<8}{raw.max():>11.3f}{aligned.max():>12.3f}")


def refine(args: argparse.Namespace, out: Path) -> None:
    from spinemocap.calibration.gauge import scene_gauge
    from spinemocap.calibration.perturb import perturb_rig
    from spinemocap.evaluation.tracks import evaluate_track
    from spinemocap.io.anipose_toml import read_anipose_toml
    from spinemocap.io.calibration import write_calibration
    from spinemocap.io.ground_truth import load_ground_truth
    from spinemocap.io.track import read_track
    from spinemocap.synth import make_capture

    rows = []
    for error_px in args.errors:
        session = out / f"session_{error_px}"
        make_capture(session, preset=args.preset, n_frames=args.frames, seed=args.seed, motion=args.motion,
                     calibration_error_px=error_px)
        gt = load_ground_truth(session)
        truth = read_anipose_toml(session / "ground_truth" / "calibration_true.toml")
        runs = [("exact", session / "ground_truth" / "calibration_true.toml", False),
                (f"test bed {error_px} px", session / "calibration.toml", False),
                (f"test bed {error_px} px, refined", session / "calibration.toml", True)]
        if args.world_error:  # the same size of error with its world-frame part left in (perturb_rig, no gauge kept)
            scale = error_px / 0.3  # the defaults give about 0.3 px
            bad = perturb_rig(truth, rotation_deg=0.01 * scale, translation_mm=0.5 * scale, focal_rel=0.001 * scale,
                              seed=1)
            write_calibration(bad, out / f"world_{error_px}.toml", metadata={"fps": 100.0})
            runs += [(f"with world-frame error, {error_px} px", out / f"world_{error_px}.toml", False),
                     (f"with world-frame error, {error_px} px, refined", out / f"world_{error_px}.toml", True)]
        tracks = {}
        for name, calibration, refined in runs:
            path = out / f"{name.replace(' ', '_').replace(',', '')}.npz"
            stdout, dt = _cli("track", session, "-o", path, "--calibration", calibration,
                              *(["--refine-calibration"] if refined else []))
            if refined:
                print(stdout)
            tracks[name] = (read_track(path), dt)
        dots, seen = gt.dots_m.reshape(-1, 3), gt.visible.reshape(-1, len(truth)).T  # (T·D, 3), (C, T·D)
        for name, (track, dt) in tracks.items():
            p, g = track.positions_m, gt.dots_m[track.frames]
            ok = np.all(np.isfinite(p), axis=-1)
            # the calibration's world-frame error at the tape: true world → the track's (from the calibration
            # and the true images of the holes, not from the track)
            gauge = scene_gauge(track.rig, truth, dots, seen)
            raw = evaluate_track(track, session).overall.mean_mm
            aligned = float(np.linalg.norm(gauge.inverse().apply(p[ok]) - g[ok], axis=1).mean() * 1000)
            world_mm = gauge.moved_mm(g[ok])
            shape = float(np.linalg.norm(_similarity_aligned(p[ok], g[ok]) - g[ok], axis=1).mean() * 1000)
            rows.append((name, raw, world_mm, aligned, shape, dt))
    print(f"{args.preset}, {args.frames} frames of {args.motion}, seed {args.seed}")
    print(f"{'calibration':<42}{'raw mm':>8}{'world mm':>10}{'aligned mm':>12}{'shape mm':>10}{'track s':>9}")
    for name, raw, world_mm, aligned, shape, dt in rows:
        print(f"{name:<42}{raw:>8.3f}{world_mm:>10.3f}{aligned:>12.3f}{shape:>10.3f}{dt:>9.0f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=["board", "refine"])
    parser.add_argument("--preset", default="half")
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--motion", default="forward-bend")
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--errors", type=float, nargs="+", default=[0.5, 1.0])
    parser.add_argument("--world-error", action="store_true",
                        help="also a perturbation with its world-frame part left in (perturb_rig, no gauge kept)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    out = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="bench_calibration_"))
    try:
        (board if args.what == "board" else refine)(args, out)
    finally:
        if args.out is None:
            shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
