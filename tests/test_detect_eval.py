"""2D evaluation metrics, the detections file, the detection stage contract and the plugin records."""

from __future__ import annotations

import numpy as np
import pytest

from spinemocap.errors import InputError, PluginError
from spinemocap.evaluation.detections import evaluate_frames, mask_iou, match_dots
from spinemocap.io.detections import (
    DetectionsMeta,
    build_detections,
    read_detections,
    write_detections,
)
from spinemocap.plugin.registry import Registry
from spinemocap.stages.detect import detect_frame
from spinemocap.types import Dots2D, FrameDetections


def test_mask_iou_known_values() -> None:
    a = np.zeros((10, 10), bool)
    b = np.zeros((10, 10), bool)
    a[:, :6] = True
    b[:, 4:] = True
    assert mask_iou(a, b) == pytest.approx(20 / 100)
    assert mask_iou(a, a) == 1.0
    assert mask_iou(np.zeros((3, 3), bool), np.zeros((3, 3), bool)) == 1.0
    with pytest.raises(ValueError, match="shapes differ"):
        mask_iou(a, b[:5])


def test_match_dots_is_one_to_one_within_radius() -> None:
    truth = np.array([[10.0, 10.0], [20.0, 10.0], [np.nan, np.nan]])
    found = np.array([[10.5, 10.0], [10.2, 10.0], [26.0, 10.0]])
    rows, cols, dist = match_dots(found, truth, radius_px=2.0)
    assert sorted(zip(rows.tolist(), cols.tolist(), strict=True)) == [(1, 0)]  # the closer of the two
    assert dist == pytest.approx([0.2])
    assert len(match_dots(np.zeros((0, 2)), truth, radius_px=2)[0]) == 0


def _frame(*dots: np.ndarray) -> FrameDetections:
    return FrameDetections(tuple(Dots2D(d, np.full(len(d), 10.0), np.ones(len(d))) for d in dots),
                           (None,) * len(dots))


def test_precision_recall_and_ignored_detections() -> None:
    # 1 frame, 3 holes, 2 cameras
    projected = np.array([[[[10, 10], [50, 50]], [[30, 10], [70, 50]], [[10, 90], [90, 90]]]], float)
    visible = np.array([[[True, True], [True, False], [False, False]]])
    oblique = np.array([[[False, False], [False, False], [True, False]]])  # hole 2 in camera 0: ignorable
    cam0 = np.array([[10.1, 10.0], [30.0, 10.3], [10.0, 90.2], [200.0, 200.0]])  # 2 TP, 1 ignored, 1 FP
    cam1 = np.array([[50.0, 49.0], [70.0, 50.0]])  # 1 TP (1 px off), 1 on a hidden hole: FP
    report = evaluate_frames([_frame(cam0, cam1)], projected, visible, candidates=oblique, radius_px=2.0)
    assert (report.n_visible, report.n_true_positive, report.n_false_positive, report.n_ignored) == (3, 3, 2, 1)
    assert report.recall == 1.0
    assert report.precision == pytest.approx(3 / 5)
    assert report.median_error_px == pytest.approx(0.3)
    assert report.errors_px.max() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="frames"):
        evaluate_frames([], projected, visible)


def test_detections_file_round_trip(tmp_path) -> None:
    meta = DetectionsMeta(spinemocap_version="test", session="s", camera_names=["a", "b"],
                          image_sizes_px=[(40, 30), (40, 30)], tape_detector="classical", dot_detector="centroid")
    mask = np.zeros((30, 40), bool)
    mask[5:20, 10:30] = True
    frames = [
        FrameDetections((Dots2D(np.array([[1.5, 2.5]]), np.array([9.0]), np.array([0.9])), Dots2D.empty()),
                        (mask, None)),
        FrameDetections((Dots2D.empty(), Dots2D(np.array([[3.0, 4.0], [5.0, 6.0]]), np.ones(2), np.ones(2))),
                        (None, mask)),
    ]
    path = write_detections(tmp_path / "d.npz", build_detections(meta, [7, 9], frames))
    back = read_detections(path)
    assert back.meta.has_masks and back.frames.tolist() == [7, 9] and back.counts.tolist() == [[1, 0], [0, 2]]
    row = back.frame(back.row(9))
    assert np.array_equal(row.dots[1].centres_px, [[3.0, 4.0], [5.0, 6.0]])
    assert np.array_equal(row.masks[1], mask) and not row.masks[0].any()  # type: ignore[union-attr]
    assert np.array_equal(back.frame(0).dots[0].centres_px, [[1.5, 2.5]])
    with pytest.raises(InputError, match="frame 8"):
        back.row(8)


def test_detections_file_errors(tmp_path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK not really")
    with pytest.raises(InputError, match="not a spinemocap detections file"):
        read_detections(bad)
    np.savez(tmp_path / "nometa.npz", frames=np.zeros(1))
    with pytest.raises(InputError, match="no 'meta'"):
        read_detections(tmp_path / "nometa.npz")


class _Full:
    def detect(self, image: np.ndarray) -> np.ndarray:
        return np.ones(image.shape[:2], bool)


class _Wrong:
    def detect(self, image: np.ndarray) -> np.ndarray:
        return np.ones((3, 3), bool)


class _OneDot:
    def detect(self, image: np.ndarray, mask: np.ndarray) -> Dots2D:
        return Dots2D(np.array([[1.0, 2.0]]), np.array([3.0]), np.array([1.0]))


def test_detect_frame_contract() -> None:
    images = [np.zeros((8, 9, 3), np.uint8)] * 3
    frame = detect_frame(images, _Full(), _OneDot())
    assert [len(d) for d in frame.dots] == [1, 1, 1] and frame.masks == (None, None, None)
    kept = detect_frame(images, _Full(), _OneDot(), keep_masks=True)
    assert kept.masks[0] is not None and kept.masks[0].shape == (8, 9)
    with pytest.raises(ValueError, match="mask for a"):
        detect_frame(images, _Wrong(), _OneDot())
    with pytest.raises(ValueError, match="uint8"):
        detect_frame([np.zeros((8, 9), np.uint8)], _Full(), _OneDot())


def test_plugins_are_registered() -> None:
    registry = Registry.load(load_entry_points=False)
    assert {"classical", "maskrcnn"} <= set(registry.tape_detectors.names())
    assert "centroid" in registry.dot_detectors.names()
    assert registry.tape_detectors.get("maskrcnn").requires == ("torch", "torchvision")
    classical = registry.tape_detectors.get("classical").factory(scale=2)
    assert classical.detect(np.zeros((40, 60, 3), np.uint8)).shape == (40, 60)
    dots = registry.dot_detectors.get("centroid").factory(min_score=0.3)
    assert len(dots.detect(np.zeros((40, 60, 3), np.uint8), np.zeros((40, 60), bool))) == 0
    untrained = registry.tape_detectors.get("maskrcnn").factory(weights=None)
    with pytest.raises(PluginError, match="weights"):
        untrained.detect(np.zeros((40, 60, 3), np.uint8))
