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
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from spinemocap.synth.body import BodyShape, SpinePose

FloatArray = NDArray[np.float64]
MotionFn = Callable[[FloatArray, BodyShape, np.random.Generator], tuple[SpinePose, ...]]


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
    return tuple(SpinePose(pelvis_m=(float(x[i]), float(y[i]), shape.base_height_m),
                           pelvis_rotvec=(float(tilt[i]), float(-0.3 * lateral[i]), 0.0),
                           flexion_rad=float(flexion[i]), lateral_rad=float(lateral[i]),
                           twist_rad=float(twist[i]), stretch_across=1.0 + 0.01 * float(np.sin(w[i])))
                 for i in range(len(t)))


def _forward_bend(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    period = rng.uniform(3.0, 3.6)
    depth = rng.uniform(0.8, 1.0)
    k = depth * 0.5 * (1 - np.cos(2 * np.pi * t / period))  # 0 → 1 → 0
    hip = np.deg2rad(30.0) * k
    flexion = np.deg2rad(40.0) * k
    return tuple(SpinePose(pelvis_m=(0.0, float(-0.05 * k[i]), shape.base_height_m),
                           pelvis_rotvec=(float(-hip[i]), 0.0, 0.0), flexion_rad=float(flexion[i]),
                           lateral_rad=0.0, twist_rad=0.0, stretch_across=1.0 + 0.06 * float(k[i]))
                 for i in range(len(t)))


def _serve(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    period = rng.uniform(0.8, 1.0)
    w = 2 * np.pi * t / period
    yaw = np.deg2rad(20.0) * np.sin(w)
    twist = np.deg2rad(30.0) * np.sin(w - 0.3)
    flexion = -np.deg2rad(12.0) * np.cos(w)      # extension at wind-up, flexion after contact
    lateral = np.deg2rad(10.0) * np.sin(w + 0.5)
    return tuple(SpinePose(pelvis_m=(0.0, 0.0, shape.base_height_m), pelvis_rotvec=(0.0, 0.0, float(yaw[i])),
                           flexion_rad=float(flexion[i]), lateral_rad=float(lateral[i]),
                           twist_rad=float(twist[i]), stretch_across=1.0 + 0.02 * float(np.sin(w[i])))
                 for i in range(len(t)))


def _extension(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    period = rng.uniform(3.0, 3.6)
    depth = rng.uniform(0.8, 1.0)
    k = depth * 0.5 * (1 - np.cos(2 * np.pi * t / period))
    hip = -np.deg2rad(10.0) * k
    flexion = -np.deg2rad(25.0) * k
    return tuple(SpinePose(pelvis_m=(0.0, float(0.03 * k[i]), shape.base_height_m),
                           pelvis_rotvec=(float(-hip[i]), 0.0, 0.0), flexion_rad=float(flexion[i]),
                           lateral_rad=0.0, twist_rad=0.0, stretch_across=1.0 - 0.02 * float(k[i]))
                 for i in range(len(t)))


def _lateral_bend(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    period = rng.uniform(3.0, 3.6)
    phase = rng.uniform(0, 2 * np.pi)
    w = 2 * np.pi * t / period + phase
    lateral = np.deg2rad(30.0) * np.sin(w)
    return tuple(SpinePose(pelvis_m=(float(-0.04 * np.sin(w[i])), 0.0, shape.base_height_m),
                           pelvis_rotvec=(0.0, float(-0.15 * lateral[i]), 0.0), flexion_rad=0.0,
                           lateral_rad=float(lateral[i]), twist_rad=float(0.1 * lateral[i]),
                           stretch_across=1.0) for i in range(len(t)))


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
    return tuple(SpinePose(pelvis_m=(0.0, 0.0, shape.base_height_m), pelvis_rotvec=(0.0, 0.0, float(yaw[i])),
                           flexion_rad=float(flexion[i]), lateral_rad=float(lateral[i]), twist_rad=float(twist[i]),
                           stretch_across=1.0 + 0.02 * float(abs(k[i]))) for i in range(len(t)))


def _gait(t: FloatArray, shape: BodyShape, rng: np.random.Generator, *, stride_s: tuple[float, float],
          bounce_m: tuple[float, float], rotation_deg: float, lean_deg: float) -> tuple[SpinePose, ...]:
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
    return tuple(SpinePose(pelvis_m=(float(x[i]), 0.0, float(z[i])),
                           pelvis_rotvec=(float(-0.5 * np.deg2rad(lean_deg)), 0.0, float(yaw[i])),
                           flexion_rad=float(flexion[i]), lateral_rad=float(lateral[i]), twist_rad=float(twist[i]),
                           stretch_across=1.0 + 0.01 * float(np.cos(2 * w[i]))) for i in range(len(t)))


def _walking(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    return _gait(t, shape, rng, stride_s=(1.0, 1.15), bounce_m=(0.02, 0.03), rotation_deg=6.0, lean_deg=2.0)


def _jogging(t: FloatArray, shape: BodyShape, rng: np.random.Generator) -> tuple[SpinePose, ...]:
    return _gait(t, shape, rng, stride_s=(0.65, 0.75), bounce_m=(0.05, 0.07), rotation_deg=12.0, lean_deg=8.0)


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
