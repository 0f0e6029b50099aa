"""Appearance, imperfect cameras, motions and the conditions benchmark: checks against ground truth
that do not trust the renderer (numbers measured in the written images and calibration files)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from spinemocap.cli.main import app
from spinemocap.io.calibration import read_calibration
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.layout import TapeLayout
from spinemocap.synth import make_capture
from spinemocap.synth.body import BodyShape
from spinemocap.synth.cameras import exposure_schedule
from spinemocap.synth.colours import SKIN_TONES, TAPE_COLOURS
from spinemocap.synth.skin import SkinMotion
from spinemocap.synth.tape import TapeModel
from spinemocap.synth.verify import hole_centroids, hole_ellipses

render = pytest.mark.render
SPARSE = TapeLayout("sparse", ("a", "b", "c"), np.array([[0.0, 0.0], [0.0, 60.0], [0.0, 120.0]]),
                    dot_diameter_mm=10.0, tape_width_mm=50.0)


def test_fitzpatrick_scale_darkens_monotonically() -> None:
    lum = [np.dot(SKIN_TONES[f"fitzpatrick-{k}"], (0.2126, 0.7152, 0.0722)) for k in range(1, 7)]
    assert np.all(np.diff(lum) < 0) and lum[0] > 0.75 and lum[-1] < 0.2
    assert {"black", "white", "beige", "blue", "pink", "red", "green"} <= set(TAPE_COLOURS)


def test_exposure_schedule_integrates_each_row_over_its_window() -> None:
    exposure, readout, height = 0.004, 0.010, 50
    sched = exposure_schedule(exposure_s=exposure, readout_s=readout, height_px=height, speed_px_s=2000.0)
    assert sched.n % 2 == 1 and sched.offsets_s[sched.middle] == pytest.approx(0.0, abs=1e-12)
    # bins no wider than 0.5 px of motion
    assert (exposure + readout) / sched.n * 2000.0 <= 0.5 + 1e-9 or sched.n == 64
    weights = sched.row_weights
    assert weights is not None and np.allclose(weights.sum(axis=0), 1.0)
    rows = (np.arange(height) / (height - 1) - 0.5) * readout
    mean_t = (weights * sched.offsets_s[:, None]).sum(axis=0)
    np.testing.assert_allclose(mean_t, rows, atol=(exposure + readout) / sched.n)
    spread = np.sqrt((weights * (sched.offsets_s[:, None] - mean_t) ** 2).sum(axis=0))
    np.testing.assert_allclose(spread, exposure / np.sqrt(12), rtol=0.1)  # a box of width = exposure
    glob = exposure_schedule(exposure_s=exposure, readout_s=0.0, height_px=height, speed_px_s=2000.0)
    assert glob.row_weights is None and np.ptp(glob.offsets_s) == pytest.approx(exposure * (1 - 1 / glob.n))


def test_skin_motion_stretch_peaks_at_the_requested_fraction() -> None:
    shape = BodyShape.from_seed(0)
    tape = TapeModel.build(shape, SPARSE, start_m=0.17, step_mm=5.0)
    skin = SkinMotion.create(tape, shape, stretch=0.10, slide_mm=0.0, seed=1)
    s = np.linspace(tape.s.min(), tape.s.max(), 2001)
    for t in (0.0, 0.4, 1.1):
        s_new, _ = skin.displace(s, np.zeros_like(s), t)
        local = np.diff(s_new) / np.diff(s)
        assert local.max() == pytest.approx(1 + 0.10 * skin.level(t), abs=1e-4)
        assert local.min() == pytest.approx(1.0, abs=1e-3)


@render
def test_written_calibration_is_off_by_the_stated_error(tmp_path: Path) -> None:
    info = make_capture(tmp_path / "s", n_frames=2, seed=3, noise=False, calibration_error_px=0.5)
    gt = load_ground_truth(info.session_dir)
    true_rig, written = gt.true_rig(), read_calibration(info.session_dir / "calibration.toml")
    per_camera = []
    for c, (cam_t, cam_w) in enumerate(zip(true_rig, written, strict=True)):
        seen = gt.visible[:, :, c] if gt.visible[:, :, c].any() else gt.in_image[:, :, c]  # as the generator sizes it
        pts = gt.dots_m[seen]
        per_camera.append(np.sqrt(np.mean(np.sum((cam_t.project(pts) - cam_w.project(pts)) ** 2, axis=1))))
        assert per_camera[-1] > 0.05 and not np.allclose(cam_t.matrix, cam_w.matrix)
    assert np.sqrt(np.mean(np.square(per_camera))) == pytest.approx(0.5, rel=0.01)  # the RMS over the cameras
    assert gt.meta.capture["calibration_error_achieved_px"] == pytest.approx(per_camera, rel=1e-6)
    # internal error only: the written rig triangulates the holes' true images where they are, up to a shape error
    from spinemocap.calibration.gauge import scene_gauge

    flat_seen = gt.visible.reshape(-1, len(true_rig)).T
    assert scene_gauge(written, true_rig, gt.dots_m.reshape(-1, 3), flat_seen).moved_mm(gt.dots_m) < 0.01
    residual = gt.meta.capture["calibration_triangulation_residual_px"]
    assert isinstance(residual, float) and 0.05 < residual < 0.5


def _skin_weight(image: np.ndarray, centre: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    u0, v0 = np.rint(centre).astype(int)
    win = image[v0 - half:v0 + half + 1, u0 - half:u0 + half + 1, 2].astype(float)  # red (BGR image)
    vv, uu = np.mgrid[v0 - half:v0 + half + 1, u0 - half:u0 + half + 1]
    lo, hi = np.percentile(win, 2), np.percentile(win, 99.5)
    return np.clip((win - lo) / (hi - lo), 0, 1), uu.astype(float), vv.astype(float)


@render
def test_blur_extent_matches_exposure_times_image_speed(tmp_path: Path) -> None:
    kw = dict(n_frames=1, seed=4, noise=False, motion="golf-swing", layout=SPARSE, start_s=0.95)  # downswing
    sharp = make_capture(tmp_path / "sharp", **kw)
    blur = make_capture(tmp_path / "blur", motion_blur=True, exposure_ms=12.0, **kw)
    gt = load_ground_truth(blur.session_dir)
    assert np.array_equal(gt.projected_px, load_ground_truth(sharp.session_dir).projected_px)
    blur_px = np.load(gt.directory / "arrays.npz")["blur_px"]
    renders = np.load(gt.directory / "arrays.npz")["renders_per_image"]
    checked = 0
    for c, name in enumerate(gt.camera_names):
        a = cv2.imread(str(sharp.session_dir / "images" / name / "000000.png"))
        b = cv2.imread(str(blur.session_dir / "images" / name / "000000.png"))
        for d in np.flatnonzero(gt.visible[0, :, c]):
            length = blur_px[0, d, c]
            if length < 3.0 or d != 1:  # the middle hole: skin beyond the tape's ends stays out of the window
                continue
            # the direction of the image motion, from the projections just before and after
            assert renders[0, c] >= 2 * length - 1  # ≤ 0.5 px between renders
            half = int(np.ceil(length / 2 + 6))
            p = gt.projected_px[0, d, c]
            covs = []
            for image in (a, b):
                w, uu, vv = _skin_weight(image, p, half)
                mu = np.array([(w * uu).sum(), (w * vv).sum()]) / w.sum()
                du, dv = uu - mu[0], vv - mu[1]
                covs.append(np.array([[(w * du * du).sum(), (w * du * dv).sum()],
                                      [(w * du * dv).sum(), (w * dv * dv).sum()]]) / w.sum())
            # a box of length L along the motion adds L²/12 · d dᵀ to the blob's covariance
            measured = np.sqrt(12 * np.trace(covs[1] - covs[0]))
            assert measured == pytest.approx(length, rel=0.2), (name, d)
            checked += 1
    assert checked >= 2


@render
def test_desynchronised_cameras_show_the_offset_instant(tmp_path: Path) -> None:
    info = make_capture(tmp_path / "d", n_frames=1, seed=6, noise=False, motion="golf-swing", start_s=0.95,
                        desync_ms=8.0)
    gt = load_ground_truth(info.session_dir)
    offsets = np.load(gt.directory / "arrays.npz")["camera_time_offsets_s"]
    assert offsets[0] == 0.0 and np.all((offsets >= 0) & (offsets <= 0.008)) and offsets.max() > 0.002
    assert gt.meta.capture["camera_time_offsets_ms"] == pytest.approx(list(offsets * 1000))
    rig = gt.true_rig()
    radius = float(gt.meta.capture["dot_radius_m"])  # type: ignore[arg-type]
    c = int(np.argmax(offsets))
    cam = rig[c]
    seen = np.flatnonzero(gt.visible[0, :, c])
    image = cv2.imread(str(info.session_dir / "images" / cam.name / "000000.png"))
    at_offset = gt.projected_px[0, seen, c]
    nominal = cam.project(gt.dots_m[0, seen])
    assert np.median(np.linalg.norm(at_offset - nominal, axis=1)) > 1.0
    found = hole_centroids(image[..., 2], at_offset, hole_ellipses(cam, gt.dots_m[0, seen], gt.normals[0, seen],
                                                                   radius))
    assert np.nanmedian(np.linalg.norm(found - at_offset, axis=1)) < 0.3
    assert np.nanmedian(np.linalg.norm(found - nominal, axis=1)) > 0.8


@render
def test_tape_colours_are_the_stated_albedos(tmp_path: Path) -> None:
    images = {}
    for colour in ("white", "green", "red"):
        info = make_capture(tmp_path / colour, n_frames=1, seed=2, noise=False, tape_colour=colour,
                            skin_tone="fitzpatrick-6")
        gt = load_ground_truth(info.session_dir)
        mask = cv2.erode(gt.tape_mask(2, 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        image = cv2.imread(str(info.session_dir / "images" / gt.camera_names[2] / "000000.png"))[..., ::-1]
        images[colour] = (image[mask].astype(float), np.array(TAPE_COLOURS[colour]))
    # the same pixels, the same shading: pixel / albedo agrees across colours, channel by channel
    shading = {k: np.median(px / albedo, axis=0) for k, (px, albedo) in images.items()}
    for k in ("green", "red"):
        np.testing.assert_allclose(shading[k][1 if k == "green" else 0], shading["white"][1 if k == "green" else 0],
                                   rtol=0.06)


@render
def test_cluttered_background_and_patterned_tape_render(tmp_path: Path) -> None:
    info = make_capture(tmp_path / "c", n_frames=1, seed=1, background="cluttered", tape_pattern="stripes",
                        tape_finish_name="glossy", lighting="many", n_cams=3)
    gt = load_ground_truth(info.session_dir)
    assert len(gt.camera_names) == 3 and gt.meta.capture["background"] == "cluttered"
    image = cv2.imread(str(info.session_dir / "images" / gt.camera_names[1] / "000000.png"))
    background = ~cv2.dilate(gt.tape_mask(1, 0).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    saturated = (image.max(axis=-1).astype(int) - image.min(axis=-1)) > 80
    assert (saturated & background).mean() > 0.02  # bright coloured objects behind the subject


@pytest.mark.slow
@render
def test_conditions_benchmark_prints_the_columns(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["benchmark", "conditions", "--work", str(tmp_path / "w"), "--only",
                                      "reference,cameras-3", "--frames", "2", "--docs", str(tmp_path / "b.md")])
    assert result.exit_code == 0, result.output
    for column in ("mean mm", "median", "p95", "max", "complete", "labels", "false/frame", "failed", "4+ cams"):
        assert column in result.output
    text = (tmp_path / "b.md").read_text()
    assert "## Conditions" in text and "| reference |" in text and "| cameras-3 |" in text


def test_every_condition_row_is_documented() -> None:
    from spinemocap.evaluation.conditions import CONDITIONS, describe_conditions

    docs = (Path(__file__).resolve().parents[1] / "docs" / "benchmarks.md").read_text(encoding="utf-8")
    assert describe_conditions() in docs, "regenerate the rows table of docs/benchmarks.md#conditions"
    assert all(c.settings() for c in CONDITIONS)  # every change names a known setting
    names = [c.name for c in CONDITIONS]
    assert len(names) == len(set(names))


@pytest.mark.slow
@render
@pytest.mark.skipif(importlib.util.find_spec("anny") is None, reason="the anny body model is not installed")
def test_conditions_render_anny_after_the_procedural_torso(tmp_path: Path) -> None:
    """anny crashes a process whose Mesa LLVM was loaded first; the benchmark imports it before
    any render (in a child process, so a crash fails this test instead of ending the run)."""
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "ANNY_CACHE_DIR": os.environ.get("ANNY_CACHE_DIR", str(root / ".cache" / "anny")),
           "WARP_CACHE_PATH": os.environ.get("WARP_CACHE_PATH", str(root / ".cache" / "warp"))}
    done = subprocess.run([sys.executable, "-m", "spinemocap.cli.main", "benchmark", "conditions", "--work",
                           str(tmp_path / "w"), "--only", "reference,body-anny", "--frames", "1"],
                          capture_output=True, text=True, env=env, timeout=900, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "| body-anny" not in done.stdout and "body-anny " in done.stdout
    assert "unavailable" not in done.stdout, done.stdout
