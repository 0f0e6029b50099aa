"""Synthetic captures: ground truth checked against the rendered images, not against the renderer."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from spinemocap.io.calibration import read_calibration
from spinemocap.io.ground_truth import ground_truth_schema, load_ground_truth
from spinemocap.io.session import open_session
from spinemocap.synth import CaptureInfo, make_capture
from spinemocap.synth.verify import hole_offsets_px

pytestmark = pytest.mark.render
SCHEMA = Path(__file__).resolve().parents[1] / "schemas" / "ground_truth.schema.json"


@pytest.fixture(scope="module")
def capture(render_capture: Callable[..., CaptureInfo]) -> CaptureInfo:
    return render_capture(preset="small", n_frames=3, seed=3)


def test_session_folder_opens_and_has_ground_truth(capture: CaptureInfo) -> None:
    with open_session(capture.session_dir) as session:
        assert session.camera_names == capture.camera_names
        assert session.n_frames == 3
        assert session.fps == pytest.approx(100.0)
        images = session.read_frame(0)
        assert images[0].shape == (400, 612, 3)
    gt = load_ground_truth(capture.session_dir)
    assert gt.dots_m.shape == (3, 22, 3)
    assert gt.visible.shape == (3, 22, 6) and gt.projected_px.shape == (3, 22, 6, 2)
    assert gt.labels[0] == "R01L"
    assert gt.camera_names == capture.camera_names
    np.testing.assert_array_equal(gt.visibility_counts(), capture.visibility_table)
    mask = gt.tape_mask("cam3", 1)
    assert mask.shape == (400, 612) and 0.005 < mask.mean() < 0.2


def test_projected_centres_land_on_bright_holes(capture: CaptureInfo) -> None:
    """Median distance between the projected GT centre and the bright blob's centroid: < 0.1 px
    (measured: ~0.02 px on ``small`` with noise; see docs/benchmarks.md)."""
    dist = hole_offsets_px(capture.session_dir)
    assert len(dist) >= 3 * 22 * 4
    assert np.all(np.isfinite(dist))
    assert np.median(dist) < 0.1
    assert np.percentile(dist, 99) < 0.25


def test_bright_at_visible_centres_and_mask_agrees(capture: CaptureInfo) -> None:
    gt = load_ground_truth(capture.session_dir)
    for c, name in enumerate(gt.camera_names):
        image = cv2.imread(str(capture.session_dir / "images" / name / "000000.png"))[..., 2].astype(float)
        mask = gt.tape_mask(name, 0)
        px = np.rint(gt.projected_px[0, gt.visible[0, :, c], c]).astype(int)
        if len(px) == 0:
            continue
        tape_red = np.median(image[mask & (image < 100)]) if (mask & (image < 100)).any() else 30.0
        assert np.all(mask[px[:, 1], px[:, 0]])
        assert np.all(image[px[:, 1], px[:, 0]] > tape_red + 100)


def test_same_seed_same_pixels_and_stable_vertex_ids(capture: CaptureInfo, capture_small_seed3: CaptureInfo) -> None:
    again = capture_small_seed3  # rendered separately: the same seed, 6 frames instead of 3
    assert again.session_dir != capture.session_dir
    for name in capture.camera_names:
        a = cv2.imread(str(capture.session_dir / "images" / name / "000001.png"))
        b = cv2.imread(str(again.session_dir / "images" / name / "000001.png"))
        np.testing.assert_array_equal(a, b)
    gt = load_ground_truth(capture.session_dir)
    # vertex ids: the same vertex moves little between 10 ms frames, far less than its neighbours' spacing
    step = np.linalg.norm(np.diff(gt.mesh_vertices_m, axis=0), axis=-1)
    assert step.max() < 0.005
    faces = gt.mesh_faces
    edge = np.linalg.norm(gt.mesh_vertices_m[0, faces[:, 0]] - gt.mesh_vertices_m[0, faces[:, 1]], axis=-1)
    assert np.median(edge) > 2 * step.max()


def test_schema_is_current() -> None:
    assert json.loads(SCHEMA.read_text()) == ground_truth_schema(), (
        "regenerate: python -c \"import json; from spinemocap.io.ground_truth import ground_truth_schema; "
        "open('schemas/ground_truth.schema.json','w').write(json.dumps(ground_truth_schema(), indent=2)+'\\n')\"")


def test_ball_occlusion_flags_agree_with_analytic_rays(tmp_path: Path) -> None:
    """Balls hide a hole in the id pass exactly when a ray–sphere test says a ball cuts the view ray."""
    info = make_capture(tmp_path / "balls", preset="small", n_frames=2, occluders="heavy", seed=1, noise=False)
    gt = load_ground_truth(info.session_dir)
    rig = read_calibration(info.session_dir / "calibration.toml")
    centres = np.array([cam.centre_m for cam in rig])
    blocked = np.zeros_like(gt.visible)
    for t in range(gt.n_frames):
        seg = gt.dots_m[t][:, None, None, :] - centres[None, :, None, :]  # (D, C, 1, 3)
        rel = gt.ball_centres_m[t][None, None].astype(float) - centres[None, :, None, :]  # (1, C, B, 3)
        length = np.linalg.norm(seg, axis=-1)
        along = np.clip(np.sum(rel * seg, axis=-1) / length, 0, length)
        closest = centres[None, :, None, :] + along[..., None] * seg / length[..., None]
        dist = np.linalg.norm(gt.ball_centres_m[t][None, None] - closest, axis=-1)
        blocked[t] = np.any(dist < gt.ball_radii_m[None, None], axis=-1)
    seen_geometry = gt.in_image & gt.facing
    by_ball = seen_geometry & blocked
    assert by_ball.sum() > 20  # heavy occlusion does hide holes
    # flags agree except where a ball's silhouette passes within ~a pixel of the centre
    agree = (gt.visible == (seen_geometry & ~blocked))[seen_geometry]
    assert agree.mean() > 0.97
    # a ball-hidden centre is never bright-on-dark: the image there is ball-coloured, not a hole in the tape
    for t in range(gt.n_frames):
        for c, name in enumerate(gt.camera_names):
            hidden = np.flatnonzero(by_ball[t, :, c] & ~gt.visible[t, :, c])
            if len(hidden):
                mask = gt.tape_mask(name, t)
                px = np.rint(gt.projected_px[t, hidden, c]).astype(int)
                assert not np.any(mask[px[:, 1], px[:, 0]])


def test_render_error_names_the_packages(monkeypatch: pytest.MonkeyPatch) -> None:
    import moderngl

    from spinemocap.errors import RenderError
    from spinemocap.synth.render import create_context

    def broken(**_: object) -> None:
        raise Exception("eglGetDisplay failed")

    monkeypatch.setattr(moderngl, "create_context", broken)
    with pytest.raises(RenderError, match="libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libgbm1") as info:
        create_context()
    assert info.value.exit_code == 10
