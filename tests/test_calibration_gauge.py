"""A rig's gauge (world frame at the scene) apart from its internal error; the tape's scale before tracking."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from spinemocap.calibration.gauge import Similarity, fit_similarity, scene_gauge, transform_rig
from spinemocap.calibration.perturb import perturb_rig
from spinemocap.calibration.scale import TapeScale, check_tape_scale, layout_spacing_mm
from spinemocap.cli.main import run
from spinemocap.errors import CalibrationError
from spinemocap.io.anipose_toml import read_anipose_toml
from spinemocap.io.calibration import write_calibration
from spinemocap.layout import kinesio_layout
from spinemocap.synth.presets import build_rig, rig_preset

TARGET = np.array([0.0, 0.0, 1.1])


def _scene(n: int = 60, seed: int = 0) -> np.ndarray:
    return TARGET + np.random.default_rng(seed).uniform(-0.15, 0.15, (n, 3))


def test_a_world_similarity_changes_no_projection_and_is_the_scene_gauge() -> None:
    truth = build_rig(rig_preset("small"), TARGET, seed=0)
    moved = Similarity(1.002, Rotation.from_rotvec([0.01, -0.02, 0.005]).as_matrix(), [0.01, -0.02, 0.03])
    rig = transform_rig(truth, moved)
    points = _scene()
    assert np.abs(rig.project(moved.apply(points)) - truth.project(points)).max() < 1e-8
    gauge = scene_gauge(rig, truth, points)  # the true world → rig's: ``moved`` itself
    assert np.abs(gauge.apply(points) - moved.apply(points)).max() < 1e-9
    assert np.abs(gauge.inverse().apply(gauge.apply(points)) - points).max() < 1e-12
    fitted = fit_similarity(points, moved.apply(points))
    assert fitted.scale == pytest.approx(1.002) and fitted.moved_mm(points) == pytest.approx(moved.moved_mm(points))


def test_keep_gauge_at_leaves_only_the_internal_error() -> None:
    truth = build_rig(rig_preset("small"), TARGET, seed=0)
    points = _scene()
    bad = perturb_rig(truth, rotation_deg=0.05, translation_mm=2.0, seed=4)
    kept = perturb_rig(truth, rotation_deg=0.05, translation_mm=2.0, seed=4, keep_gauge_at=points)
    assert scene_gauge(bad, truth, points).moved_mm(points) > 0.3  # the plain perturbation moves the scene
    assert scene_gauge(kept, truth, points).moved_mm(points) < 1e-3  # triangulation: equivariant to 1e-7
    # the internal error is the same: the two rigs differ by one similarity
    assert np.abs(kept.project(points) - transform_rig(bad, scene_gauge(bad, truth, points).inverse())
                  .project(points)).max() < 1e-6
    assert np.abs(kept.project(points) - truth.project(points)).max() > 0.1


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
    """A rendered capture whose calibration is in millimetres (read as metres), or scaled by 8 or 0.1 (a wrong
    board square size: cameras at plausible distances) fails before tracking, naming --translation-unit."""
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
