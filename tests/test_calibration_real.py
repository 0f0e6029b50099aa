"""Real Anipose/aniposelib and Pose2Sim calibration files load exactly, or fail with the fix; fisheye cameras."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import tomli_w

from spinemocap.errors import CalibrationError
from spinemocap.geometry import Camera, Rig
from spinemocap.geometry.projector import Projector
from spinemocap.io.anipose_toml import read_anipose_toml, rig_from_toml
from spinemocap.io.calibration import rig_to_toml

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "calibration"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason=f"real calibration files not found at {REAL}")

# file → (translation unit, the fix the message names, or None when it loads)
FILES = {
    "pose2sim/1_Calib_scene.toml": ("m", None),
    "pose2sim/2_Calib_qualisys.toml": ("m", None),
    "pose2sim/3_Calib_intcheckerboard_extscene.toml": ("m", None),  # (3, 1) column vectors
    "pose2sim/4_Calib_intcheckerboard_extrandom.toml": ("m", "calibrate the extrinsics"),  # all at identity
    "pose2sim/5_Calib_qca.toml": ("m", None),
    "pose2sim/6_Calib.toml": ("m", None),
    "pose2sim/7_Calib_scene.toml": ("m", None),
    "aniposelib/calib_7cam-allen-mouse_calibration.toml": ("mm", None),
    "aniposelib/calib_motobs_7cam.toml": ("mm", None),
    "aniposelib/triangulate_12cam-allen-mouse_calibration.toml": ("mm", None),
    "aniposelib/calib_7cam-allen-mouse_config.toml": ("mm", "config.toml"),  # not a calibration
}


def _raw_cameras(path: Path) -> list[dict]:
    import tomllib

    from spinemocap.io.anipose_toml import natural_key

    doc = tomllib.loads(path.read_text(encoding="utf-8"))
    return [doc[k] for k in sorted((k for k in doc if k != "metadata"), key=natural_key)]


@needs_real
@pytest.mark.parametrize("name", sorted(FILES))
def test_real_file_loads_exactly_or_names_the_fix(name: str) -> None:
    unit, fix = FILES[name]
    path = REAL / name
    if fix is not None:
        with pytest.raises(CalibrationError) as info:
            read_anipose_toml(path, translation_unit=unit)
        assert fix in str(info.value) and "\n" not in str(info.value)
        return
    rig = read_anipose_toml(path, translation_unit=unit)
    scale = 1e-3 if unit == "mm" else 1.0
    rng = np.random.default_rng(0)
    for cam, raw in zip(rig, _raw_cameras(path), strict=True):
        rvec = np.asarray(raw["rotation"], dtype=float).reshape(-1)
        if rvec.size == 9:
            rvec = cv2.Rodrigues(rvec.reshape(3, 3))[0].reshape(-1)
        tvec = np.asarray(raw["translation"], dtype=float).reshape(-1) * scale
        # points 1–3 m in front of the camera, inside the image
        depth = rng.uniform(1, 3, 20)
        px = rng.uniform(0.2, 0.8, (20, 2)) * np.asarray(cam.size_px)
        rays_cam = np.concatenate([(px - cam.matrix[:2, 2]) / np.diag(cam.matrix)[:2], np.ones((20, 1))], 1)
        points = (rays_cam * depth[:, None] - tvec) @ cv2.Rodrigues(rvec)[0]  # R^T (X_c − t) as rows
        want, _ = cv2.projectPoints(points, rvec, tvec, np.asarray(raw["matrix"], dtype=float),
                                    np.asarray(raw["distortions"], dtype=float))
        assert np.max(np.abs(cam.project(points) - want[:, 0])) < 1e-8


@needs_real
def test_millimetre_rig_read_as_metres_names_the_option() -> None:
    with pytest.raises(CalibrationError, match="--translation-unit mm"):
        read_anipose_toml(REAL / "aniposelib/calib_motobs_7cam.toml")
    with pytest.raises(CalibrationError, match="--translation-unit m"):
        read_anipose_toml(REAL / "pose2sim/1_Calib_scene.toml", translation_unit="mm")


def _table(**overrides: object) -> dict:
    table = {"name": "A", "size": [1920, 1080], "matrix": [[1400.0, 0.0, 960.0], [0.0, 1400.0, 540.0], [0.0, 0.0, 1.0]],
             "distortions": [-0.1, 0.01, 0.0, 0.0, 0.0], "rotation": [0.1, -0.2, 0.3], "translation": [0.5, -0.2, 3.0]}
    table.update(overrides)
    return table


@pytest.mark.parametrize(("overrides", "fragment"), [
    ({"matrix": [[1e-300, 0.0, 960.0], [0.0, 1e-300, 540.0], [0.0, 0.0, 1.0]]}, "implausible focal lengths"),
    ({"matrix": [[1400.0, 0.0, 960.0], [0.0, 14000.0, 540.0], [0.0, 0.0, 1.0]]}, "implausible focal lengths"),
    ({"matrix": [[1400.0, 0.0, 96000.0], [0.0, 1400.0, 540.0], [0.0, 0.0, 1.0]]}, "principal point"),
])
def test_implausible_intrinsics_fail_in_one_line(overrides: dict, fragment: str) -> None:
    text = tomli_w.dumps({"cam_0": _table(**overrides)})
    with pytest.raises(CalibrationError, match=fragment) as info:
        rig_from_toml(text, path="c.toml")
    assert "\n" not in str(info.value)


def test_cameras_at_one_place_fail() -> None:
    same = tomli_w.dumps({"cam_0": _table(name="A", rotation=[0, 0, 0], translation=[0, 0, 0]),
                          "cam_1": _table(name="B", rotation=[0, 0, 0], translation=[0, 0, 0])})
    with pytest.raises(CalibrationError, match=r"all zero.*calibrate the extrinsics"):
        rig_from_toml(same, path="c.toml")
    with pytest.raises(CalibrationError, match="'A' and 'B' are at the same place"):
        rig_from_toml(tomli_w.dumps({"cam_0": _table(name="A", rotation=[0, 0, 0], translation=[0, 0, 1]),
                                     "cam_1": _table(name="B", rotation=[0, 0.5, 0],
                                                     translation=(cv2.Rodrigues(np.array([0, 0.5, 0.0]))[0]
                                                                  @ [0, 0, 1.0]).tolist())}),
                      path="c.toml")


# --- fisheye -----------------------------------------------------------------------------------
FISHEYE_K = np.array([0.05, -0.02, 0.004, -0.001])


def _fisheye_camera(name: str = "F", rvec: object = (0.1, -0.2, 0.05), tvec: object = (0.1, 0.05, 2.0)) -> Camera:
    return Camera(name=name, size_px=(1224, 800), matrix=np.array([[500.0, 0.0, 611.0], [0.0, 502.0, 401.0], [0, 0, 1]]),
                  distortion=FISHEYE_K, rotation_rodrigues=np.asarray(rvec, float),
                  translation_m=np.asarray(tvec, float), fisheye=True)


def _points(n: int = 200, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform([-2.0, -1.5, -0.5], [2.0, 1.5, 0.5], (n, 3))


def test_fisheye_projection_matches_cv2_fisheye() -> None:
    cam = _fisheye_camera()
    pts = _points()
    want, _ = cv2.fisheye.projectPoints(pts[:, None], cam.rotation_rodrigues, cam.translation_m, cam.matrix, FISHEYE_K)
    assert np.max(np.abs(cam.project(pts) - want[:, 0])) < 1e-9


def test_fisheye_undistortion_inverts_and_matches_cv2() -> None:
    cam = _fisheye_camera()
    px = cam.project(_points())
    xy = cam.undistort_points(px)
    want = cv2.fisheye.undistortPoints(px[:, None], cam.matrix, FISHEYE_K)[:, 0]
    assert np.max(np.abs(xy - want)) < 1e-7
    cam_xyz = cam.world_to_camera(_points())
    assert np.max(np.abs(xy - cam_xyz[:, :2] / cam_xyz[:, 2:])) < 1e-10


def _fisheye_rig() -> Rig:
    from spinemocap.synth.observe import look_at_camera

    cams = []
    for i, ang in enumerate(np.deg2rad([-50, 0, 50])):
        base = look_at_camera(f"c{i}", np.array([2 * np.sin(ang), -2 * np.cos(ang), 1.0]), np.zeros(3),
                              size_px=(1224, 800), focal_px=500.0)
        cams.append(Camera(name=base.name, size_px=base.size_px, matrix=base.matrix, distortion=FISHEYE_K,
                           rotation_rodrigues=base.rotation_rodrigues, translation_m=base.translation_m,
                           fisheye=i != 1))  # a mixed rig: fisheye and pinhole
    return Rig(tuple(cams))


def test_fisheye_triangulation_and_toml_round_trip() -> None:
    rig = _fisheye_rig()
    pts = np.random.default_rng(2).uniform(-0.3, 0.3, (50, 3))
    assert np.max(np.abs(rig.triangulate(rig.project(pts)) - pts)) < 1e-9
    back = rig_from_toml(rig_to_toml(rig), path="t.toml")
    assert [c.fisheye for c in back] == [True, False, True]
    assert np.array_equal(back.project(pts), rig.project(pts))


def test_projector_fisheye_matches_cameras_and_jacobian() -> None:
    rig = _fisheye_rig()
    proj = Projector.of(rig)
    pts_mm = np.random.default_rng(3).uniform(-300, 300, (40, 3))
    px, jac = proj.project_jacobian(pts_mm)
    assert np.max(np.abs(px - rig.project(pts_mm / 1000))) < 1e-9
    assert np.max(np.abs(proj.project(pts_mm) - px)) < 1e-12
    eps = 1e-4
    numeric = np.stack([(proj.project(pts_mm + eps * e) - proj.project(pts_mm - eps * e)) / (2 * eps)
                        for e in np.eye(3)], axis=-1)  # (C, N, 2, 3)
    assert np.max(np.abs(numeric - jac)) < 1e-6 * np.max(np.abs(jac))


def test_projector_pinhole_path_unchanged_by_fisheye_support() -> None:
    """An all-pinhole rig: the stacked projector equals the per-camera projection to the bit it always had."""
    rig = Rig(tuple(Camera(name=c.name, size_px=c.size_px, matrix=c.matrix, distortion=[-0.1, 0.02, 1e-4, -1e-4, 0],
                           rotation_rodrigues=c.rotation_rodrigues, translation_m=c.translation_m) for c in _fisheye_rig()))
    proj = Projector.of(rig)
    assert not proj.fisheye.any()
    pts_mm = np.random.default_rng(4).uniform(-300, 300, (10, 3))
    px, _ = proj.project_jacobian(pts_mm)
    assert np.max(np.abs(px - rig.project(pts_mm / 1000))) < 1e-9


def test_fisheye_capture_tracks_end_to_end(tmp_path: Path) -> None:
    """A rendered capture through fisheye lenses (``small-fisheye``) tracks as accurately as a pinhole one."""
    from spinemocap.config import resolve_config
    from spinemocap.evaluation.tracks import evaluate_track
    from spinemocap.io.anipose_toml import read_anipose_toml as read
    from spinemocap.synth import make_capture
    from spinemocap.tracking import run_track

    session = tmp_path / "fish"
    make_capture(session, preset="small-fisheye", n_frames=2, seed=1)
    assert all(cam.fisheye for cam in read(session / "calibration.toml"))
    track = run_track(session, tmp_path / "t.npz", resolve_config({}))
    result = evaluate_track(track, session)
    assert result.completeness > 0.95 and result.overall.mean_mm < 0.5
