"""The speed shortcuts (docs/tracking.md#speed): each gives the result of the path it replaces.

* the reader thread yields the frames in order, raises the reader's errors and stops on ``break``;
* grey on demand equals the whole-image conversion, crop by crop;
* the classical detector's ``detect_region`` gives the whole image's mask inside the box;
* detection in predicted regions gives the whole image's dots and falls back when the box cuts the tape;
* the LP shortcut selects the edges of a clean frame like the LP, and declines when the prediction is off;
* tracking with every shortcut equals tracking without them within 0.05 mm, and the ``paper`` method
  turns the temporal shortcuts off.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from spinemocap.config import resolve_config
from spinemocap.io.prefetch import prefetch
from spinemocap.io.session import open_session
from spinemocap.stages.grey import GreyOnDemand, grey_image
from spinemocap.stages.roi import RegionParams, RegionPredictor, detect_frame_in_regions, mask_box

OFF = {"roi": False, "skip_lp": False, "grey_on_demand": False, "reader_thread": False}


@pytest.fixture(scope="module")
def capture(render_capture) -> Path:
    return render_capture(preset="small", n_frames=6, seed=3).session_dir


def test_prefetch_keeps_order_raises_and_stops() -> None:
    assert list(prefetch(iter(range(50)), depth=3)) == list(range(50))

    def failing():
        yield 1
        raise RuntimeError("bad frame")

    got = []
    with pytest.raises(RuntimeError, match="bad frame"):
        for item in prefetch(failing()):
            got.append(item)
    assert got == [1]
    before = threading.active_count()
    for item in prefetch(iter(range(1000)), depth=2):
        if item == 3:
            break
    assert threading.active_count() == before  # the reader thread has ended
    with pytest.raises(ValueError):
        list(prefetch(iter([]), depth=0))


def test_grey_on_demand_equals_the_whole_conversion() -> None:
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    whole = grey_image(image)
    lazy = GreyOnDemand(image)
    assert lazy.shape == whole.shape and np.shape(lazy) == whole.shape
    np.testing.assert_array_equal(lazy[5:20, 7:41], whole[5:20, 7:41])
    np.testing.assert_array_equal(lazy[30:80, -5:], whole[30:80, -5:])
    np.testing.assert_array_equal(np.asarray(lazy), whole)
    np.testing.assert_array_equal(lazy[::2, 3], whole[::2, 3])
    assert lazy[10:10, 0:5].shape == (0, 5)


def _detectors(session: Path):
    from spinemocap_detectors.classical import ClassicalTapeDetector
    from spinemocap_detectors.dots import CentroidDotDetector

    with open_session(session) as s:
        images = [s.read_frame(i) for i in range(3)]
    tape = ClassicalTapeDetector().learn([im for frame in images for im in frame])
    return images, tape, CentroidDotDetector()


def test_detect_region_gives_the_whole_image_mask(capture: Path) -> None:
    images, tape, _ = _detectors(capture)
    masks = [tape.detect(image) for image in images[1]]
    best = int(np.argmax([m.sum() for m in masks]))
    image, full = images[1][best], masks[best]
    box = mask_box(full)
    assert box is not None
    x0, y0, x1, y1 = box
    crop_mask, (cx0, cy0, cx1, cy1) = tape.detect_region(image, (x0 - 40, y0 - 40, x1 + 40, y1 + 40))
    assert cx0 <= x0 and cy0 <= y0 and cx1 >= x1 and cy1 >= y1
    np.testing.assert_array_equal(crop_mask, full[cy0:cy1, cx0:cx1])
    assert not full[:cy0].any() and not full[cy1:].any()
    assert tape.with_colour(None).detect_region(image, box) is None  # no colour model: whole image only


def test_regions_give_the_whole_image_dots_and_fall_back(capture: Path) -> None:
    from spinemocap.stages.detect import detect_frame

    images, tape, dots = _detectors(capture)
    predictor = RegionPredictor(len(images[0]), RegionParams(refresh_frames=100))
    first, used = detect_frame_in_regions(images[0], tape, dots, predictor)
    assert not any(used)  # no prediction yet: whole images
    seen = [len(d) > 0 for d in first.dots]
    assert sum(seen) >= 3
    for frame in images[1:]:
        found, used = detect_frame_in_regions(frame, tape, dots, predictor)
        whole = detect_frame(frame, tape, dots, keep_masks=True)
        assert all(used)  # tape cameras in their boxes; the others not searched (absent_frames)
        for a, b in zip(found.dots, whole.dots, strict=True):
            np.testing.assert_allclose(a.centres_px, b.centres_px, atol=1e-9)
        for a, b in zip(found.masks, whole.masks, strict=True):
            np.testing.assert_array_equal(a, b)
    # a predicted box that cuts the tape: the camera falls back to its whole image
    tight = RegionPredictor(len(images[0]), RegionParams(margin=0.0, margin_px=0, refresh_frames=100))
    detect_frame_in_regions(images[0], tape, dots, tight)
    for state in tight._cams:
        if state.box is not None:
            x0, y0, x1, y1 = state.box
            state.box = (x0 + (x1 - x0) // 3, y0, x1, y1)
    found, used = detect_frame_in_regions(images[1], tape, dots, tight)
    assert not any(u for u, s in zip(used, seen, strict=True) if s)
    whole = detect_frame(images[1], tape, dots)
    assert [len(d) for d in found.dots] == [len(d) for d in whole.dots]
    # absent_frames = 1: a camera that saw no tape searches its whole image every frame
    always = RegionPredictor(len(images[0]), RegionParams(absent_frames=1, refresh_frames=100))
    detect_frame_in_regions(images[0], tape, dots, always)
    assert detect_frame_in_regions(images[1], tape, dots, always)[1] == seen
    # every refresh_frames the whole images are searched
    every = RegionPredictor(len(images[0]), RegionParams(refresh_frames=1))
    detect_frame_in_regions(images[0], tape, dots, every)
    detect_frame_in_regions(images[1], tape, dots, every)
    assert not any(detect_frame_in_regions(images[2], tape, dots, every)[1])


def test_lp_shortcut_selects_like_the_lp_and_declines_a_bad_prediction(capture: Path) -> None:
    from spinemocap.io.ground_truth import load_ground_truth
    from spinemocap.io.layout_file import resolve_layout
    from spinemocap.stages.candidates import CandidateParams, triangulate_candidates
    from spinemocap.stages.detect import detect_frame
    from spinemocap.stages.edges import EdgeParams
    from spinemocap.stages.skip_lp import select_from_previous

    images, tape, dots = _detectors(capture)
    with open_session(capture) as s:
        rig = s.rig
    truth = load_ground_truth(capture)
    layout = resolve_layout(str(truth.directory / truth.meta.layout_file))
    points = triangulate_candidates(rig, detect_frame(images[2], tape, dots), CandidateParams())
    params = EdgeParams()
    true_m = truth.dots_m[2]
    selection = select_from_previous(points, layout, true_m + 0.0005, params)  # the dots, 0.9 mm off
    assert selection is not None and selection.diagnostics["lp_status"] == "skipped"
    chosen = points.positions_m[selection.selected_points]
    nearest = np.min(np.linalg.norm(chosen[:, None] - true_m[None], axis=-1), axis=1)
    assert np.all(nearest < 0.002)  # only points at true dots
    assert len(chosen) >= 0.9 * layout.n_dots
    spacing = layout.edge_lengths_mm.min() / 1000.0
    shifted = true_m + np.array([0.4 * spacing, 0.0, 0.0])  # the prediction is off by 0.4 spacings
    assert select_from_previous(points, layout, shifted, params) is None


@pytest.mark.slow
def test_tracking_with_the_shortcuts_equals_tracking_without(capture: Path, tmp_path: Path) -> None:
    from spinemocap.tracking import run_track

    fast = run_track(capture, tmp_path / "fast.npz", resolve_config({"chunk_frames": 6}))
    plain = run_track(capture, tmp_path / "plain.npz", resolve_config({"chunk_frames": 6, "speed": OFF}))
    assert fast.positions_m.shape == plain.positions_m.shape
    np.testing.assert_array_equal(np.isnan(fast.positions_m), np.isnan(plain.positions_m))
    diff = np.linalg.norm(fast.positions_m - plain.positions_m, axis=-1)
    assert np.nanmax(diff) < 5e-5
    records = fast.meta.frames
    assert any(r.diagnostics.get("lp_status") == "skipped" for r in records)
    assert all(r.diagnostics.get("roi_cameras", 0) >= 3 for r in records[1:])


def test_paper_method_turns_the_temporal_shortcuts_off() -> None:
    paper = resolve_config({}, {"method": "paper"})
    assert not paper.speed.roi and not paper.speed.skip_lp
    default = resolve_config({}, {})
    assert default.speed.roi and default.speed.skip_lp


def test_a_stopped_chunk_stops_its_reader_thread_first(capture: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from spinemocap.errors import PluginError
    from spinemocap.pipeline import track_chunk
    from spinemocap.plugin.registry import Registry
    from spinemocap.tracking import _session_pipeline

    config = resolve_config({})
    pipeline = _session_pipeline(capture, config, Registry.load())
    calls = []

    def run(frame, images, previous=None, memory=None, **_options):
        calls.append(frame)
        raise PluginError("a misconfigured plugin")

    monkeypatch.setattr(pipeline, "run", run)
    before = {t.name for t in threading.enumerate()}
    with pytest.raises(PluginError):
        track_chunk(str(capture), config, [0, 1, 2, 3, 4, 5], pipeline)
    assert calls == [0]
    assert "spinemocap-reader" not in {t.name for t in threading.enumerate()} - before
