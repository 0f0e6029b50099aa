"""Detection on rendered synthetic captures, scored against their ground truth; the detect CLI."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from spinemocap_detectors.classical import ClassicalTapeDetector
from spinemocap_detectors.dots import CentroidDotDetector
from typer.testing import CliRunner

from spinemocap.cli.main import app
from spinemocap.evaluation.detections import evaluate_frames
from spinemocap.io.detections import read_detections
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.stages.detect import detect_frame
from spinemocap.synth import CaptureInfo, make_capture

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def capture(render_capture: Callable[..., CaptureInfo]) -> Path:
    return render_capture(preset="small", n_frames=2, seed=21, tape_colour="black", skin_tone="medium").session_dir


def _evaluate(session: Path, tape: ClassicalTapeDetector):
    truth = load_ground_truth(session)
    frames, masks = [], []
    with open_session(session) as sess:
        for f in range(sess.n_frames):
            frames.append(detect_frame(sess.read_frame(f), tape, CentroidDotDetector(), keep_masks=True))
            masks.append([truth.tape_mask(c, f) for c in range(len(sess.camera_names))])
    candidates = truth.in_image & truth.unoccluded & ~truth.facing
    return evaluate_frames(frames, truth.projected_px, truth.visible, candidates=candidates, truth_masks=masks)


@pytest.mark.slow
def test_rendered_holes_found_at_their_projected_centres(capture: Path) -> None:
    report = _evaluate(capture, ClassicalTapeDetector())
    assert report.n_visible > 100
    assert report.recall >= 0.99 and report.precision == 1.0
    # 612×400 images with ~7 px holes: a median of 0.03 px was measured; centre errors against the
    # projection of the hole's 3D centre (not the centroid of its image)
    assert report.median_error_px < 0.1 and report.p95_error_px < 0.3
    assert report.mean_iou > 0.97


def test_detect_command_writes_dots_masks_and_overlays(capture: Path, tmp_path: Path) -> None:
    out = tmp_path / "det.npz"
    result = CliRunner().invoke(app, ["detect", str(capture), "--out", str(out), "--masks", "--overlay",
                                      str(tmp_path / "overlay"), "--cameras", "cam2,cam3,cam4", "--frames", "1:2",
                                      "-q"])
    assert result.exit_code == 0, result.output
    assert "tape colour learned" not in result.output  # notes go to the file, the summary to stdout
    det = read_detections(out)
    assert det.meta.camera_names == ["cam2", "cam3", "cam4"] and det.frames.tolist() == [1]
    assert det.meta.notes and "learned" in det.meta.notes[0]
    truth = load_ground_truth(capture)
    visible = truth.visible[1][:, [1, 2, 3]].sum(axis=0)
    assert np.all(det.counts[0] == visible)
    frame = det.frame(0)
    assert frame.masks[0] is not None and frame.masks[0].shape == (400, 612)
    assert (tmp_path / "overlay" / "cam3" / "000001.jpg").is_file()


@pytest.mark.parametrize(("extra", "code", "message"), [
    (["--detector", "nope"], 8, "choose one of: classical, maskrcnn"),
    (["--option", "zz=1"], 2, "bad options ['zz']"),
    (["--option", "novalue"], 2, "expected KEY=VALUE"),
    (["--frames", "5:9"], 7, "no frames selected"),
    (["--cameras", "camX"], 7, "not in the calibration"),
])
def test_detect_command_errors(capture: Path, tmp_path: Path, extra: list[str], code: int, message: str,
                               capsys: pytest.CaptureFixture[str]) -> None:
    from spinemocap.cli.main import run

    assert run(["detect", str(capture), "--out", str(tmp_path / "x.npz"), "-q", *extra]) == code
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_classical_colour_model_trained_on_one_capture_detects_another(capture: Path, tmp_path: Path) -> None:
    weights = tmp_path / "black.npz"
    result = CliRunner().invoke(app, ["detector", "train", str(capture), "--detector", "classical", "--out",
                                      str(weights), "-q"])
    assert result.exit_code == 0, result.output
    other = tmp_path / "other"
    make_capture(other, preset="small", n_frames=1, seed=22, tape_colour="black", skin_tone="medium")
    report = _evaluate(other, ClassicalTapeDetector(weights=weights))
    assert report.recall >= 0.99 and report.precision == 1.0
