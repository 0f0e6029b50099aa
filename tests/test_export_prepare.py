"""Export preparation: axes, frame ranges, filters, levels, the reference tape shape (NumPy only)."""

from __future__ import annotations

import numpy as np
import pytest

from spinemocap.errors import ExportError, UsageError
from spinemocap.export.axes import c3d_screen_axes, from_opensim, opensim_rotation, to_opensim
from spinemocap.export.opensim.spine_geometry import generated_geometry, row_arcs_to_bodies
from spinemocap.export.opensim.spine_levels import (
    default_levels,
    is_torso,
    level_of_body,
    motion_of_coordinate,
    parse_levels,
)
from spinemocap.export.prepare import (
    column_letters,
    filter_trajectories,
    parse_filter,
    parse_frame_range,
    select_frames,
)
from spinemocap.export.tape_geometry import (
    complete_reference,
    kabsch,
    reference_frame_index,
    tape_shape,
)
from spinemocap.layout import kinesio_layout
from spinemocap.synth.spine_motion import lordotic_tape
from spinemocap.types import DotStatus, Trajectories


def trajectories(n_frames: int = 20, first_frame: int = 5) -> Trajectories:
    layout = kinesio_layout(3)
    rng = np.random.default_rng(0)
    d = layout.n_dots
    return Trajectories(layout.labels, rng.normal(size=(n_frames, d, 3)), np.ones((n_frames, d), np.int8),
                        np.full((n_frames, d), 2, np.int16), np.ones((n_frames, d)), 50.0, first_frame=first_frame)


@pytest.mark.parametrize("up", ["x", "y", "z", "-x", "-y", "-z", "+Z"])
def test_opensim_rotation_is_proper_and_maps_up_to_y(up: str) -> None:
    r = opensim_rotation(up)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    axis = {"x": 0, "y": 1, "z": 2}[up[-1].lower()]
    vec = np.zeros(3)
    vec[axis] = -1.0 if up.startswith("-") else 1.0
    np.testing.assert_allclose(r @ vec, [0, 1, 0], atol=1e-12)
    p = np.random.default_rng(1).normal(size=(4, 5, 3))
    np.testing.assert_allclose(from_opensim(to_opensim(p, up), up), p, atol=1e-12)


def test_bad_up_axis_and_screen_axes() -> None:
    with pytest.raises(UsageError, match="up axis"):
        opensim_rotation("w")
    assert c3d_screen_axes("z") == ("+X", "+Z")
    assert c3d_screen_axes("-y") == ("+X", "-Y")


def test_select_frames_uses_session_frame_numbers() -> None:
    traj = trajectories(first_frame=5)
    part = select_frames(traj, 8, 12)
    assert part.first_frame == 8 and part.n_frames == 4
    np.testing.assert_array_equal(part.positions_m, traj.positions_m[3:7])
    assert select_frames(traj, None, 7).n_frames == 2
    with pytest.raises(UsageError, match="outside"):
        select_frames(traj, 100, 200)
    assert parse_frame_range("3:9") == (3, 9) and parse_frame_range(":9") == (None, 9)
    with pytest.raises(UsageError):
        parse_frame_range("9:3")
    with pytest.raises(UsageError):
        parse_frame_range("abc")


def test_filter_option_and_missing_dots_stay_missing() -> None:
    assert parse_filter("butterworth:6") == (6.0, 4)
    assert parse_filter("Butterworth:8:2") == (8.0, 2)
    for bad in ("lowpass:6", "butterworth", "butterworth:x", "butterworth:6:3"):
        with pytest.raises(UsageError):
            parse_filter(bad)
    traj = trajectories()
    status = traj.status.copy()
    status[4, 2] = DotStatus.MISSING
    traj = Trajectories(traj.labels, traj.positions_m, status, traj.n_cams, traj.residual_mm, traj.rate_hz)
    out = filter_trajectories(traj, 5.0)
    assert np.isnan(out.positions_m[4, 2]).all() and np.isfinite(out.positions_m[5, 2]).all()
    with pytest.raises(UsageError, match="Nyquist"):
        filter_trajectories(traj, 24.0)


def test_levels_and_names() -> None:
    assert parse_levels("T10:S1") == ("S1", "L5", "L4", "L3", "L2", "L1", "T12", "T11", "T10")
    assert parse_levels("s1:l3") == ("S1", "L5", "L4", "L3")
    with pytest.raises(UsageError):
        parse_levels("T13:S1")
    assert default_levels(176.0) == ("S1", "L5", "L4", "L3", "L2", "L1")
    assert default_levels(280.0)[-1] == "T10"
    assert [level_of_body(n) for n in ("sacrum", "lumbar5", "L3", "thoracic12", "T7", "torso", "femur_r")] == [
        "S1", "L5", "L3", "T12", "T7", None, None]
    assert is_torso("torso") and not is_torso("lumbar1")
    assert [motion_of_coordinate(c) for c in ("L5_S1_FE", "L4_L5_LB", "T12_L1_AR", "flex_extension",
                                              "lat_bending", "axial_rotation", "L5_S1_Lat_Bending",
                                              "L5_S1_axial_rotation", "knee_angle_r")] == [
        "FE", "LB", "AR", "FE", "LB", "AR", "LB", "AR", None]


def test_column_letters() -> None:
    layout = kinesio_layout(3)
    assert column_letters(layout) == ("L", "R", "L", "C", "R", "L", "R")


def test_reference_completion_recovers_a_missing_dot() -> None:
    layout = kinesio_layout(9)
    points = lordotic_tape(layout)
    holed = points.copy()
    holed[[3, 10]] = np.nan
    filled = complete_reference(holed, layout)
    assert np.max(np.linalg.norm(filled[[3, 10]] - points[[3, 10]], axis=1)) < 0.002  # 2 mm on a curved tape
    with pytest.raises(ExportError, match="only"):
        complete_reference(np.full_like(points, np.nan), layout)


def test_reference_frame_prefers_complete_frames() -> None:
    traj = trajectories()
    status = traj.status.copy()
    status[:3] = DotStatus.MISSING
    status[7:, 0] = DotStatus.INFERRED_MODEL
    traj = Trajectories(traj.labels, traj.positions_m, status, traj.n_cams, traj.residual_mm, traj.rate_hz)
    assert reference_frame_index(traj) == 3


def test_tape_shape_frames_and_generated_geometry() -> None:
    layout = kinesio_layout(9)
    points = lordotic_tape(layout)
    shape = tape_shape(points, layout)
    assert shape.length_m == pytest.approx(0.176, abs=0.002)
    frames = shape.frames(shape.row_arc_m)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", frames, frames), np.broadcast_to(np.eye(3), frames.shape),
                               atol=1e-9)
    assert np.all(frames[:, 2, 2] > 0.99)  # Z = the subject's right = OpenSim +Z
    assert np.all(frames[:, 1, 1] > 0.9)  # Y = cranial
    geometry = generated_geometry(shape, points, layout, default_levels(shape.length_m * 1000))
    assert geometry.body_names == ("sacrum", "lumbar5", "lumbar4", "lumbar3", "lumbar2", "lumbar1")
    # markers expressed in their bodies give back the reference dots
    back = np.einsum("dij,dj->di", geometry.axes[geometry.marker_body], geometry.marker_location_m) \
        + geometry.origins_m[geometry.marker_body]
    np.testing.assert_allclose(back, points, atol=1e-12)
    # joints lie 7 cm (× scale) in front of the tape
    depth = np.linalg.norm(geometry.origins_m[1:] - shape.position(geometry.joint_arc_m), axis=1)
    np.testing.assert_allclose(depth, 0.07 * geometry.scale, atol=1e-9)
    assert list(row_arcs_to_bodies(np.array([0.0, 0.02, 0.2]), np.array([0.01, 0.05]))) == [0, 1, 2]


def test_kabsch_recovers_a_rigid_motion() -> None:
    rng = np.random.default_rng(3)
    src = rng.normal(size=(10, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rot = q * np.sign(np.linalg.det(q))
    tgt = src @ rot.T + [1.0, 2.0, 3.0]
    r, t = kabsch(src, tgt)
    np.testing.assert_allclose(r, rot, atol=1e-10)
    np.testing.assert_allclose(t, [1, 2, 3], atol=1e-10)
