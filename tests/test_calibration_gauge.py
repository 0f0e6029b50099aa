"""A rig's gauge (world frame) apart from its internal error; the test bed's calibration error; the tape's scale."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from spinemocap.calibration.bundle import camera_rows, rig_gauge_rows
from spinemocap.calibration.gauge import (
    Similarity,
    gauge_similarity,
    transform_rig,
    without_gauge_error,
)
from spinemocap.calibration.perturb import perturb_rig
from spinemocap.calibration.scale import TapeScale, check_tape_scale, layout_spacing_mm
from spinemocap.cli.main import run
from spinemocap.errors import CalibrationError
from spinemocap.io.anipose_toml import read_anipose_toml
from spinemocap.io.calibration import write_calibration
from spinemocap.layout import kinesio_layout
from spinemocap.synth.presets import build_rig, rig_preset

TARGET = np.array([0.0, 0.0, 1.1])


def _rig():
    return build_rig(rig_preset("small"), TARGET, seed=0)


def test_a_world_similarity_changes_no_projection_and_is_recovered() -> None:
    truth = _rig()
    moved = Similarity(1.002, Rotation.from_rotvec([0.01, -0.02, 0.005]).as_matrix(), [0.01, -0.02, 0.03])
    rig = transform_rig(truth, moved)
    points = TARGET + np.random.default_rng(0).uniform(-0.2, 0.2, (20, 3))
    assert np.abs(rig.project(moved.apply(points)) - truth.project(points)).max() < 1e-8
    back = gauge_similarity(rig, truth)  # rig's world → the true one: the inverse of ``moved``
    assert np.abs(back.apply(moved.apply(points)) - points).max() < 1e-9
    assert back.inverse().moved_mm(points) == pytest.approx(moved.moved_mm(points), rel=1e-6)


def test_keep_gauge_leaves_only_the_internal_error() -> None:
    truth = _rig()
    bad = perturb_rig(truth, rotation_deg=0.05, translation_mm=2.0, seed=4)
    kept = perturb_rig(truth, rotation_deg=0.05, translation_mm=2.0, seed=4, keep_gauge=True)
    reference = camera_rows(truth)
    mean, change, spread = rig_gauge_rows(camera_rows(kept), reference)
    true_mean, _, true_spread = rig_gauge_rows(reference, reference)
    assert np.abs(mean - true_mean).max() < 1e-12 and np.abs(change).max() < 1e-12
    assert spread == pytest.approx(true_spread, rel=1e-12)
    points = TARGET + np.random.default_rng(1).uniform(-0.2, 0.2, (50, 3))
    assert gauge_similarity(bad, truth).moved_mm(points) > 0.3  # the plain perturbation moves the world
    assert gauge_similarity(kept, truth).moved_mm(points) < 1e-9
    # over a subset of the cameras
    names = list(truth.names[1:5])
    sub = without_gauge_error(bad, truth, names)
    assert gauge_similarity(sub, truth, names).moved_mm(points) < 1e-9
    assert gauge_similarity(sub, truth).moved_mm(points) > 1e-3


def test_the_test_beds_calibration_error_is_internal(render_capture) -> None:
    """``calibration_error_px``: each camera off by the requested RMS, the world frame (gauge) true over the
    cameras that see the tape."""
    from spinemocap.io.ground_truth import load_ground_truth

    info = render_capture(preset="small", n_frames=2, seed=3, noise=False, calibration_error_px=0.5)
    gt = load_ground_truth(info.session_dir)
    names = gt.meta.capture["calibration_gauge_cameras"].split(",")
    assert len(names) >= 2
    assert gt.meta.capture["calibration_error_achieved_px"] == pytest.approx([0.5] * 6, rel=0.01)
    written = read_anipose_toml(info.session_dir / "calibration.toml")
    truth = read_anipose_toml(info.session_dir / "ground_truth" / "calibration_true.toml")
    dots = gt.dots_m.reshape(-1, 3)
    assert gauge_similarity(written, truth, names).moved_mm(dots) < 1e-6
    assert np.abs(written.centres_m - truth.centres_m).max() > 1e-4  # but the cameras are off


def test_tape_scale_messages_name_the_fix() -> None:
    layout = kinesio_layout()
    spacing = layout_spacing_mm(layout)
    assert 5 < spacing < 40
    check_tape_scale(None, translation_unit="m", calibration="c.toml")
    check_tape_scale(TapeScale(0.8 * spacing, spacing, 6), translation_unit="m", calibration="c.toml")
    cases = [(1000.0, "m", "pass --translation-unit mm"), (0.001, "mm", "pass --translation-unit m"),
             (10.0, "m", "off by about ×10; check the unit of its translations (--translation-unit, now m)"),
             (0.1, "mm", "off by about ×0.1")]
    for ratio, unit, fix in cases:
        with pytest.raises(CalibrationError, match=r"c\.toml: the tape's holes measure .*") as err:
            check_tape_scale(TapeScale(ratio * spacing, spacing, 6), translation_unit=unit, calibration="c.toml")
        assert fix in str(err.value) and "\n" not in str(err.value)


@pytest.mark.slow
def test_track_fails_on_a_calibration_in_the_wrong_unit(render_capture, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """A rendered capture whose calibration is in millimetres (read as metres), or scaled by 8 or 0.1 (a wrong board
    square size: cameras at plausible distances) fails before tracking, naming --translation-unit."""
    from spinemocap.config import TrackConfig
    from spinemocap.io.layout_file import resolve_layout
    from spinemocap.plugin.registry import Registry
    from spinemocap.tracking import check_session_tape_scale

    info = render_capture(preset="small", n_frames=2, seed=3, noise=False)
    truth = read_anipose_toml(info.session_dir / "calibration.toml")
    for k, fix in ((1000.0, "--translation-unit mm"), (8.0, "--translation-unit, now m"),
                   (0.1, "--translation-unit, now m")):
        path = tmp_path / f"scaled_{k}.toml"
        write_calibration(transform_rig(truth, Similarity(k, np.eye(3), np.zeros(3))), path, metadata={"fps": 100.0})
        code = run(["track", str(info.session_dir), "-o", str(tmp_path / "t.npz"), "--calibration", str(path), "-q"])
        err = capsys.readouterr().err
        assert code == CalibrationError.exit_code, err
        assert fix in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "t.npz").exists()
    # the exact calibration measures the tape near its size (shortened by the viewing angle) and passes
    registry = Registry.load()
    config = TrackConfig()
    layout = resolve_layout(config.layout, rows=config.rows, layouts=registry.layouts)
    scale = check_session_tape_scale(info.session_dir, config, range(2), layout, registry)
    assert scale is not None and 0.5 < scale.ratio < 1.2, scale
