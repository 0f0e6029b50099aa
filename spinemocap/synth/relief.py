"""Relief of a real back on the procedural torso: spinal furrow, paraspinal muscles, scapulae,
iliac crests and skin folds in lateral bending.

The relief is a displacement ``h(s, x)`` (metres, outward positive) of the torso's cross-section
along the profile's outward normal, where ``x`` is the lateral offset from the midline (m, +X =
subject's right) and ``z = s·L`` the height along the axis. Its terms:

* **furrow** ``−F(s)·exp(−x²/2σ_f²)`` (``σ_f`` = 9 mm), deepest in the thorax, deeper in
  extension and shallower in flexion;
* **paraspinal** bulges ``P(s)·exp(−(|x| − 35 mm)²/2σ_p²)`` (``σ_p`` = 17 mm), strongest in the
  lumbar region;
* **scapulae**: a raised plate either side at ``|x| ≈ 95 mm`` in the upper thorax whose centre
  moves up and out with its arm's elevation ``e`` (by 30 mm and 20 mm × ``sin e``, ``e`` in
  0..90°: upward rotation) and out or in with the arm's forward component ``sin e · sin plane``
  (by ±20 mm: protraction when the arm reaches forwards, retraction when it swings back);
* **iliac crests**: a ridge above the pelvis rising laterally from ``|x|`` = 50 to 130 mm;
* **skin folds** on the concave flank in lateral bending (period 28 mm, up to 2.5 mm deep).

``furrow_mm`` is the depth one would measure with a straight edge laid across the two
paraspinal crests at the deepest level of the rest pose (what :func:`furrow_depth_m` measures on
a cross-section); :func:`calibrate_furrow` solves the furrow amplitude per level so that this
measured depth, base curvature and muscles included, is ``furrow_mm × profile(s)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: levels (s) of the calibrated furrow and the furrow depth there relative to ``furrow_mm``
FURROW_KNOTS_S = np.array([0.0, 0.1, 0.25, 0.4, 0.55, 0.7, 0.82, 0.92, 1.0])
FURROW_PROFILE = np.array([0.45, 0.55, 0.7, 0.8, 0.92, 1.0, 1.0, 0.8, 0.55])
_SIGMA_FURROW_M = 0.009
_PARASPINAL_X_M = 0.035
_SIGMA_PARASPINAL_M = 0.017


@dataclass(frozen=True, slots=True)
class BackRelief:
    """Amplitudes of the relief terms (mm). ``BackRelief()`` is a smooth torso (no relief).

    Parameters
    ----------
    furrow_mm : float
        Straight-edge furrow depth at the deepest level of the rest pose (3–12 mm on real backs).
    paraspinal_mm, scapula_mm, iliac_mm, fold_mm : float
        Peak heights of the paraspinal bulges, scapulae and iliac crests; depth of the skin folds
        at 15° of lateral bending.
    """

    furrow_mm: float = 0.0
    paraspinal_mm: float = 0.0
    scapula_mm: float = 0.0
    iliac_mm: float = 0.0
    fold_mm: float = 0.0

    @classmethod
    def typical(cls, furrow_mm: float = 7.0) -> BackRelief:
        """An average adult back with a furrow of ``furrow_mm``."""
        return cls(furrow_mm=furrow_mm, paraspinal_mm=4.0, scapula_mm=6.0, iliac_mm=4.0, fold_mm=2.5)

    @property
    def any(self) -> bool:
        return any(v != 0.0 for v in (self.furrow_mm, self.paraspinal_mm, self.scapula_mm,
                                      self.iliac_mm, self.fold_mm))


def _gauss(x: FloatArray, sigma: float) -> FloatArray:
    return np.exp(-0.5 * (x / sigma) ** 2)


def relief_m(relief: BackRelief, furrow_amp_m: FloatArray, s: FloatArray, x_m: FloatArray, *,
             length_m: float, flexion_rad: float = 0.0, lateral_rad: float = 0.0,
             arm_raise_rad: float = 0.0,
             arms: tuple[tuple[float, float], tuple[float, float]] | None = None) -> FloatArray:
    """Outward displacement (m) at levels ``s`` and lateral offsets ``x_m`` (broadcast shapes).

    ``furrow_amp_m`` is the calibrated furrow amplitude at the same levels (see
    :func:`calibrate_furrow`); the pose terms scale the furrow (extension deepens it by up to
    50 %, flexion flattens it by up to 40 %), move the scapulae and raise the folds. ``arms``:
    ``((elevation, plane) left, (elevation, plane) right)`` (see :class:`~spinemocap.synth.body.SpinePose`);
    without it both arms are raised by ``arm_raise_rad`` to the side.
    """
    s, x = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(x_m, dtype=float))
    ax = np.abs(x)
    z = s * length_m
    pose_gain = 1.0 + 0.5 * min(max(-flexion_rad, 0.0) / 0.3, 1.0) - 0.4 * min(max(flexion_rad, 0.0) / 0.6, 1.0)
    h = -pose_gain * np.asarray(furrow_amp_m, dtype=float) * _gauss(x, _SIGMA_FURROW_M)
    # erector spinae: strongest in the lumbar region, flatter over the thorax
    para = relief.paraspinal_mm * 1e-3 * (0.6 + 0.4 * _gauss(s - 0.3, 0.25)) * np.clip(s / 0.08, 0, 1) \
        * np.clip((1.0 - s) / 0.12, 0, 1)
    h = h + para * _gauss(ax - _PARASPINAL_X_M, _SIGMA_PARASPINAL_M)
    # scapulae: centre (x, z) moves up and out when the arm rises, out when it reaches forwards
    if arms is None:
        arms = ((arm_raise_rad, 0.0), (arm_raise_rad, 0.0))
    left = x < 0  # the subject's left is −X
    (e_l, p_l), (e_r, p_r) = arms
    rise = np.where(left, np.sin(np.clip(e_l, 0.0, np.pi / 2)), np.sin(np.clip(e_r, 0.0, np.pi / 2)))
    reach = np.where(left, np.sin(e_l) * np.sin(p_l), np.sin(e_r) * np.sin(p_r))
    xs, zs = 0.095 + 0.03 * rise + 0.02 * reach, 0.80 * length_m + 0.02 * rise
    plate = _gauss(ax - xs, 0.032) * _gauss(z - zs, 0.045)
    border = _gauss(ax - (xs - 0.03), 0.006) * _gauss(z - zs, 0.05)  # medial border
    h = h + relief.scapula_mm * 1e-3 * (plate + 0.3 * border)
    # iliac crests: a ridge rising laterally above the pelvis
    ridge_z = 0.05 * length_m + 0.35 * (ax - 0.05)
    side = np.clip((ax - 0.045) / 0.02, 0, 1) * np.clip((0.14 - ax) / 0.02, 0, 1)
    h = h + relief.iliac_mm * 1e-3 * side * _gauss(z - ridge_z, 0.012)
    # skin folds on the concave flank (lateral bending to +X makes the +X side concave)
    if relief.fold_mm and lateral_rad:
        bend = np.clip(lateral_rad * np.sign(x) / np.deg2rad(15.0), 0, 1)
        waist = _gauss(s - 0.3, 0.12) * np.clip((ax - 0.07) / 0.04, 0, 1)
        h = h - relief.fold_mm * 1e-3 * bend * waist * (0.5 + 0.5 * np.cos(2 * np.pi * z / 0.028))
    return np.asarray(h)


def furrow_depth_m(lateral_m: FloatArray, posterior_m: FloatArray, *, crest_window_m: tuple[float, float] = (0.008, 0.08)) -> float:
    """Straight-edge depth of the furrow on one cross-section.

    ``lateral_m`` (N,) increasing, ``posterior_m`` (N,) the posterior coordinate (larger = further
    back) of the section's points. The crest on each side is the most posterior point with
    ``|x|`` in ``crest_window_m``; the depth is the straight edge between the crests minus the
    section at ``x = 0`` (positive = a furrow).
    """
    x = np.asarray(lateral_m, dtype=float)
    y = np.asarray(posterior_m, dtype=float)
    lo, hi = crest_window_m
    left = (x <= -lo) & (x >= -hi)
    right = (x >= lo) & (x <= hi)
    il = np.flatnonzero(left)[np.argmax(y[left])]
    ir = np.flatnonzero(right)[np.argmax(y[right])]
    edge = y[il] + (y[ir] - y[il]) * (0.0 - x[il]) / (x[ir] - x[il])
    return float(edge - np.interp(0.0, x, y))


def calibrate_furrow(relief: BackRelief, section: object, *, length_m: float) -> FloatArray:
    """Furrow amplitudes (m) at :data:`FURROW_KNOTS_S` giving the straight-edge depth
    ``furrow_mm × FURROW_PROFILE`` on the rest pose.

    ``section(s, amp_m)`` returns the rest cross-section at level ``s`` with furrow amplitude
    ``amp_m`` as ``(lateral_m, posterior_m)``; the depth is affine in the amplitude up to the
    profile's curvature, so two secant steps are enough.
    """
    target = relief.furrow_mm * 1e-3 * FURROW_PROFILE
    amps = np.empty_like(target)
    for k, s in enumerate(FURROW_KNOTS_S):
        a0, a1 = 0.0, max(target[k], 1e-3)
        d0 = furrow_depth_m(*section(s, a0))  # type: ignore[operator]
        for _ in range(3):
            d1 = furrow_depth_m(*section(s, a1))  # type: ignore[operator]
            if abs(d1 - target[k]) < 1e-6 or d1 == d0:
                break
            a0, a1, d0 = a1, a1 + (target[k] - d1) * (a1 - a0) / (d1 - d0), d1
        amps[k] = a1
    return amps
