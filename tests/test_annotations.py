"""Evaluation against manual 2D annotations (real recordings), checked on a rendered capture.

The annotations are made from the synthetic ground truth's hole projections plus 0.5 px of noise,
as a careful annotator clicks; triangulated, they must reproduce the synthetic evaluation within
their own noise.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spinemocap.cli.main import run
from spinemocap.errors import InputError
from spinemocap.evaluation.annotations import (
    evaluate_against_annotations,
    read_annotations,
    triangulate_annotations,
)
from spinemocap.evaluation.tracks import evaluate_track
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.track import Track, read_track
from spinemocap.synth import CaptureInfo

pytestmark = pytest.mark.render
NOISE_PX = 0.5


@pytest.fixture(scope="module")
def tracked(capture_small_seed3: CaptureInfo, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Track]:
    out = tmp_path_factory.mktemp("annotated") / "track.npz"
    assert run(["track", str(capture_small_seed3.session_dir), "-o", str(out), "-q"]) == 0
    return capture_small_seed3.session_dir, read_track(out)


def _write_csv(session: Path, path: Path, every: int, seed: int = 0) -> int:
    gt = load_ground_truth(session)
    rng = np.random.default_rng(seed)
    rows = ["camera,frame,label,u,v"]
    for f in range(0, gt.n_frames, every):
        for d, label in enumerate(gt.labels):
            for c, cam in enumerate(gt.camera_names):
                if gt.visible[f, d, c]:
                    u, v = gt.projected_px[f, d, c] + rng.normal(0.0, NOISE_PX, 2)
                    rows.append(f"{cam},{f},{label},{u:.4f},{v:.4f}")
    path.write_text("\n".join(rows) + "\n")
    return len(rows) - 1


def _to_coco(csv_path: Path, labels: tuple[str, ...], path: Path) -> None:
    ann = read_annotations(csv_path)
    keys = sorted({(c, int(f)) for c, f in zip(ann.cameras, ann.frames, strict=True)})
    images = [{"id": i + 1, "file_name": f"{c}/{f:06d}.png"} for i, (c, f) in enumerate(keys)]
    annotations = []
    for i, (c, f) in enumerate(keys):
        points = [0.0] * (3 * len(labels))
        for k in range(len(ann)):
            if ann.cameras[k] == c and ann.frames[k] == f:
                j = labels.index(ann.labels[k])
                points[3 * j: 3 * j + 3] = [ann.uv_px[k, 0] + 0.5, ann.uv_px[k, 1] + 0.5, 2]  # COCO: corner at 0
        annotations.append({"id": i + 1, "image_id": i + 1, "category_id": 1, "keypoints": points})
    path.write_text(json.dumps({"images": images, "annotations": annotations,
                                "categories": [{"id": 1, "name": "tape", "keypoints": list(labels)}]}))


def test_noisy_annotations_reproduce_the_synthetic_evaluation(tracked: tuple[Path, Track], tmp_path: Path) -> None:
    session, track = tracked
    csv_path = tmp_path / "annotations.csv"
    assert _write_csv(session, csv_path, every=1) > 500
    synthetic = evaluate_track(track, session)
    ev, points = evaluate_against_annotations(track, read_annotations(csv_path))
    ok = points.views >= 2
    # the pixel noise is recovered from the residuals, and the 3D uncertainty follows from it
    assert points.pixel_sigma_px == pytest.approx(NOISE_PX, rel=0.15)
    sigma_mm = float(np.nanmean(points.sigma_mm[ok]))
    assert 0.02 < sigma_mm < 0.5
    # errors against the annotations = the synthetic errors, blurred by the annotations' own noise
    assert ev.completeness == pytest.approx(synthetic.completeness, abs=1e-9)
    assert ev.label_accuracy == 1.0
    # RMS against the annotations² = RMS against the truth² + the annotations' 3D variance (3 axes)
    rms_truth = float(np.sqrt(np.mean(synthetic.errors_mm[synthetic.estimated] ** 2)))
    rms_annotated = float(np.sqrt(np.mean(ev.errors_mm[ev.estimated] ** 2)))
    variance = float(np.mean(points.sigma_mm[ok] ** 2))
    assert rms_annotated == pytest.approx(np.sqrt(rms_truth**2 + 3 * variance), rel=0.2)
    assert rms_annotated > rms_truth


def test_coco_keypoints_read_the_same_as_the_csv(tracked: tuple[Path, Track], tmp_path: Path) -> None:
    session, track = tracked
    csv_path, coco_path = tmp_path / "a.csv", tmp_path / "a.json"
    _write_csv(session, csv_path, every=2)
    _to_coco(csv_path, tuple(track.meta.labels), coco_path)
    a = triangulate_annotations(read_annotations(csv_path), track.rig, tuple(track.meta.labels))
    b = triangulate_annotations(read_annotations(coco_path), track.rig, tuple(track.meta.labels))
    np.testing.assert_allclose(a.positions_m, b.positions_m, atol=1e-9, equal_nan=True)


def test_cli_export_frames_and_evaluate(tracked: tuple[Path, Track], tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    session, track = tracked
    out = tmp_path / "to-label"
    assert run(["annotate", "export", str(session), "-o", str(out), "--every", "3"]) == 0
    assert sorted(p.name for p in (out / "cam1").iterdir()) == ["000000.png", "000003.png"]
    coco = json.loads((out / "coco_keypoints.json").read_text())
    assert len(coco["images"]) == 2 * 6 and coco["categories"][0]["keypoints"] == list(track.meta.labels)
    csv_path = tmp_path / "clicks.csv"
    _write_csv(session, csv_path, every=3)
    track_path = tmp_path / "t.npz"
    assert run(["track", str(session), "-o", str(track_path), "-q"]) == 0
    capsys.readouterr()
    assert run(["evaluate", str(track_path), "--annotations", str(csv_path)]) == 0
    printed = capsys.readouterr().out
    assert "annotations: 2 frames" in printed and "3D error: mean" in printed


@pytest.mark.parametrize(("text", "message"), [
    ("camera,frame\n", "header"),
    ("camera,frame,label,u,v\ncam1,x,R01L,1,2\n", "frame 'x' is not a number"),
    ("camera,frame,label,u,v\ncam1,0,R01L,1,nan\n", "must be finite"),
    ("camera,frame,label,u,v\ncam1,-1,R01L,1,2\n", "whole number"),
])
def test_bad_annotation_files_say_what_is_wrong(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        read_annotations(path)


def test_unknown_cameras_and_labels_are_named(tracked: tuple[Path, Track], tmp_path: Path) -> None:
    _, track = tracked
    path = tmp_path / "a.csv"
    path.write_text("camera,frame,label,u,v\ncamX,0,R01L,1,2\n")
    with pytest.raises(InputError, match="camX"):
        triangulate_annotations(read_annotations(path), track.rig, tuple(track.meta.labels))
    path.write_text("camera,frame,label,u,v\ncam1,0,NOPE,1,2\n")
    with pytest.raises(InputError, match="NOPE"):
        triangulate_annotations(read_annotations(path), track.rig, tuple(track.meta.labels))


def test_synthetic_clicks_are_the_noise_test_s_clicks(tracked: tuple[Path, Track], tmp_path: Path) -> None:
    from spinemocap.evaluation.annotations import annotations_from_ground_truth

    session, _ = tracked
    csv_path = tmp_path / "a.csv"
    _write_csv(session, csv_path, every=3)
    written = read_annotations(csv_path)
    made = annotations_from_ground_truth(session, every=3, noise_px=NOISE_PX, seed=0)
    assert made.cameras == written.cameras and made.labels == written.labels
    np.testing.assert_array_equal(made.frames, written.frames)
    np.testing.assert_allclose(made.uv_px, written.uv_px, atol=1e-4)  # the CSV keeps 4 decimals
    with pytest.raises(ValueError, match="every"):
        annotations_from_ground_truth(session, every=0)
