"""Motions: the spine pose as a function of time (seconds).

Each motion maps times ``t_s (T,)`` to a tuple of :class:`SpinePose`. Ranges and speeds are
plausible for a standing athlete; the phase and amplitudes vary a little with the seed.

``hip-circles``
    The pelvis circles horizontally (radius 5–7 cm, period 2.2–2.8 s) while the upper body stays
    above it: lateral bending ±9°, flexion/extension ±7°, a little twist (the paper's sequence).
``forward-bend``
    From upright into a forward bend and back (period 3–3.6 s): hip hinge up to 30° plus spinal
    flexion up to 40° (trunk flexion up to 70°), with the skin across the back stretching by up to 6 %.
``extension``
    From upright into a backward bend and back (period 3–3.6 s): hip extension up to 10° plus
    spinal extension up to 25°.
``lateral-bend``
    Side bending to the left and right (period 3–3.6 s), up to ±30° with a little twist.
``serve``
    A tennis-serve-like fast trunk rotation (period 0.8–1 s): back extension and wind-up, then
    uncoiling with flexion; pelvis yaw ±20° plus spinal twist ±30°, peak angular speed ~6 rad/s.
``golf-swing``
    A golf swing (1.3–1.5 s, repeated): a slow backswing to 40° pelvis yaw plus 50° spinal twist
    and a downswing three times as fast through impact to the follow-through, with side bend and
    extension; peak angular speed ~10 rad/s (render it at 200 fps with ``rate_hz``).
``walking``, ``jogging``
    On a treadmill: stride period 1.0–1.15 s (walking) or 0.65–0.75 s (jogging); vertical bounce
    at twice the stride frequency (2–3 cm, 5–7 cm), lateral sway, pelvis yaw and a counter-rotating
    thorax (±6° / ±12°), a little lateral bend and, when jogging, 8° forward lean.
``static``
    The rest pose (for calibration-style checks).

**Arms** (relative to the thorax; elevation ``e`` from hanging in the plane ``p``: 0 to the side,
90° forwards, 180° across the chest; see :class:`~spinemocap.synth.body.SpinePose`). Each motion
moves them as a subject does, so they sweep past the flanks and hide the tape from the side
cameras at times: hip circles, hanging 6° out and swaying ±3° with the pelvis (static: hanging
still); bends, hanging
under gravity (forward bend: flexion by 90 % of the trunk's inclination; extension: behind the
body by 80 % of it; lateral bend: the arm on the concave side falls away from the trunk by
90 % of the bend); serve (right-handed), the tossing left arm from 150° of elevation at the
trophy position down to 30° across the body, the hitting right arm from 95° of abduction with
the elbow at 90° up to 170° overhead at contact and down across the body in the follow-through;
golf swing, both arms in front of the chest (35° at address), the left arm across the chest to
100° at the top of the backswing while the right elbow bends to 80°, mirrored in the follow-
through; walking and jogging, arms swinging opposite to the legs (±18° / ±32° of flexion and
extension, elbows at 15° / 80°). Arm amplitudes vary by ±10 % with the seed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from spinemocap.synth.body import BodyShape, SpinePose

FloatArray = NDArray[np.float64]
MotionFn = Callable[[FloatArray, BodyShape, np.random.Generator], tuple[SpinePose, ...]]
_SIDE, _FORWARD, _ACROSS = 0.0, np.pi / 2, np.pi


ArmPair = tuple[FloatArray | float, FloatArray | float]


def _with_arms(poses: tuple[SpinePose, ...], elevation: ArmPair, plane: ArmPair,
               elbow: ArmPair = (0.0, 0.0)) -> tuple[SpinePose, ...]:
    """``poses`` with the arms' (left, right) elevation, plane and elbow flexion, each (T,) or scalar."""
    n = len(poses)

    def per_frame(pair: ArmPair) -> list[tuple[float, float]]:
        left, right = (np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in pair)
        return [(float(a), float(b)) for a, b in zip(left, right, strict=True)]

    e, p, k = per_frame(elevation), per_frame(plane), per_frame(elbow)
    return tuple(dataclasses.replace(pose, arm_elevation_rad=e[i], arm_plane_rad=p[i], elbow_flexion_rad=k[i])
                 for i, pose in enumerate(poses))


def _hip_circles(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    period = rng.uniform(2.2, 2.8)
    radius = rng.uniform(0.05, 0.07)
    phase = rng.uniform(0, 2 * np.pi)
    w = 2 * np.pi * t / period + phase
    x, y = radius * np.cos(w), radius * np.sin(w)
    lateral = -np.deg2rad(9.0) * np.cos(w)       # pelvis to +X → the spine bends back to −X
    flexion = np.deg2rad(7.0) * np.sin(w)        # pelvis forward (+Y) → the spine extends… and back
    twist = np.deg2rad(3.0) * np.sin(2 * w)
    tilt = -0.4 * flexion
    poses = tuple(SpinePose(pelvis_m=(float(x[i]), float(y[i]), shape.base_height_m),
                            pelvis_rotvec=(float(tilt[i]), float(-0.3 * lateral[i]), 0.0),
                            flexion_rad=float(flexion[i]), lateral_rad=float(lateral[i]),
                            twist_rad=float(twist[i]), stretch_across=1.0 + 0.01 * float(np.sin(w[i])))
                  for i in range(len(t)))
    # the arms swing with the circling pelvis: out on the side it moves away from
    sway = np.deg2rad(3.0) * np.cos(w)
    return _with_arms(poses, (np.deg2rad(6.0) - sway, np.deg2rad(6.0) + sway), (0.3, 0.3))


def _forward_bend(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    period = rng.uniform(3.0, 3.6)
    depth = rng.uniform(0.8, 1.0)
    k = depth * 0.5 * (1 - np.cos(2 * np.pi * t / period))  # 0 → 1 → 0
    hip = np.deg2rad(30.0) * k
    flexion = np.deg2rad(40.0) * k
    poses = tuple(SpinePose(pelvis_m=(0.0, float(-0.05 * k[i]), shape.base_height_m),
                            pelvis_rotvec=(float(-hip[i]), 0.0, 0.0), flexion_rad=float(flexion[i]),
                            lateral_rad=0.0, twist_rad=0.0, stretch_across=1.0 + 0.06 * float(k[i]))
                  for i in range(len(t)))
    hang = 0.9 * (hip + flexion) * rng.uniform(0.9, 1.1)  # arms hang plumb: flexion as the trunk inclines
    return _with_arms(poses, (np.deg2rad(5.0) + hang, np.deg2rad(5.0) + hang), (_FORWARD, _FORWARD))


def _serve(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    period = rng.uniform(0.8, 1.0)
    w = 2 * np.pi * t / period
    yaw = np.deg2rad(20.0) * np.sin(w)
    twist = np.deg2rad(30.0) * np.sin(w - 0.3)
    flexion = -np.deg2rad(12.0) * np.cos(w)      # extension at wind-up, flexion after contact
    lateral = np.deg2rad(10.0) * np.sin(w + 0.5)
    poses = tuple(SpinePose(pelvis_m=(0.0, 0.0, shape.base_height_m), pelvis_rotvec=(0.0, 0.0, float(yaw[i])),
                            flexion_rad=float(flexion[i]), lateral_rad=float(lateral[i]),
                            twist_rad=float(twist[i]), stretch_across=1.0 + 0.02 * float(np.sin(w[i])))
                  for i in range(len(t)))
    # w = 0: trophy position (most extension); w ≈ π/2: contact overhead; w ≈ π: follow-through
    gain = rng.uniform(0.9, 1.1)
    toss = gain * (np.deg2rad(90.0) + np.deg2rad(60.0) * np.cos(w))     # left arm: 150° → 30°
    hit = gain * (np.deg2rad(95.0) + np.deg2rad(75.0) * np.sin(w))      # right arm: 95° → 170° → 20°
    hit_plane = np.deg2rad(10.0) + np.deg2rad(55.0) * (1.0 - np.cos(w))  # to the side → across the body
    hit_elbow = np.deg2rad(90.0) * 0.5 * (1.0 + np.cos(w))
    return _with_arms(poses, (toss, hit), (np.deg2rad(70.0), hit_plane), (np.deg2rad(15.0), hit_elbow))


def _extension(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    period = rng.uniform(3.0, 3.6)
    depth = rng.uniform(0.8, 1.0)
    k = depth * 0.5 * (1 - np.cos(2 * np.pi * t / period))
    hip = -np.deg2rad(10.0) * k
    flexion = -np.deg2rad(25.0) * k
    poses = tuple(SpinePose(pelvis_m=(0.0, float(0.03 * k[i]), shape.base_height_m),
                            pelvis_rotvec=(float(-hip[i]), 0.0, 0.0), flexion_rad=float(flexion[i]),
                            lateral_rad=0.0, twist_rad=0.0, stretch_across=1.0 - 0.02 * float(k[i]))
                  for i in range(len(t)))
    behind = 0.8 * (hip + flexion) * rng.uniform(0.9, 1.1)  # negative: the arms fall behind the body
    return _with_arms(poses, (behind, behind), (_FORWARD, _FORWARD))


def _lateral_bend(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    period = rng.uniform(3.0, 3.6)
    phase = rng.uniform(0, 2 * np.pi)
    w = 2 * np.pi * t / period + phase
    lateral = np.deg2rad(30.0) * np.sin(w)
    poses = tuple(SpinePose(pelvis_m=(float(-0.04 * np.sin(w[i])), 0.0, shape.base_height_m),
                            pelvis_rotvec=(0.0, float(-0.15 * lateral[i]), 0.0), flexion_rad=0.0,
                            lateral_rad=float(lateral[i]), twist_rad=float(0.1 * lateral[i]),
                            stretch_across=1.0) for i in range(len(t)))
    # bending to the right (+X) the right arm falls away from the trunk, the left one rests on it
    fall = 0.9 * rng.uniform(0.9, 1.1)
    left = np.deg2rad(5.0) + fall * np.maximum(-lateral, 0.0)
    right = np.deg2rad(5.0) + fall * np.maximum(lateral, 0.0)
    return _with_arms(poses, (left, right), (_SIDE, _SIDE))


def _golf_swing(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    period = rng.uniform(1.3, 1.5)
    u = np.mod(t / period, 1.0)  # from address: the downswing is at 0.6–0.8 periods, t ≈ 0.8–1.2 s
    # backswing 0 → 1 over 60 % of the cycle, downswing 1 → −0.6 over 20 %, return over 20 %
    k = np.where(u < 0.6, 0.5 * (1 - np.cos(np.pi * u / 0.6)),
                 np.where(u < 0.8, 1 - 1.6 * 0.5 * (1 - np.cos(np.pi * (u - 0.6) / 0.2)),
                          -0.6 + 0.6 * 0.5 * (1 - np.cos(np.pi * (u - 0.8) / 0.2))))
    yaw = np.deg2rad(40.0) * k
    twist = np.deg2rad(50.0) * k
    lateral = np.deg2rad(10.0) * k
    flexion = np.deg2rad(25.0) - np.deg2rad(12.0) * np.maximum(-k, 0) / 0.6
    poses = tuple(SpinePose(pelvis_m=(0.0, 0.0, shape.base_height_m), pelvis_rotvec=(0.0, 0.0, float(yaw[i])),
                            flexion_rad=float(flexion[i]), lateral_rad=float(lateral[i]), twist_rad=float(twist[i]),
                            stretch_across=1.0 + 0.02 * float(abs(k[i]))) for i in range(len(t)))
    # right-handed: backswing (k > 0) takes the left arm across the chest, the follow-through the right
    back, through = np.maximum(k, 0.0), np.maximum(-k, 0.0) / 0.6
    gain = rng.uniform(0.9, 1.1)
    lead = gain * (np.deg2rad(35.0) + np.deg2rad(65.0) * back + np.deg2rad(50.0) * through)
    trail = gain * (np.deg2rad(35.0) + np.deg2rad(50.0) * back + np.deg2rad(65.0) * through)
    lead_plane = np.deg2rad(110.0) + np.deg2rad(20.0) * back - np.deg2rad(60.0) * through
    trail_plane = np.deg2rad(110.0) - np.deg2rad(60.0) * back + np.deg2rad(20.0) * through
    return _with_arms(poses, (lead, trail), (lead_plane, trail_plane),
                      (np.deg2rad(80.0) * through, np.deg2rad(80.0) * back))


def _gait(t: FloatArray, shape: BodyShape, rng: np.random.Generator, *, stride_s: tuple[float, float],
          bounce_m: tuple[float, float], rotation_deg: float, lean_deg: float, arm_swing_deg: float,
          elbow_deg: float) -> tuple[SpinePose, ...]:
    stride = rng.uniform(*stride_s)
    bounce = rng.uniform(*bounce_m)
    phase = rng.uniform(0, 2 * np.pi)
    w = 2 * np.pi * t / stride + phase
    z = shape.base_height_m + 0.5 * bounce * np.cos(2 * w)
    x = 0.015 * np.sin(w)
    yaw = np.deg2rad(rotation_deg) * np.sin(w)
    twist = -1.6 * yaw                              # the thorax counter-rotates
    lateral = np.deg2rad(0.5 * rotation_deg) * np.sin(w + 0.4)
    flexion = np.deg2rad(lean_deg) + np.deg2rad(2.0) * np.cos(2 * w)
    poses = tuple(SpinePose(pelvis_m=(float(x[i]), 0.0, float(z[i])),
                            pelvis_rotvec=(float(-0.5 * np.deg2rad(lean_deg)), 0.0, float(yaw[i])),
                            flexion_rad=float(flexion[i]), lateral_rad=float(lateral[i]), twist_rad=float(twist[i]),
                            stretch_across=1.0 + 0.01 * float(np.cos(2 * w[i]))) for i in range(len(t)))
    # the thorax turns by −0.6·yaw: the shoulder it brings forwards swings its arm forwards
    swing = np.deg2rad(arm_swing_deg) * rng.uniform(0.9, 1.1) * np.sin(w)
    return _with_arms(poses, (swing, -swing), (_FORWARD, _FORWARD), (np.deg2rad(elbow_deg),) * 2)


def _walking(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    return _gait(t, shape, rng, stride_s=(1.0, 1.15), bounce_m=(0.02, 0.03), rotation_deg=6.0, lean_deg=2.0,
                 arm_swing_deg=18.0, elbow_deg=15.0)


def _jogging(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    return _gait(t, shape, rng, stride_s=(0.65, 0.75), bounce_m=(0.05, 0.07), rotation_deg=12.0, lean_deg=8.0,
                 arm_swing_deg=32.0, elbow_deg=80.0)


def _static(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    return tuple(SpinePose(pelvis_m=(0.0, 0.0, shape.base_height_m), pelvis_rotvec=(0.0, 0.0, 0.0),
                           flexion_rad=0.0, lateral_rad=0.0, twist_rad=0.0) for _ in range(len(t)))


MOTIONS: dict[str, MotionFn] = {
    "hip-circles": _hip_circles,
    "forward-bend": _forward_bend,
    "serve": _serve,
    "extension": _extension,
    "lateral-bend": _lateral_bend,
    "golf-swing": _golf_swing,
    "walking": _walking,
    "jogging": _jogging,
    "static": _static,
}


def motion_poses(name: str, t_s: FloatArray, shape: BodyShape, *, seed: int) -> tuple[SpinePose, ...]:
    """Poses of motion ``name`` at times ``t_s (T,)``; raises KeyError for unknown names."""
    return MOTIONS[name](np.asarray(t_s, dtype=float), shape, np.random.default_rng([seed, 0x307]))
