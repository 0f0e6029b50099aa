"""Exporters: file export speed, and OpenSim IK accuracy and speed on spine motion with known angles.

Run: ``python benchmarks/bench_export.py`` (``--frames N`` for the IK trials, default 300) — prints
markdown tables:

1. writing 1000 frames × 22 dots to C3D, TRC and CSV (median of 5 runs);
2. IK on synthetic trials (``spinemocap.synth.spine_motion``): a tape on a lordotic back, the
   generated S1–L1 spine driven through known intervertebral angles (FE ±8°, LB ±4°, AR ±1.5° per
   level, scaled by the levels' ranges of motion unless "random"), OpenSim forward kinematics for
   the markers, Gaussian noise per coordinate, 5 % missing and 10 % one-view-inferred dots; the first
   0.5 s are a still reference posture (averaged, ``reference=(0, 50)``). Errors are RMS over frames
   of IK angle − truth, then mean (and max) over the 5 levels; marker RMS is against the observed
   (noisy) markers;
3. IK speed on the two third-party models (``../shared/data/opensim``).
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spinemocap.export.c3d import write_c3d
from spinemocap.export.opensim.export import OpenSimOptions, export_opensim
from spinemocap.export.prepare import filter_trajectories
from spinemocap.export.trc import write_trc
from spinemocap.layout import kinesio_layout
from spinemocap.synth.spine_motion import synthetic_spine_trial

LAYOUT = kinesio_layout(9)
MODELS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "opensim"


def median_time(fn: object, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def file_speed(tmp: Path) -> None:
    traj = synthetic_spine_trial(LAYOUT, n_frames=1000, noise_mm=1.0, missing_fraction=0.05, seed=0).trajectories
    from spinemocap_exporters.csv_exporter import CsvExporter

    c3d_s = median_time(lambda: write_c3d(traj, tmp / "b.c3d", layout=LAYOUT))
    trc_s = median_time(lambda: write_trc(traj, tmp / "b.trc"))
    csv_s = median_time(lambda: CsvExporter().export(traj, tmp / "b.csv"))
    print("### Writing 1000 frames × 22 dots (median of 5)\n")
    print("| file | seconds |\n|---|---|")
    print(f"| C3D | {c3d_s:.3f} |\n| TRC | {trc_s:.3f} |\n| C3D + TRC | {c3d_s + trc_s:.3f} |\n| CSV | {csv_s:.3f} |\n")


@dataclass(frozen=True)
class Scenario:
    name: str
    noise_mm: float = 1.0
    filter_hz: float | None = None
    spine_dof: str = "regularised"
    distribution: str = "rom"
    pitch_jitter: float = 0.0
    skin_depth_m: float = 0.07
    static: bool = True


SCENARIOS = (
    Scenario("1 mm, default (regularised)"),
    Scenario("1 mm, Butterworth 6 Hz", filter_hz=6.0),
    Scenario("1 mm, free LB/AR", spine_dof="free"),
    Scenario("1 mm, coupled LB/AR", spine_dof="coupled"),
    Scenario("1 mm, random LB/AR spread, regularised", distribution="random"),
    Scenario("1 mm, random LB/AR spread, coupled", spine_dof="coupled", distribution="random"),
    Scenario("1 mm, 6 Hz, other subject (±15 % segments, 55 mm depth)", filter_hz=6.0, pitch_jitter=0.15,
             skin_depth_m=0.055),
    Scenario("2 mm, default", noise_mm=2.0),
    Scenario("2 mm, free LB/AR", noise_mm=2.0, spine_dof="free"),
    Scenario("1 mm, one-frame reference (no still period)", static=False),
)


def ik_accuracy(tmp: Path, n_frames: int) -> None:
    print(f"### IK on known spine motion ({n_frames} frames at 100 Hz, generated S1–L1 model, 22 dots)\n")
    print("| scenario | marker RMS mm | FE RMS ° mean (max) | LB RMS ° mean (max) | AR RMS ° mean (max) "
          "| IK ms/frame wall (CPU) | export s |")
    print("|---|---|---|---|---|---|---|")
    for i, sc in enumerate(SCENARIOS):
        trial = synthetic_spine_trial(LAYOUT, n_frames=n_frames, noise_mm=sc.noise_mm, missing_fraction=0.05,
                                      inferred_fraction=0.1, static_s=0.5 if sc.static else 0.0,
                                      amplitude_deg=(8.0, 4.0, 1.5), distribution=sc.distribution,
                                      pitch_jitter=sc.pitch_jitter, skin_depth_m=sc.skin_depth_m, seed=11)
        traj = trial.trajectories
        if sc.filter_hz:
            traj = filter_trajectories(traj, sc.filter_hz)
        start = time.perf_counter()
        result = export_opensim(traj, tmp / f"ik{i}", LAYOUT,
                                OpenSimOptions(reference=(0, 50) if sc.static else (0, 1), spine_dof=sc.spine_dof,
                                               plots=False))
        total = time.perf_counter() - start
        rms = np.sqrt(np.nanmean((result.ik.angles_deg - trial.truth_angles_deg) ** 2, axis=0))  # (J, 3)
        cells = " | ".join(f"{rms[:, m].mean():.2f} ({rms[:, m].max():.2f})" for m in range(3))
        print(f"| {sc.name} | {result.ik.rms_error_mm():.2f} | {cells} | {result.ik.ms_per_frame:.1f} "
              f"({result.ik.cpu_ms_per_frame:.1f}) | {total:.1f} |")
    print()


def user_models(tmp: Path, n_frames: int) -> None:
    trial = synthetic_spine_trial(LAYOUT, n_frames=n_frames, noise_mm=1.0, static_s=0.2, seed=3,
                                  amplitude_deg=(8.0, 4.0, 1.5))
    print(f"### IK speed on third-party models ({n_frames} frames, 22 tape markers)\n")
    print("| model | unlocked coordinates | IK ms/frame wall (CPU) | marker RMS mm | export s |\n|---|---|---|---|---|")
    for name in ("christophy2012_skeletonOnly.osim", "p2s_Model_Pose2Sim_muscles_flex.osim"):
        start = time.perf_counter()
        result = export_opensim(trial.trajectories, tmp / name, LAYOUT,
                                OpenSimOptions(model_path=MODELS / name, reference=(0, 20), plots=False))
        total = time.perf_counter() - start
        free = len(result.ik.coordinate_names) - len(result.summary.get("locked_coordinates", []))
        print(f"| {name} | {free} | {result.ik.ms_per_frame:.1f} ({result.ik.cpu_ms_per_frame:.1f}) "
              f"| {result.ik.rms_error_mm():.2f} | {total:.1f} |")
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=300, help="frames per IK trial")
    args = parser.parse_args()
    import os

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, load {load:.1f}, Python {platform.python_version()}\n")
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        file_speed(tmp)
        ik_accuracy(tmp, args.frames)
        user_models(tmp, min(args.frames, 100))


if __name__ == "__main__":
    main()
