"""Synthetic capture options: video and JPEG output, motion blur, motions and skin stretch, layouts, CLI."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from spinemocap.cli.main import app
from spinemocap.errors import UsageError
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.layout import kinesio_layout
from spinemocap.synth import make_capture
from spinemocap.synth.body import BackSurface, BodyShape
from spinemocap.synth.motion import MOTIONS, motion_poses
from spinemocap.synth.tape import TapeModel

render = pytest.mark.render


@render
def test_video_session_matches_png_frames(tmp_path: Path) -> None:
    png = make_capture(tmp_path / "png", n_frames=2, seed=5)
    vid = make_capture(tmp_path / "vid", n_frames=2, seed=5, video=True, video_codec="MJPG")
    assert sorted(p.name for p in (vid.session_dir / "videos").iterdir()) == [f"cam{i}.avi" for i in range(1, 7)]
    assert not (vid.session_dir / "images").exists()
    with open_session(png.session_dir) as a, open_session(vid.session_dir) as b:
        assert b.n_frames == 2
        for x, y in zip(a.read_frame(1), b.read_frame(1), strict=True):
            assert np.mean(np.abs(x.astype(float) - y.astype(float))) < 4.0  # MJPG compression only


@render
def test_mp4_bit_rate_changes_the_file_and_its_fidelity(tmp_path: Path) -> None:
    """A lower ``video_bitrate_mbps`` writes smaller files that are further from the PNG render of
    the same frames (luma PSNR), and the recorded achieved rate is the files' size over time."""
    kw = dict(n_frames=12, seed=4, n_cams=2)
    png = make_capture(tmp_path / "png", **kw)
    results = {}
    for mbps in (0.3, 3.0):
        info = make_capture(tmp_path / f"mp4-{mbps}", video=True, video_codec="mp4v", video_bitrate_mbps=mbps, **kw)
        path = info.session_dir / "videos" / "cam2.mp4"
        achieved = load_ground_truth(info.session_dir).meta.capture["video_bitrate_achieved_mbps"]
        assert isinstance(achieved, list)
        assert achieved[1] == pytest.approx(8e-6 * path.stat().st_size * info.rate_hz / 12)
        psnr = []
        with open_session(png.session_dir) as a, open_session(info.session_dir) as b:
            for f in range(12):
                ref, got = (cv2.cvtColor(im[1], cv2.COLOR_RGB2YUV)[..., 0].astype(float)
                            for im in (a.read_frame(f), b.read_frame(f)))
                psnr.append(10 * np.log10(255**2 / np.mean((ref - got) ** 2)))
        results[mbps] = (path.stat().st_size, float(np.mean(psnr)))
    (low_size, low_psnr), (high_size, high_psnr) = results[0.3], results[3.0]
    print("mp4v (bytes, luma PSNR dB) by requested Mbit/s:", results)
    assert high_size > 2.0 * low_size, results
    assert high_psnr > low_psnr + 0.8 and low_psnr > 28.0, results  # measured: 36.8 vs 38.3 dB


@render
def test_jpeg_images_and_no_noise(tmp_path: Path) -> None:
    info = make_capture(tmp_path / "jpg", n_frames=1, seed=2, image_format="jpg", noise=False)
    files = sorted((info.session_dir / "images" / "cam3").iterdir())
    assert [f.name for f in files] == ["000000.jpg"]
    assert cv2.imread(str(files[0])).shape == (400, 612, 3)


@render
def test_motion_blur_smears_but_keeps_centres(tmp_path: Path) -> None:
    sharp = make_capture(tmp_path / "sharp", n_frames=2, motion="serve", seed=4, noise=False)
    blurred = make_capture(tmp_path / "blur", n_frames=2, motion="serve", seed=4, noise=False,
                           motion_blur=True, exposure_ms=8.0, blur_samples=4)
    gt_a, gt_b = load_ground_truth(sharp.session_dir), load_ground_truth(blurred.session_dir)
    np.testing.assert_allclose(gt_a.dots_m, gt_b.dots_m)
    a = cv2.imread(str(sharp.session_dir / "images" / "cam3" / "000001.png")).astype(float)
    b = cv2.imread(str(blurred.session_dir / "images" / "cam3" / "000001.png")).astype(float)
    changed = np.abs(a - b).max(axis=-1) > 10
    assert 0.001 < changed.mean() < 0.2
    # blurred edges: fewer strong gradients
    grad = [np.abs(np.diff(x[..., 2], axis=1)).sum() for x in (a, b)]
    assert grad[1] < grad[0]


@pytest.mark.parametrize("motion", sorted(MOTIONS))
def test_motions_ranges_and_speeds(motion: str) -> None:
    shape = BodyShape.from_seed(0)
    times = np.arange(0, 3.0, 0.01)
    poses = motion_poses(motion, times, shape, seed=0)
    assert len(poses) == len(times)
    flex = np.array([p.flexion_rad for p in poses])
    twist = np.array([p.twist_rad + p.pelvis_rotvec[2] for p in poses])
    max_twist_deg = 100 if motion == "golf-swing" else 60  # pelvis 40° plus thorax 50° at the top
    assert np.all(np.abs(flex) < np.deg2rad(45)) and np.all(np.abs(twist) < np.deg2rad(max_twist_deg))
    if motion == "golf-swing":
        assert np.abs(np.diff(twist)).max() / 0.01 > 6.0  # the downswing
    if motion == "serve":
        assert np.abs(np.diff(twist)).max() / 0.01 > 3.0  # rad/s: a fast twist
    if motion == "hip-circles":
        lateral = np.array([p.lateral_rad for p in poses])
        assert np.ptp(lateral) > np.deg2rad(10)


def test_forward_bend_stretches_the_skin_along_the_back() -> None:
    shape = BodyShape.from_seed(0)
    layout = kinesio_layout(9)
    tape = TapeModel.build(shape, layout, start_m=0.17, step_mm=5.0)
    poses = motion_poses("forward-bend", np.array([0.0, 1.6]), shape, seed=0)
    first, last = layout.index("R01L"), layout.index("R09L")
    lengths = []
    for pose in poses:
        holes, _ = tape.holes(BackSurface(shape, pose))
        lengths.append(np.linalg.norm(holes[last] - holes[first]))
    assert lengths[0] == pytest.approx(0.176, abs=0.004)  # rest pose: laid without stretch (8 × 22 mm)
    assert 1.03 < lengths[1] / lengths[0] < 1.2


def test_tape_is_unstretched_on_the_rest_pose() -> None:
    from spinemocap.synth.tape import rest_pose

    shape = BodyShape.from_seed(1)
    layout = kinesio_layout(5)
    tape = TapeModel.build(shape, layout, start_m=0.2, step_mm=5.0)
    holes, normals = tape.holes(BackSurface(shape, rest_pose(shape)))
    d_3d = np.linalg.norm(holes[layout.edges[:, 0]] - holes[layout.edges[:, 1]], axis=1)
    np.testing.assert_allclose(d_3d * 1000, layout.edge_lengths_mm, rtol=0.01)  # chords of short arcs
    assert np.all(normals[:, 1] < -0.8)  # the back faces −Y
    assert np.all(holes[layout.rows == 1, 2] < holes[layout.rows == 5, 2].min())  # row 1 lowest
    left = [layout.index(lab) for lab in layout.labels if lab.endswith("L")]
    right = [layout.index(lab) for lab in layout.labels if lab.endswith("R")]
    assert np.all(holes[left, 0] < holes[right, 0])  # L = subject's left = −X


def test_bad_options_are_usage_errors(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="choose one of"):
        make_capture(tmp_path / "a", preset="huge")
    with pytest.raises(UsageError, match="choose one of"):
        make_capture(tmp_path / "b", motion="moonwalk")
    with pytest.raises(UsageError, match="colour"):
        make_capture(tmp_path / "c", tape_colour="plaid")
    with pytest.raises(UsageError, match="occluder"):
        make_capture(tmp_path / "d", occluders="some")


@render
def test_cli_synth_with_stats_and_rows(tmp_path: Path) -> None:
    out = tmp_path / "cli"
    result = CliRunner().invoke(app, ["synth", str(out), "--frames", "2", "--rows", "5", "--tape-colour", "black",
                                      "--occluders", "moderate", "--stats", "--quiet"])
    assert result.exit_code == 0, result.output
    assert "4+" in result.output and "fewer than 4" in result.output
    gt = load_ground_truth(out)
    assert len(gt.labels) == 12 and gt.meta.capture["tape_colour"] == "black"
    again = CliRunner().invoke(app, ["synth", str(out), "--frames", "1"])
    assert again.exit_code != 0  # refuses to overwrite without --overwrite
