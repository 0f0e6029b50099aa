"""The motions move the arms: angles per motion, the scapulae of a relief back following their
own arm, and anny's moving arms hiding dots from the side cameras (checked with rays cast
against the ground-truth mesh, not with the renderer)."""

from __future__ import annotations

import dataclasses
import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest

from spinemocap.synth.body import BackSurface, BodyShape, SpinePose
from spinemocap.synth.motion import MOTIONS, motion_poses
from spinemocap.synth.relief import BackRelief
from spinemocap.synth.tape import rest_pose

ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("ANNY_CACHE_DIR", str(ROOT / ".cache" / "anny"))
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))
if importlib.util.find_spec("anny") is not None:  # before any OpenGL context (see test_synth_bodies)
    import anny  # noqa: F401


def _arms(motion: str, seconds: float = 3.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    poses = motion_poses(motion, np.arange(0.0, seconds, 0.005), BodyShape.from_seed(seed), seed=seed)
    e = np.array([p.arm_elevation_rad for p in poses])
    plane = np.array([p.arm_plane_rad for p in poses])
    elbow = np.array([p.elbow_flexion_rad for p in poses])
    return np.rad2deg(e), np.rad2deg(plane), np.rad2deg(elbow)


#: the least range of each arm's elevation over 3 s (degrees)
ARM_RANGE_DEG = {"hip-circles": 4.0, "forward-bend": 40.0, "extension": 15.0, "lateral-bend": 20.0,
                 "serve": 100.0, "golf-swing": 50.0, "walking": 25.0, "jogging": 50.0}


def test_every_motion_but_static_is_checked() -> None:
    assert set(ARM_RANGE_DEG) | {"static"} == set(MOTIONS)


@pytest.mark.parametrize(("motion", "min_range_deg"), sorted(ARM_RANGE_DEG.items()))
def test_every_motion_moves_the_arms(motion: str, min_range_deg: float) -> None:
    e, _, _ = _arms(motion)
    assert np.ptp(e, axis=0).min() >= min_range_deg, np.ptp(e, axis=0)
    assert np.all(np.abs(np.diff(e, axis=0)) < 6.0)  # smooth at 200 Hz (no jumps)
    static, _, _ = _arms("static")
    assert np.all(static == 0.0)


def test_arm_patterns_are_those_of_the_motion() -> None:
    e, plane, elbow = _arms("walking")
    assert np.corrcoef(e[:, 0], e[:, 1])[0, 1] < -0.99  # the arms swing in opposition
    assert np.all(plane == 90.0) and e.min() < -10.0     # forwards and back behind the body
    e, plane, elbow = _arms("jogging")
    assert elbow.min() > 70.0
    e, plane, elbow = _arms("serve")
    assert e[:, 1].max() > 150.0 and e[:, 0].max() > 130.0  # the hitting and the tossing arm overhead
    e, _, _ = _arms("lateral-bend")  # the concave side's arm falls away, never both at once
    assert np.min(np.minimum(e[:, 0], e[:, 1])) == pytest.approx(5.0, abs=0.01)
    e, _, _ = _arms("forward-bend")
    poses = motion_poses("forward-bend", np.arange(0.0, 3.0, 0.005), BodyShape.from_seed(0), seed=0)
    trunk = np.rad2deg([p.flexion_rad - p.pelvis_rotvec[0] for p in poses])  # hip hinge + spinal flexion
    assert np.corrcoef(trunk, e[:, 0])[0, 1] > 0.999


def test_scapula_follows_its_own_arm() -> None:
    shape = BodyShape.from_seed(1, relief=BackRelief.typical())
    still = BackSurface(shape, rest_pose(shape))
    left_up = BackSurface(shape, dataclasses.replace(rest_pose(shape), arm_elevation_rad=(1.4, 0.0)))
    s = np.full(80, 0.82)
    a = np.linspace(0.25, 1.0, 80)  # the subject's right side (+X), then the left (−X)
    right_side = np.abs(still.points(s, a) - left_up.points(s, a)).max()
    left_side = np.abs(still.points(s, -a) - left_up.points(s, -a)).max()
    assert left_side > 0.002 and right_side < 1e-9, (left_side, right_side)
    # reaching forwards moves the scapula out further than raising the arm to the side
    side = BackSurface(shape, dataclasses.replace(rest_pose(shape), arm_elevation_rad=(1.0, 1.0)))
    reach = BackSurface(shape, dataclasses.replace(rest_pose(shape), arm_elevation_rad=(1.0, 1.0),
                                                   arm_plane_rad=(np.pi / 2, np.pi / 2)))
    assert np.abs(side.points(s, a) - reach.points(s, a)).max() > 0.001
    # arm_raise_rad is the same as raising both arms to the side
    both = BackSurface(shape, SpinePose((0, 0, shape.base_height_m), (0, 0, 0), 0, 0, 0, arm_raise_rad=1.0))
    assert np.allclose(both.points(s, a), side.points(s, a), atol=1e-12)


def _ray_hits(origins: np.ndarray, targets: np.ndarray, tri: np.ndarray, *, skip_m: float) -> np.ndarray:
    """Whether each segment origin → target (R, 3) crosses a triangle of ``tri (F, 3, 3)`` farther than
    ``skip_m`` from the origin (Möller–Trumbore)."""
    hits = np.zeros(len(origins), bool)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    for r, (o, t) in enumerate(zip(origins, targets, strict=True)):
        d = t - o
        length = np.linalg.norm(d)
        d = d / length
        p = np.cross(d, e2)
        det = np.einsum("ij,ij->i", e1, p)
        ok = np.abs(det) > 1e-12
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - tri[:, 0]
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        v = (q @ d) * inv
        dist = np.einsum("ij,ij->i", e2, q) * inv
        hits[r] = bool(np.any(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (dist > skip_m) & (dist < length)))
    return hits


@pytest.mark.render
@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("anny") is None,
                    reason="the anny body model is not installed (pip install 'spinemocap[body]')")
def test_anny_arms_move_and_hide_dots_from_the_side_cameras(tmp_path: Path) -> None:
    from spinemocap.io.ground_truth import load_ground_truth
    from spinemocap.synth import make_capture
    from spinemocap.synth.anny_body import AnnyBody

    rate_hz, n = 6.0, 4  # jogging strides over 0.5 s
    info = make_capture(tmp_path / "jog", n_frames=n, rate_hz=rate_hz, seed=0, noise=False, body="anny",
                        motion="jogging")
    gt = load_ground_truth(info.session_dir)
    body = AnnyBody.create(seed=0)
    poses = motion_poses("jogging", np.arange(n) / rate_hz, body.shape, seed=0)
    arm_ids = None
    hidden_total = by_arms = 0
    travel_m = 0.0
    seen_again = False
    for f, pose in enumerate(poses):
        _, verts, _ = body.frame(pose, f / rate_hz)
        assert np.abs(verts - gt.mesh_vertices_m[f]).max() < 1e-4  # the ground-truth mesh is this pose
        hanging = dataclasses.replace(pose, arm_elevation_rad=(0.0, 0.0), elbow_flexion_rad=(0.0, 0.0))
        _, rest_arms, _ = body.frame(hanging, f / rate_hz)
        moved = np.linalg.norm(verts - rest_arms, axis=1) > 0.02
        travel_m = max(travel_m, float(np.linalg.norm(verts - gt.mesh_vertices_m[0], axis=1).max()))
        arm_faces = gt.mesh_faces[moved[gt.mesh_faces].all(axis=1)]
        arm_ids = moved if arm_ids is None else arm_ids | moved
        tri = verts[arm_faces]
        for c, cam in enumerate(info.rig):
            cand = gt.facing[f, :, c] & gt.in_image[f, :, c]
            hidden = cand & ~gt.unoccluded[f, :, c]
            if not hidden.any():
                continue
            hidden_total += int(hidden.sum())
            seen_again |= bool((gt.unoccluded[:, hidden, c] & gt.facing[:, hidden, c]).any(axis=0).any())
            dots = gt.dots_m[f][cand]
            # rays from the dot's centre and from 2 mm (≈ 1.4 px) either side of it, across the view
            view = cam.centre_m - dots
            view /= np.linalg.norm(view, axis=1, keepdims=True)
            side = np.cross(view, [0.0, 0.0, 1.0])
            side /= np.linalg.norm(side, axis=1, keepdims=True)
            up = np.cross(side, view)
            shifts = [np.zeros_like(view), 0.002 * side, -0.002 * side, 0.002 * up, -0.002 * up]
            eye = np.repeat(cam.centre_m[None], len(dots), 0)
            arm_rays = np.stack([_ray_hits(dots + d, eye, tri, skip_m=0.03) for d in shifts])
            behind_arm, clear_of_arm = arm_rays.all(axis=0), ~arm_rays.any(axis=0)
            # a dot the renderer shows has no arm between it and the camera; a hidden one has the
            # arm or (grazing views at the flank) the body itself
            assert not (behind_arm & ~hidden[cand]).any(), (f, c, arm_rays, hidden[cand])
            rest = hidden[cand] & clear_of_arm
            if rest.any():
                assert _ray_hits(dots[rest], eye[rest], verts[gt.mesh_faces], skip_m=0.002).all(), (f, c)
            by_arms += int((behind_arm & hidden[cand]).sum())
    assert arm_ids is not None and arm_ids.sum() > 1000
    assert travel_m > 0.15  # the hands swing by more than 15 cm
    assert by_arms >= 5 and seen_again  # occlusion by the arms comes and goes
    print(f"anny jogging: {hidden_total} dot-views hidden over {n} frames, {by_arms} of them by the arms; "
          f"hands travel {100 * travel_m:.0f} cm")
