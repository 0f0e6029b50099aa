"""Cameras, distortion, DLT triangulation and reprojection error (hypothesis property tests).

Ground truth is either exact (project → triangulate of noise-free points must return the points)
or OpenCV (``cv2.projectPoints`` / ``cv2.triangulatePoints`` on the same parameters).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from spinemocap.geometry import Camera, Rig, reprojection_error_px, triangulate_dlt
from spinemocap.geometry.camera import matrix_to_rodrigues, rodrigues_to_matrix
from spinemocap.geometry.distortion import distort, undistort

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# Lens-like distortion: the radial map r -> r(1 + k1 r² + k2 r⁴ + k3 r⁶) stays monotonic for
# |xy| <= 0.6 (about a 62° field of view), where OpenCV's model is meant to be used.
k1s = st.floats(-0.3, 0.3)
k2s = st.floats(-0.1, 0.1)
ps = st.floats(-0.01, 0.01)
k3s = st.floats(-0.05, 0.05)
distortions = st.tuples(k1s, k2s, ps, ps, k3s).map(np.array)
MAX_RADIUS = 0.6


def look_at(centre: np.ndarray, target: np.ndarray, roll_rad: float) -> np.ndarray:
    """World→camera rotation of a camera at ``centre`` looking at ``target`` rolled by ``roll_rad``."""
    forward = (target - centre) / np.linalg.norm(target - centre)
    helper = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    right = np.cross(forward, helper)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    return np.stack([c * right + s * down, -s * right + c * down, forward])


@st.composite
def cameras(draw: st.DrawFn, name: str = "cam") -> Camera:
    direction = draw(arrays(float, 3, elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 0.2))
    distance = draw(st.floats(2.0, 5.0))
    centre = direction / np.linalg.norm(direction) * distance
    rotation = look_at(centre, np.zeros(3), draw(st.floats(-np.pi, np.pi)))
    width, height = draw(st.sampled_from([(640, 480), (1920, 1080), (2448, 1600)]))
    f = draw(st.floats(800.0, 3000.0))
    matrix = np.array([
        [f, draw(st.floats(-1.0, 1.0)), width / 2 + draw(st.floats(-20, 20))],
        [0.0, f * draw(st.floats(0.95, 1.05)), height / 2 + draw(st.floats(-20, 20))],
        [0.0, 0.0, 1.0],
    ])
    return Camera(name=name, size_px=(width, height), matrix=matrix, distortion=draw(distortions),
                  rotation_rodrigues=matrix_to_rodrigues(rotation), translation_m=-rotation @ centre)


@st.composite
def rigs(draw: st.DrawFn, min_cams: int = 2, max_cams: int = 6) -> Rig:
    n = draw(st.integers(min_cams, max_cams))
    rig = Rig(tuple(draw(cameras(name=f"cam_{i}")) for i in range(n)))
    # Reject nearly coincident views: triangulation is ill-conditioned there by nature.
    axes = np.stack([c.optical_axis for c in rig])
    cos = np.abs(axes @ axes.T)[np.triu_indices(n, 1)]
    if np.any(cos > np.cos(np.deg2rad(10.0))):
        from hypothesis import reject

        reject()
    return rig


points_strategy = st.integers(1, 40).flatmap(
    lambda n: arrays(float, (n, 3), elements=st.floats(-0.4, 0.4))
)


# --- distortion --------------------------------------------------------------------------------
@SETTINGS
@given(dist=distortions, xy=arrays(float, (25, 2), elements=st.floats(-0.42, 0.42)))
def test_undistort_inverts_distort(dist: np.ndarray, xy: np.ndarray) -> None:
    xy = xy[np.linalg.norm(xy, axis=1) <= MAX_RADIUS]
    np.testing.assert_allclose(undistort(distort(xy, dist), dist), xy, atol=1e-10)


@SETTINGS
@given(dist=distortions, xy=arrays(float, (25, 2), elements=st.floats(-0.42, 0.42)))
def test_distort_inverts_undistort(dist: np.ndarray, xy: np.ndarray) -> None:
    """distort ∘ undistort = id on the image of the lens-like region."""
    distorted = distort(xy[np.linalg.norm(xy, axis=1) <= MAX_RADIUS], dist)
    np.testing.assert_allclose(distort(undistort(distorted, dist), dist), distorted, atol=1e-10)


def test_undistort_keeps_nan_and_shape() -> None:
    dist = np.array([-0.2, 0.05, 0.001, -0.002, 0.01])
    xy = np.array([[[0.1, 0.2], [np.nan, np.nan]], [[0.0, 0.0], [0.3, -0.1]]])  # (2, 2, 2)
    out = undistort(distort(xy, dist), dist)
    assert out.shape == xy.shape
    assert np.isnan(out[0, 1]).all()
    np.testing.assert_allclose(out[~np.isnan(xy)], xy[~np.isnan(xy)], atol=1e-12)
    all_nan = undistort(np.full((3, 2), np.nan), dist)  # must not warn (filterwarnings=error)
    assert np.isnan(all_nan).all()


def test_zero_distortion_is_identity() -> None:
    xy = np.array([[0.3, -0.2], [0.0, 0.5]])
    np.testing.assert_array_equal(distort(xy, np.zeros(5)), xy)
    np.testing.assert_array_equal(undistort(xy, np.zeros(5)), xy)


# --- a camera against OpenCV --------------------------------------------------------------------
@SETTINGS
@given(cam=cameras(), points=points_strategy)
def test_project_matches_opencv(cam: Camera, points: np.ndarray) -> None:
    # cv2.projectPoints ignores the skew K[0, 1]; compare on the skew-free camera.
    matrix = cam.matrix.copy()
    matrix[0, 1] = 0.0
    cam = Camera(cam.name, cam.size_px, matrix, cam.distortion, cam.rotation_rodrigues, cam.translation_m)
    expected, _ = cv2.projectPoints(points.reshape(-1, 1, 3), cam.rotation_rodrigues, cam.translation_m,
                                    cam.matrix, cam.distortion)
    np.testing.assert_allclose(cam.project(points), expected.reshape(-1, 2), atol=1e-6)


@SETTINGS
@given(cam=cameras(), points=points_strategy)
def test_undistort_points_and_rays_recover_the_viewing_ray(cam: Camera, points: np.ndarray) -> None:
    pixels = cam.project(points)  # (N, 2)
    cam_xyz = cam.world_to_camera(points)
    np.testing.assert_allclose(cam.undistort_points(pixels), cam_xyz[:, :2] / cam_xyz[:, 2:], atol=1e-9)
    expected = (points - cam.centre_m) / np.linalg.norm(points - cam.centre_m, axis=1, keepdims=True)
    np.testing.assert_allclose(cam.rays(pixels), expected, atol=1e-9)
    np.testing.assert_allclose(cam.depth_m(points), cam_xyz[:, 2])


@SETTINGS
@given(cam=cameras(), xy=arrays(float, (10, 2), elements=st.floats(-0.5, 0.5)))
def test_pixels_normalised_inverse_with_skew(cam: Camera, xy: np.ndarray) -> None:
    np.testing.assert_allclose(cam.pixels_to_normalised(cam.normalised_to_pixels(xy)), xy, atol=1e-12)


def test_camera_basics() -> None:
    rotation = look_at(np.array([0.0, -3.0, 0.0]), np.zeros(3), 0.0)
    cam = Camera("c", (640, 480), np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]),
                 np.array([0.1, 0.01, 0, 0]),
                 matrix_to_rodrigues(rotation), -rotation @ np.array([0.0, -3.0, 0.0]))
    np.testing.assert_allclose(cam.centre_m, [0, -3, 0], atol=1e-12)
    np.testing.assert_allclose(cam.optical_axis, [0, 1, 0], atol=1e-12)
    assert cam.distortion.shape == (5,) and cam.distortion[4] == 0.0  # 4 coefficients padded
    np.testing.assert_allclose(cam.project(np.zeros(3)), [320, 240], atol=1e-9)  # principal point
    assert np.isnan(cam.project(np.array([0.0, -4.0, 0.0]))).all()  # behind the camera
    inside = cam.in_image(np.array([[-0.5, -0.5], [639.5, 479.5], [640.0, 0.0], [np.nan, 1.0]]))
    assert inside.tolist() == [True, True, False, False]
    assert not cam.matrix.flags.writeable
    with pytest.raises(ValueError, match="4 or 5"):
        Camera("c", (640, 480), np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        Camera("c", (640, 480), np.eye(2), np.zeros(5), np.zeros(3), np.zeros(3))


@given(rvec=arrays(float, 3, elements=st.floats(-3.0, 3.0)))
@settings(max_examples=40, deadline=None)
def test_rodrigues_round_trip(rvec: np.ndarray) -> None:
    matrix = rodrigues_to_matrix(rvec)
    np.testing.assert_allclose(matrix @ matrix.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(rodrigues_to_matrix(matrix_to_rodrigues(matrix)), matrix, atol=1e-10)


# --- rigs: project → triangulate ------------------------------------------------------------------
@SETTINGS
@given(rig=rigs(), points=points_strategy)
def test_project_then_triangulate_round_trips(rig: Rig, points: np.ndarray) -> None:
    pixels = rig.project(points)  # (C, N, 2)
    assert pixels.shape == (len(rig), len(points), 2)
    np.testing.assert_allclose(rig.triangulate(pixels), points, atol=1e-7)  # 0.1 µm


@SETTINGS
@given(rig=rigs(min_cams=3), points=points_strategy, data=st.data())
def test_triangulate_with_missing_views(rig: Rig, points: np.ndarray, data: st.DataObject) -> None:
    n_cams, n_points = len(rig), len(points)
    seen = data.draw(arrays(bool, (n_cams, n_points)))
    pixels = rig.project(points)
    pixels[~seen] = np.nan
    result = rig.triangulate(pixels)
    enough = seen.sum(axis=0) >= 2
    np.testing.assert_allclose(result[enough], points[enough], atol=1e-7)
    assert np.isnan(result[~enough]).all()


def test_triangulate_half_nan_observation_counts_as_unseen() -> None:
    rig = Rig((_fixed_camera("a", [-1.0, -3.0, 0.0]), _fixed_camera("b", [1.0, -3.0, 0.0]),
               _fixed_camera("c", [0.0, -3.0, 1.0])))
    point = np.array([[0.05, 0.1, -0.02]])
    pixels = rig.project(point)
    pixels[0, 0, 0] = np.nan  # only u missing in camera a: the view is unusable, not half-used
    np.testing.assert_allclose(rig.triangulate(pixels), point, atol=1e-9)
    pixels[1, 0, 1] = np.nan
    assert np.isnan(rig.triangulate(pixels)).all()


def _fixed_camera(name: str, centre: list[float], dist: np.ndarray | None = None) -> Camera:
    c = np.array(centre)
    rotation = look_at(c, np.zeros(3), 0.0)
    return Camera(name, (1920, 1080), np.array([[1400.0, 0, 960], [0, 1400, 540], [0, 0, 1]]),
                  np.zeros(5) if dist is None else dist, matrix_to_rodrigues(rotation), -rotation @ c)


def test_triangulate_matches_opencv_two_views_with_noise() -> None:
    rng = np.random.default_rng(0)
    dist = np.array([-0.15, 0.03, 0.0005, -0.0008, 0.0])
    rig = Rig((_fixed_camera("a", [-1.5, -3.0, 0.2], dist), _fixed_camera("b", [1.2, -2.8, -0.1], dist)))
    points = rng.uniform(-0.3, 0.3, size=(200, 3))
    pixels = rig.project(points) + rng.normal(0, 0.5, size=(2, 200, 2))
    normalised = rig.undistort_points(pixels)  # (2, N, 2)
    homog = cv2.triangulatePoints(rig.projections_normalised[0], rig.projections_normalised[1],
                                  normalised[0].T.copy(), normalised[1].T.copy())
    expected = (homog[:3] / homog[3]).T
    ours = rig.triangulate(pixels)
    # Both are linear DLT; ours normalises rows, so they agree closely but not bit-for-bit.
    np.testing.assert_allclose(ours, expected, atol=2e-4)
    # 0.5 px noise at ~3 m with f = 1400 px is ~1 mm per view: the error stays at that scale.
    assert np.median(np.linalg.norm(ours - points, axis=1)) < 3e-3


def test_triangulate_dlt_shapes_and_empty() -> None:
    projections = np.stack([np.hstack([np.eye(3), np.zeros((3, 1))])] * 2)
    assert triangulate_dlt(projections, np.zeros((2, 0, 2))).shape == (0, 3)
    with pytest.raises(ValueError, match=r"\(3, 3, 4\)"):
        triangulate_dlt(projections, np.zeros((3, 4, 2)))


# --- reprojection error -----------------------------------------------------------------------------
@SETTINGS
@given(rig=rigs(), points=points_strategy, offset=st.tuples(st.floats(-5, 5), st.floats(-5, 5)))
def test_reprojection_error(rig: Rig, points: np.ndarray, offset: tuple[float, float]) -> None:
    pixels = rig.project(points)
    error = rig.reprojection_error_px(rig.triangulate(pixels), pixels)  # (C, N)
    assert error.shape == (len(rig), len(points))
    assert np.max(error) < 1e-4
    shifted = pixels + np.array(offset)
    np.testing.assert_allclose(rig.reprojection_error_px(points, shifted), np.hypot(*offset), atol=1e-9)


def test_reprojection_error_px_elementwise() -> None:
    a = np.array([[[0.0, 0.0], [1.0, 1.0]]])
    b = np.array([[[3.0, 4.0], [np.nan, 1.0]]])
    out = reprojection_error_px(a, b)
    assert out.shape == (1, 2) and out[0, 0] == 5.0 and np.isnan(out[0, 1])


def test_rig_names_and_lookup() -> None:
    a, b = _fixed_camera("a", [-1.0, -3.0, 0.0]), _fixed_camera("b", [1.0, -3.0, 0.0])
    rig = Rig((a, b))
    assert rig.names == ("a", "b") and len(rig) == 2 and rig.camera("b") is b
    assert rig.subset(["b"]).names == ("b",)
    assert rig.projections_normalised.shape == (2, 3, 4)
    np.testing.assert_allclose(rig.centres_m, [[-1, -3, 0], [1, -3, 0]], atol=1e-12)
    with pytest.raises(KeyError, match="cameras: a, b"):
        rig.camera("z")
    with pytest.raises(ValueError, match="duplicate camera names: a"):
        Rig((a, a))


def test_rig_undistort_points_matches_each_camera_mixed_models() -> None:
    """The rig undistorts every camera at once; each camera's model (pinhole, fisheye) is its own."""
    import dataclasses

    pinhole = _fixed_camera("a", [0.0, -3.0, 0.5], np.array([-0.2, 0.05, 0.001, -0.002, 0.01]))
    other = _fixed_camera("b", [2.0, -2.0, 0.3], np.array([0.1, -0.02, 0.0, 0.0, 0.0]))
    fisheye = dataclasses.replace(_fixed_camera("c", [-2.0, -2.0, 0.3]), distortion=np.array([0.05, -0.01, 0.002, 0.0, 0.0]),
                                  fisheye=True)
    rng = np.random.default_rng(3)
    pixels = rng.uniform([0, 0], [1920, 1080], (3, 25, 2))
    pixels[1, 4] = np.nan
    for cams in ((pinhole, other), (pinhole, other, fisheye), (fisheye, fisheye)):
        rig = Rig(tuple(dataclasses.replace(c, name=f"{c.name}{i}") for i, c in enumerate(cams)))
        together = rig.undistort_points(pixels[: len(cams)])
        each = np.stack([cam.undistort_points(p) for cam, p in zip(rig, pixels, strict=False)])
        np.testing.assert_allclose(together, each, atol=1e-12, equal_nan=True)
        assert np.isnan(together[1, 4]).all()
    with pytest.raises(ValueError, match="pixels must be"):
        Rig((pinhole, other)).undistort_points(pixels)
