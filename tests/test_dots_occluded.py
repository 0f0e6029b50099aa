"""The dot detector on holes that falling balls partly hide (small render, ground-truth tape masks)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from spinemocap_detectors.dots import CentroidDotDetector

from spinemocap.evaluation.detections import match_dots
from spinemocap.geometry import tangent_basis
from spinemocap.io.calibration import read_calibration
from spinemocap.io.ground_truth import GroundTruth, load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.synth import CaptureInfo

pytestmark = pytest.mark.render

HOLE_RADIUS_M = 0.005  # kinesio-5cm: 10 mm holes


@pytest.fixture(scope="module")
def occluded(render_capture: Callable[..., CaptureInfo]) -> Path:
    return render_capture(preset="small", n_frames=2, occluders="heavy", motion_blur=True, seed=21).session_dir


def _partly_hidden(truth: GroundTruth, rig, frame: int, camera: int) -> np.ndarray:
    """(D,) holes whose rim (24 points at 0.9 of the radius) is not all inside the true tape mask."""
    mask = truth.tape_mask(camera, frame)
    e1, e2 = tangent_basis(truth.normals[frame])
    phi = 2 * np.pi * np.arange(24) / 24
    rim = 0.9 * HOLE_RADIUS_M * (np.cos(phi)[None, :, None] * e1[:, None] + np.sin(phi)[None, :, None] * e2[:, None])
    px = np.rint(rig[camera].project(truth.dots_m[frame][:, None] + rim))
    h, w = mask.shape
    ok = np.all(np.isfinite(px), axis=2)
    x = np.clip(np.nan_to_num(px[..., 0]), 0, w - 1).astype(int)
    y = np.clip(np.nan_to_num(px[..., 1]), 0, h - 1).astype(int)
    return ~np.all(ok & mask[y, x], axis=1)


def _score(session: Path, detector: CentroidDotDetector) -> dict[str, float]:
    truth = load_ground_truth(session)
    rig = read_calibration(session / "calibration.toml")
    hidden_centre = truth.in_image & truth.facing & ~truth.unoccluded
    tp = fp = visible = partial = partial_found = 0
    partial_errors: list[np.ndarray] = []
    with open_session(session) as sess:
        for f in range(sess.n_frames):
            for c, image in enumerate(sess.read_frame(f)):
                vis = np.flatnonzero(truth.visible[f, :, c])
                visible += len(vis)
                mask = truth.tape_mask(c, f)
                if not len(vis) or not mask.any():
                    continue
                dots = detector.detect(image, mask)
                rows, cols, dist = match_dots(dots.centres_px, truth.projected_px[f, vis, c], radius_px=2.0)
                tp += len(rows)
                rest = np.setdiff1d(np.arange(len(dots)), rows)
                other = np.flatnonzero(hidden_centre[f, :, c])
                hits, _, _ = match_dots(dots.centres_px[rest], truth.projected_px[f, other, c], radius_px=2.0)
                fp += len(rest) - len(hits)  # hits on holes with a hidden centre are neither
                cut = _partly_hidden(truth, rig, f, c)[vis]
                partial += int(cut.sum())
                found = np.isin(np.arange(len(vis)), cols)
                partial_found += int((found & cut).sum())
                partial_errors.append(dist[cut[cols]])
    errors = np.concatenate(partial_errors)
    return {"recall": tp / visible, "precision": tp / max(tp + fp, 1), "partial": partial,
            "partial_recall": partial_found / max(partial, 1),
            "partial_median_px": float(np.median(errors)) if len(errors) else float("nan")}


def test_partly_hidden_holes_are_found_at_their_centres(occluded: Path) -> None:
    # 612×400, 10000 balls with motion blur: 143 visible holes, 35 of them partly hidden; measured
    # recall 0.95, precision 0.96, partly hidden 28 of 35 with a median error of 0.21 px (the blob
    # detector without arc fits: 14 of 35, recall 0.83)
    s = _score(occluded, CentroidDotDetector())
    assert s["partial"] >= 25
    assert s["partial_recall"] >= 0.65, s
    assert s["partial_median_px"] <= 0.3, s
    assert s["recall"] >= 0.92 and s["precision"] >= 0.9, s


def test_arc_fits_are_what_finds_them(occluded: Path) -> None:
    # measured: partly hidden 26 of 36 with arc fits, 18 of 36 without (14 of 35 before the size
    # test also judged a blob by its long axis, which keeps the free fits of cut holes)
    with_arcs = _score(occluded, CentroidDotDetector())
    without = _score(occluded, CentroidDotDetector(arcs=False))
    assert without["partial_recall"] <= with_arcs["partial_recall"] - 0.15, (with_arcs, without)


def test_group_medians_equal_numpy_median_per_group() -> None:
    """The arc fits' per-candidate median edge slope, vectorised, is np.median of each group, exactly."""
    from spinemocap_detectors._dot_arcs import group_medians

    rng = np.random.default_rng(0)
    for _ in range(100):
        n = int(rng.integers(1, 60))
        keys, values = rng.integers(0, 7, n), rng.normal(size=n)
        groups, medians = group_medians(keys, values)
        np.testing.assert_array_equal(groups, np.unique(keys))
        np.testing.assert_array_equal(medians, [np.median(values[keys == k]) for k in groups])
    empty = group_medians(np.zeros(0, dtype=np.int64), np.zeros(0))
    assert len(empty[0]) == len(empty[1]) == 0
