"""Skin-coloured balls falling between the cameras and the back, and rolling down the back.

Two populations, both deterministic functions of time:

*Falling* balls have a fixed horizontal position ``(x_i, y_i)`` in a box on the cameras' side of
the back (``x`` within ``±box_half_x_m`` of the tape, ``y`` from ``box_y_m[0]`` to ``box_y_m[1]``
relative to it; −Y faces the cameras), a radius ``r_i`` and a fall speed ``v_i`` (2–4 m/s, the
speed after falling 0.2–0.8 m). Their height is periodic, so the density is the same in every
frame: ``z_i(t) = z_lo + (z0_i − v_i t) mod (z_hi − z_lo)``; the wrap happens above and below every
camera's view of the back. Such balls hide a dot from cameras more or less independently.

*Rolling* balls fell onto the subject and roll down the back in contact with the skin: ball ``j``
keeps a material column ``a_j`` (within ±0.4 rad of the midline) and its level falls at
``v_j`` (0.3–0.8 m/s along the axis), ``s_j(t) = −0.2 + (s0_j − v_j t / L) mod 1.4``; its centre is
``S(s_j, a_j) + (r_j + 1 mm) n(s_j, a_j)``, and it is parked far below the floor while
``s_j ∉ [0, 1]``. A ball touching the skin over a dot hides it from every camera, which is what
makes dot-frames seen by no camera at all (the paper's occlusion table has 1–3 % of those; balls
in free fall alone give far fewer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.synth.tape import BodySurface

FloatArray = NDArray[np.float64]
PARKED_M = np.array([0.0, 0.0, -50.0])


@dataclass(frozen=True, slots=True, eq=False)
class FallingBalls:
    """Falling balls ``xy_m (B, 2)``, ``z0_m``, ``speed_mps``, ``radius_m (B,)`` and rolling balls
    ``roll_a``, ``roll_s0``, ``roll_speed_mps``, ``roll_radius_m (R,)``. Falling balls come first."""

    xy_m: FloatArray
    z0_m: FloatArray
    speed_mps: FloatArray
    fall_radius_m: FloatArray
    z_range_m: tuple[float, float]
    roll_a: FloatArray
    roll_s0: FloatArray
    roll_speed_mps: FloatArray
    roll_radius_m: FloatArray

    @classmethod
    def create(cls, count: int, *, radius_m: float, radius_spread: float, centre_m: FloatArray, seed: int,
               rolling: int = 0, rolling_radius_m: float = 0.02, box_half_x_m: float = 0.6,
               box_y_m: tuple[float, float] = (-1.2, -0.03),
               z_range_m: tuple[float, float] = (-0.2, 2.6)) -> FallingBalls:
        rng = np.random.default_rng([seed, 0xBA11])
        c = np.asarray(centre_m, dtype=float)
        x = c[0] + rng.uniform(-box_half_x_m, box_half_x_m, count)
        y = c[1] + rng.uniform(box_y_m[0], box_y_m[1], count)
        z0 = rng.uniform(z_range_m[0], z_range_m[1], count)
        speed = rng.uniform(2.0, 4.0, count)
        radius = radius_m * (1 + radius_spread * rng.uniform(-1, 1, count))
        roll = np.random.default_rng([seed, 0x2011])
        return cls(np.stack([x, y], 1), z0, speed, radius, z_range_m,
                   roll_a=roll.uniform(-0.4, 0.4, rolling), roll_s0=roll.uniform(0, 1.4, rolling),
                   roll_speed_mps=roll.uniform(0.3, 0.8, rolling),
                   roll_radius_m=rolling_radius_m * (1 + radius_spread * roll.uniform(-1, 1, rolling)))

    @property
    def count(self) -> int:
        return len(self.fall_radius_m) + len(self.roll_radius_m)

    @property
    def radius_m(self) -> FloatArray:
        """Radii of all balls (B + R,), falling first."""
        return np.concatenate([self.fall_radius_m, self.roll_radius_m])

    def centres(self, t_s: float, surface: BodySurface) -> FloatArray:
        """Centres (B + R, 3) of all balls at time ``t_s`` on the body ``surface`` of that instant."""
        lo, hi = self.z_range_m
        z = lo + np.mod(self.z0_m - self.speed_mps * t_s - lo, hi - lo)
        falling = np.column_stack([self.xy_m, z])
        if not len(self.roll_radius_m):
            return falling
        s = -0.2 + np.mod(self.roll_s0 - self.roll_speed_mps * t_s / surface.length_m, 1.4)
        on = (s >= 0) & (s <= 1)
        rolling = np.tile(PARKED_M, (len(s), 1))
        if on.any():
            normals = surface.normals(s[on], self.roll_a[on])
            rolling[on] = surface.points(s[on], self.roll_a[on]) + (self.roll_radius_m[on, None] + 0.001) * normals
        return np.vstack([falling, rolling])
