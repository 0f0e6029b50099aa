"""calibrate board (rendered ChArUco recordings with a known rig) and calibration refinement from the tape."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spinemocap.calibration.bundle import EXTRINSICS, adjust_points, camera_rows, rig_from_rows
from spinemocap.calibration.perturb import perturb_rig
from spinemocap.cli.main import run
from spinemocap.io.anipose_toml import read_anipose_toml
from spinemocap.io.track import read_track
from spinemocap.synth.board import make_board_capture
from spinemocap.synth.presets import build_rig, rig_preset


def _board_args(info) -> list[str]:
    b = info.board
    return ["--square-mm", str(b.square_m * 1000), "--marker-mm", str(b.marker_m * 1000), "--squares",
            f"{b.squares_x}x{b.squares_y}", "--origin", "wall", "--origin-frame", "0"]


def _check_board_calibration(recording: Path, info, tmp_path: Path, *, max_px: float, max_mm: float,
                             extra: tuple[str, ...] = ()) -> None:
    out = tmp_path / "calibration.toml"
    assert run(["calibrate", "board", str(recording), "-o", str(out), "-q", *_board_args(info), *extra]) == 0
    rig = read_anipose_toml(out)
    truth = info.rig_in_board_frame
    assert rig.names == truth.names
    assert [c.fisheye for c in rig] == [c.fisheye for c in truth]
    error_mm = np.linalg.norm(rig.centres_m - truth.centres_m, axis=1) * 1000
    assert error_mm.max() < max_mm, error_mm
    import tomllib

    meta = tomllib.loads(out.read_text())["metadata"]
    assert meta["adjusted"] is True and meta["error"] < max_px
    assert sorted(p.name for p in (tmp_path / "calibration_overlays").iterdir()) == [f"{n}.jpg" for n in truth.names]


def test_calibrate_board_recovers_the_rendered_rig(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """6 cameras, 1224×800 (the paper's rig at half resolution), 40 board poses. The 2448×1600 rig is
    measured by ``benchmarks/bench_calibration.py board --preset paper`` (its render takes minutes)."""
    info = make_board_capture(tmp_path / "board", preset="half", n_frames=40, seed=0)
    _check_board_calibration(tmp_path / "board", info, tmp_path, max_px=0.2, max_mm=1.0)
    out = capsys.readouterr().out
    assert "mean reprojection error" in out and out.count("cam") >= 6


@pytest.mark.slow
def test_calibrate_board_fisheye(tmp_path: Path) -> None:
    """The ``small-fisheye`` rig (f = 600 px, OpenCV fisheye lenses, 1.2 m arc), 30 board poses, ``--fisheye``:
    measured 0.086 px and centres within 0.5–1.6 mm."""
    info = make_board_capture(tmp_path / "board", preset="small-fisheye", n_frames=30, seed=0)
    assert all(c.fisheye for c in info.rig)
    _check_board_calibration(tmp_path / "board", info, tmp_path, max_px=0.2, max_mm=2.5, extra=("--fisheye",))


def test_calibrate_board_warns_about_few_views_and_fails_clearly(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    info = make_board_capture(tmp_path / "board", preset="small", n_frames=12, seed=1, noise=False)
    out = tmp_path / "c.toml"
    assert run(["calibrate", "board", str(tmp_path / "board"), "-o", str(out), "-q", "--min-views", "50",
                *_board_args(info)]) == 0
    assert "warning: camera cam1: only" in capsys.readouterr().err
    assert run(["calibrate", "board", str(tmp_path / "board"), "-o", str(out), "-q", "--frames", "0:2",
                *_board_args(info)]) != 0
    assert "saw the board in" in capsys.readouterr().err
    assert run(["calibrate", "board", str(tmp_path / "nothing"), "-o", str(out)]) != 0


def test_bundle_adjustment_of_points_holds_the_gauge_and_fits() -> None:
    """Free extrinsics and points: the fit reaches the noise, and the rig's mean pose and size stay put."""
    rng = np.random.default_rng(0)
    truth = build_rig(rig_preset("small"), np.array([0.0, 0.0, 1.1]), seed=0)
    points = np.array([0.0, 0.0, 1.1]) + rng.uniform(-0.2, 0.2, (150, 3))
    pixels = truth.project(points)  # (C, P, 2)
    inside = np.stack([cam.in_image(p) for cam, p in zip(truth, pixels, strict=True)])  # (C, P)
    cam_index, point_index = np.nonzero(inside)
    observed = pixels[cam_index, point_index] + rng.normal(0, 0.05, (len(cam_index), 2))
    start = perturb_rig(truth, rotation_deg=0.02, translation_mm=1.0, focal_rel=0.0, seed=3)
    rows = camera_rows(start)
    initial_points = start.triangulate(np.where(inside[..., None], pixels, np.nan))
    result = adjust_points(rows, np.zeros(len(truth), bool), EXTRINSICS, initial_points, cam_index, point_index,
                           observed)
    refined = rig_from_rows(result.rows, truth)
    assert result.residual_px.mean() < 0.08 < result.initial_px.mean()
    assert np.allclose(refined.centres_m.mean(axis=0), start.centres_m.mean(axis=0), atol=1e-6)


@pytest.fixture(scope="module")
def small_capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from spinemocap.synth import make_capture

    root = tmp_path_factory.mktemp("refine") / "session"
    make_capture(root, preset="small", n_frames=4, seed=3)
    return root


def test_calibrate_refine_and_track_refine_calibration(small_capture: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    plain = tmp_path / "plain.npz"
    assert run(["track", str(small_capture), "-o", str(plain), "-q"]) == 0
    raw = np.load(plain)["meta"].tobytes().decode()
    assert "refinement" not in json.loads(raw)  # tracks without refinement: meta as before
    assert read_track(plain).original_rig is None
    refined_toml = tmp_path / "refined.toml"
    assert run(["calibrate", "refine", str(small_capture), "--track", str(plain), "-o", str(refined_toml), "-q"]) == 0
    out = capsys.readouterr().out
    assert "before px" in out and "after px" in out
    assert len(read_anipose_toml(refined_toml)) == 6
    both = tmp_path / "both.npz"
    assert run(["track", str(small_capture), "-o", str(both), "--refine-calibration", "-q"]) == 0
    track = read_track(both)
    assert track.meta.refinement is not None
    assert track.original_rig is not None and track.original_rig.names == track.rig.names
    cameras = track.meta.refinement.summary["cameras"]
    assert len(cameras) == 6
    refined_errors = [c["after_px"] for c in cameras if c["after_px"] is not None]
    assert refined_errors and max(refined_errors) < 0.3
