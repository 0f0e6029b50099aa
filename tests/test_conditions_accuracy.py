"""Conditions that used to fail (issue 15): a two-camera rig whose epipolar lines run along the
tape's rows, and striped tape. Rendered captures, tracked or detected as a user would."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from spinemocap_detectors.dots import CentroidDotDetector

from spinemocap.api import evaluate, track
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.stages.candidates import dominated
from spinemocap.synth import make_capture

pytestmark = pytest.mark.render


def test_two_view_points_are_not_ranked_by_their_residual_when_asked() -> None:
    # points 0 and 1 share blob 0 of camera 0; point 1 fits 0.1 px better
    blob_ids = np.array([[0, 0], [0, 1], [1, 2]])
    error = np.array([0.2, 0.1, 0.3])
    assert dominated(blob_ids, error).tolist() == [False, False, False]  # blob (1, 0) is point 0's alone
    shared = np.array([[0, 0], [0, 1], [1, 0]])  # point 0's blobs are both used by better points
    assert dominated(shared, np.array([0.2, 0.1, 0.05])).tolist() == [True, False, False]
    assert not dominated(shared, np.array([0.2, 0.1, 0.05]), by_error=False).any()
    three = np.array([[0, 0, 0], [0, 0, -1]])  # more views always wins
    assert dominated(three, np.array([0.5, 0.0]), by_error=False).tolist() == [False, True]


def test_two_side_by_side_cameras_track_every_dot_with_its_label(tmp_path: Path) -> None:
    from spinemocap.evaluation.conditions import _capture_kwargs, select_conditions

    session = tmp_path / "two"
    (condition,) = select_conditions(quick=False, only=("cameras-2",))  # the benchmark's row
    make_capture(session, n_frames=5, seed=0, **_capture_kwargs(condition.settings()))
    result = track(session, tmp_path / "two.npz")
    report = evaluate(result, session)
    # before issue 15's fix: 5.9 mm, labels 0.92 (row-shifted ghosts kept for real dots)
    assert len(result.failed_frames) == 0
    assert report.completeness == 1.0 and report.label_accuracy == 1.0
    assert report.overall.mean_mm < 1.0  # measured 0.69 mm on 5 frames of the conditions benchmark


def test_striped_tape_holes_are_found_and_the_stripes_are_not(tmp_path: Path) -> None:
    session = tmp_path / "stripes"
    # white stripes on blue tape, on Fitzpatrick III skin (as the conditions benchmark's row; white
    # stripes on the lightest skins are nearly the skin's colour, and still fail)
    make_capture(session, n_frames=1, seed=0, tape_pattern="stripes", skin_tone="fitzpatrick-3",
                 image_format="jpg")
    gt = load_ground_truth(session)
    with open_session(session) as s:
        images = s.read_frame(0)
    detector = CentroidDotDetector()
    found = spurious = seen = 0
    for c, image in enumerate(images):
        visible = gt.visible[0, :, c]
        if visible.sum() < 10:
            continue
        dots = detector.detect(image, gt.tape_mask(c, 0))
        truth = gt.projected_px[0, visible, c]
        dist = np.linalg.norm(dots.centres_px[:, None] - truth[None], axis=2)
        seen += len(truth)
        found += int((dist.min(axis=0) < 1.0).sum()) if len(dots) else 0
        spurious += int((dist.min(axis=1) >= 3.0).sum()) if len(dots) else 0
    # before: the white stripes were taken for holes (0–1 of 22 found per camera, ~20 spurious)
    assert seen >= 60
    assert found >= 0.8 * seen, (found, seen)
    assert spurious == 0


def test_noise_level_is_measured_and_only_noisy_images_are_smoothed() -> None:
    from spinemocap_detectors._noise import blur_for, noise_sigma

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:400, 0:600]
    scene = np.stack([80 + 0.2 * xx, 120 + 0.1 * yy, 60 + 0.05 * (xx + yy)], axis=-1)  # smooth shading
    scene[100:200, 200:300] += 60.0  # an edge: a minority of pixels
    for sigma in (2.0, 8.0, 16.0):
        noisy = np.clip(scene + rng.normal(0.0, sigma, scene.shape), 0, 255).astype(np.uint8)
        assert noise_sigma(noisy) == pytest.approx(sigma, rel=0.15)
    assert blur_for(1.7) == 0.0  # the renders' own noise: untouched
    assert blur_for(8.65) == pytest.approx(0.98, abs=0.02)  # noise × 4: σ 1 px


def test_four_times_the_sensor_noise_still_tracks(tmp_path: Path) -> None:
    from spinemocap.evaluation.conditions import _capture_kwargs, select_conditions

    session = tmp_path / "noisy"
    (condition,) = select_conditions(quick=False, only=("noise-x4",))
    make_capture(session, n_frames=3, seed=0, **_capture_kwargs(condition.settings()))
    result = track(session, tmp_path / "noisy.npz")
    report = evaluate(result, session)
    # before the noise-adaptive smoothing: every frame failed (the learned colour took in the
    # noisy skin; ~160 spurious holes per camera)
    assert len(result.failed_frames) == 0
    assert report.completeness >= 0.99 and report.label_accuracy == 1.0
    assert report.overall.mean_mm < 0.5  # measured 0.24 mm on 20 frames of the benchmark


def test_a_cold_started_first_frame_is_refitted_from_the_next(tmp_path: Path) -> None:
    from spinemocap.evaluation.conditions import _capture_kwargs, select_conditions

    session = tmp_path / "relief"
    (condition,) = select_conditions(quick=False, only=("reference-relief",))  # furrow 9 mm
    make_capture(session, n_frames=3, seed=0, **_capture_kwargs(condition.settings()))
    gt = load_ground_truth(session)

    def worst_mm(result: object) -> float:
        error = np.linalg.norm(result.positions_m - gt.dots_m[result.frames], axis=-1)  # type: ignore[attr-defined]
        return float(np.nanmax(error)) * 1000.0

    # the dot detector's size test by area alone drops the furrow's obliquely seen holes; with
    # them missing, frame 0's template search puts the relief's tape a row off (14.4 mm); frame 1,
    # warm-started, is right, and frame 0 refitted from it has a lower MRF2 energy (with every
    # hole found the cold start is right by itself: 1.4 mm worst)
    area_only = {"dot_detector_options": {"foreshortened": False}}
    once = track(session, tmp_path / "once.npz", backward_refit=False, **area_only)
    again = track(session, tmp_path / "again.npz", **area_only)
    assert worst_mm(once) > 5.0
    assert worst_mm(again) < 3.0
    assert evaluate(again, session).label_accuracy == 1.0
    assert worst_mm(track(session, tmp_path / "default.npz", backward_refit=False)) < 3.0


def test_dots_seen_by_four_cameras_sit_on_a_relieved_back(tmp_path: Path) -> None:
    from spinemocap.evaluation.conditions import _capture_kwargs, select_conditions

    session = tmp_path / "furrow"
    (condition,) = select_conditions(quick=False, only=("reference-relief",))
    make_capture(session, n_frames=3, seed=0, **_capture_kwargs({**condition.settings(), "furrow_mm": 6.0}))
    gt = load_ground_truth(session)
    result = track(session, tmp_path / "furrow.npz")
    error_mm = (result.positions_m - gt.dots_m[result.frames]) * 1000.0
    along = np.sum(error_mm * gt.normals[result.frames], axis=-1)  # signed, along the true normal
    four = (result.n_cams >= 4) & np.isfinite(along)
    assert four.sum() >= 30
    # the bound; measured +0.00 mm on 4 frames (+0.17 mm inward with a 9 mm furrow; dots
    # seen by 2–3 cameras, mostly on the furrow's far wall in oblique views, sit 0.4–0.8 mm inside)
    assert abs(float(np.mean(along[four]))) <= 0.1


def test_a_refused_warm_start_is_tried_again_from_the_previous_fit(tmp_path: Path) -> None:
    from spinemocap.evaluation.conditions import _capture_kwargs, select_conditions
    from spinemocap.io.track import read_track

    session = tmp_path / "budget"
    (condition,) = select_conditions(quick=False, only=("budget-lab",))  # 3 cameras, 1.5 Mbit/s, desync
    make_capture(session, n_frames=20, seed=0, **_capture_kwargs(condition.settings()))
    gt = load_ground_truth(session)
    frames = {"start": 13, "stop": 20}

    def worst_mm(result: object) -> list[float]:
        error = np.linalg.norm(result.positions_m - gt.dots_m[result.frames], axis=-1)  # type: ignore[attr-defined]
        return (np.nanmax(error, axis=1) * 1000.0).tolist()

    once = worst_mm(track(session, tmp_path / "once.npz", backward_refit=False, frames=frames))
    again_track = track(session, tmp_path / "again.npz", frames=frames)
    again = worst_mm(again_track)
    # frames 15 and 19 refuse the warm start (the previous fit explains < 70 % of their points) and
    # their template search lands rows off: 22.0 and 8.8 mm; forced from the previous fit: < 0.5 mm
    assert max(once) > 5.0
    assert max(again) < 1.0, again
    records = read_track(tmp_path / "again.npz").meta.frames
    assert any(r.diagnostics.get("refit_from_previous") for r in records), [r.diagnostics for r in records]


def test_noise_level_is_immerkaer_over_the_bands() -> None:
    """The vectorised estimate equals its definition: band by band, the 3×3 kernel by filter2D."""
    import cv2
    from spinemocap_detectors._noise import KERNEL, noise_sigma

    def by_band(array: np.ndarray, bands: int = 32) -> float:
        h = array.shape[0]
        square = np.ones((3, 3), np.uint8)
        responses = []
        for top in np.unique(np.linspace(0, h - 3, min(bands, h - 2)).round().astype(int)).tolist():
            band = array[top:top + 3]
            response = cv2.filter2D(band.astype(np.float32), -1, KERNEL)[1, 1:-1]
            low = cv2.erode(band, square)[1, 1:-1]
            high = cv2.dilate(band, square)[1, 1:-1]
            responses.append(np.abs(response[(low >= 3) & (high <= 252)]))
        values = np.concatenate(responses)
        return float(1.4826 * np.median(values) / 6.0) if len(values) else 0.0

    rng = np.random.default_rng(3)
    for shape in ((400, 612, 3), (37, 53, 3), (3, 3, 3), (120, 90), (5, 200)):
        base = rng.normal(128.0, 90.0, shape)  # clipped pixels at both ends are left out
        for sigma in (0.0, 1.5, 9.0):
            image = np.clip(base + rng.normal(0.0, sigma, shape), 0, 255).astype(np.uint8)
            assert noise_sigma(image) == by_band(image), (shape, sigma)


def test_beige_tape_on_skin_is_found_and_tracked(tmp_path: Path) -> None:
    """Beige tape on Fitzpatrick III skin (ΔE ≈ 5): the tape is found with its contrast raised,
    its holes by the faint-hole path, and the capture tracks with every label right."""
    from spinemocap_detectors.classical import ClassicalTapeDetector, local_contrast

    from spinemocap.evaluation.conditions import _capture_kwargs, select_conditions

    session = tmp_path / "beige"
    (condition,) = select_conditions(quick=False, only=("tape-beige",))  # the benchmark's row
    make_capture(session, n_frames=3, seed=0, **_capture_kwargs(condition.settings()))
    gt = load_ground_truth(session)
    with open_session(session) as s:
        frames = [s.read_frame(f) for f in range(3)]
    auto = ClassicalTapeDetector().with_colour(None)
    images = [image for images in frames for image in images]
    assert not any(auto.detect_with_evidence(image)[1] for image in images)  # the colours alone: nothing
    assert any(auto.detect_with_evidence(local_contrast(image))[1] for image in images)
    tape = ClassicalTapeDetector().learn(images)
    assert tape.colour is not None and tape.colour.bits == 7
    dots = CentroidDotDetector()
    for c in (2, 3):  # the cameras behind the back
        mask = tape.detect(frames[1][c])
        truth = gt.tape_mask(c, 1)
        assert (mask & truth).sum() / (mask | truth).sum() >= 0.85  # measured 0.93-0.97
        found = dots.detect(frames[1][c], mask)
        dist = np.linalg.norm(found.centres_px[:, None] - gt.projected_px[1, :, c][None], axis=2)
        assert int((dist.min(axis=0) < 1.0).sum()) >= 12  # of 22; measured 15-20
        assert int((dist.min(axis=1) >= 2.0).sum()) == 0  # nothing that is not a hole
    # the same capture as PNG (no JPEG noise): the raised contrast's noise patches once made the
    # skin's component pass for tape (a 61 000 px mask won the learning; 'covers 32 %' refused it)
    png = tmp_path / "beige-png"
    make_capture(png, n_frames=2, seed=0, **_capture_kwargs({**condition.settings(), "image_format": "png"}))
    with open_session(png) as s:
        png_frames = [s.read_frame(f) for f in range(2)]
    png_tape = ClassicalTapeDetector().learn([image for images in png_frames for image in images])
    png_truth = load_ground_truth(png)
    for c in (2, 3):
        mask, truth = png_tape.detect(png_frames[1][c]), png_truth.tape_mask(c, 1)
        assert (mask & truth).sum() / (mask | truth).sum() >= 0.85  # measured 0.94-0.95
    result = track(session, tmp_path / "beige.npz")
    report = evaluate(result, session)
    # before: every frame failed ("the tape was found in none of the images")
    assert len(result.failed_frames) == 0
    assert report.completeness == 1.0 and report.label_accuracy == 1.0
    assert report.overall.mean_mm < 1.2  # measured 0.74 mm on 6 frames (JPEG chroma: ~0.4 px centroids)
