"""Skin sliding and non-uniform tape stretch: the tape's material coordinates over time.

The body surface's material coordinates ``(s, a)`` follow the skeleton-like axis; real skin
slides over it and stretches unevenly (more over the thoracolumbar junction than at the tape's
anchored ends). A :class:`SkinMotion` moves every tape point ``(s, a)`` at time ``t`` to

    s' = s + σ(t) + k(t) · ε · [ (s − s_m) − S/(2π) · sin(2π (s − s_m)/S) ] / 2,
    a' = a + α(t) + k(t) · ε/2 · a · (1 − cos(2π (s − s_0)/S)) / 2,

with ``s_0, S`` the tape's extent in ``s`` and ``s_m`` its middle: the along-tape stretch
``∂s'/∂s = 1 + k ε (1 − cos(2π (s − s_m)/S))/2`` is 1 at the tape's ends and ``1 + k(t) ε`` in its
middle (``ε = stretch``, e.g. 0.10 for up to 10 %), across it half that. ``k(t) = ½(1 + sin(2π t/P
+ φ))``, and the whole tape slides by ``σ(t)`` along (``slide_mm`` amplitude) and ``α(t)`` across
(half of it) with other periods; periods 1.5–3 s and phases come from the seed. Holes and the
tape mesh use the same map, so the ground truth moves with the rendered holes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import UsageError
from spinemocap.synth.body import BodyShape
from spinemocap.synth.tape import TapeModel

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class SkinMotion:
    """Peak along-tape ``stretch`` (fraction), ``slide_mm`` amplitude, and seeded periods/phases."""

    stretch: float
    slide_mm: float
    s_range: tuple[float, float]
    length_m: float
    half_width_m: float
    periods_s: tuple[float, float, float]
    phases: tuple[float, float, float]

    @classmethod
    def create(cls, tape: TapeModel, shape: BodyShape, *, stretch: float, slide_mm: float, seed: int) -> SkinMotion:
        if not 0.0 <= stretch <= 0.5:
            raise UsageError(f"tape stretch must be in 0..0.5, got {stretch}")
        if not 0.0 <= slide_mm <= 50.0:
            raise UsageError(f"skin slide must be in 0..50 mm, got {slide_mm}")
        rng = np.random.default_rng([seed, 0x5C1D])
        s_mid = float(np.median(tape.hole_s))
        return cls(stretch=stretch, slide_mm=slide_mm, s_range=(float(tape.s.min()), float(tape.s.max())),
                   length_m=shape.length_m, half_width_m=float(shape.half_width(np.array([s_mid]))[0]),
                   periods_s=tuple(rng.uniform(1.5, 3.0, 3)),  # type: ignore[arg-type]
                   phases=tuple(rng.uniform(0, 2 * np.pi, 3)))  # type: ignore[arg-type]

    @property
    def active(self) -> bool:
        return self.stretch > 0 or self.slide_mm > 0

    def level(self, t_s: float) -> float:
        """``k(t)`` in 0..1: the fraction of the peak stretch at time ``t_s``."""
        return 0.5 * (1 + np.sin(2 * np.pi * t_s / self.periods_s[0] + self.phases[0]))

    def displace(self, s: FloatArray, a: FloatArray, t_s: float) -> tuple[FloatArray, FloatArray]:
        s0, s1 = self.s_range
        span = s1 - s0
        mid = 0.5 * (s0 + s1)
        k = self.level(t_s) * self.stretch
        x = s - mid
        s_new = s + k * (x - span / (2 * np.pi) * np.sin(2 * np.pi * x / span)) / 2
        a_new = a + 0.5 * k * a * (1 - np.cos(2 * np.pi * (s - s0) / span)) / 2
        slide = self.slide_mm / 1000.0
        s_new = s_new + slide / self.length_m * np.sin(2 * np.pi * t_s / self.periods_s[1] + self.phases[1])
        a_new = a_new + 0.5 * slide / self.half_width_m * np.sin(2 * np.pi * t_s / self.periods_s[2] + self.phases[2])
        return s_new, a_new

    def tape_at(self, tape: TapeModel, t_s: float) -> TapeModel:
        """The tape with its material coordinates at time ``t_s`` (the same object if inactive)."""
        if not self.active:
            return tape
        s, a = self.displace(tape.s, tape.a, t_s)
        hs, ha = self.displace(tape.hole_s, tape.hole_a, t_s)
        return dataclasses.replace(tape, s=s, a=a, hole_s=hs, hole_a=ha)
