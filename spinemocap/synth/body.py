"""A smooth, closed, deforming torso surface with material coordinates.

The torso is a generalised cylinder around a body axis ``c(s)``, ``s ∈ [0, 1]`` from the
pelvis (bottom) to the shoulders (top). Its cross-section at ``s`` lies in the plane spanned by
the local lateral axis ``e_x(s)`` and posterior axis ``e_b(s)``, with a rounded-box profile

    S(s, a) = c(s) + w(s) g(a) sin(a) e_x(s) + d(s) g(a) cos(a) e_b(s),
    g(a) = ((1 − β)(sin²a + cos²a)² + β (sin⁴a + cos⁴a))^(−1/4),

so ``a = 0`` is the back's midline (facing the cameras, −Y at rest) and ``a = ±π/2`` the flanks.
The local frame is ``R(s) = R_pelvis · Rz(τ(s)) · Ry(ψ(s)) · Rx(−φ(s))`` with cumulative flexion
``φ`` (forward positive), lateral bending ``ψ`` (to the subject's right, +X, positive) and axial
twist ``τ`` (about +Z); the axis integrates the frame's up vector,
``c(s) = c_pelvis + L ∫₀ˢ R(σ) e_z dσ``. The axis is inextensible; the skin stretches because
the back lies ``d(s)`` behind the axis (bending by ``κ`` stretches it by ``1 + κ d``) and
because the pose scales the cross-section widths (``stretch_across``).

The back may carry a relief (:mod:`spinemocap.synth.relief`: spinal furrow, paraspinal
muscles, scapulae, iliac crests, skin folds): a displacement ``h(s, x)`` along the profile's
outward normal in the cross-section plane, ``x = w(s) g(a) sin(a)`` the lateral offset, faded
out towards the flanks (``cos a`` from 0.35 to 0) so the front stays smooth.

``(s, a)`` are *material coordinates*: a skin point keeps them for the whole sequence, so mesh
vertex ids and the tape's attachment are consistent over time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline, PchipInterpolator

from spinemocap.synth.relief import FURROW_KNOTS_S, BackRelief, calibrate_furrow, relief_m

FloatArray = NDArray[np.float64]

_KNOTS_S = np.array([0.0, 0.15, 0.35, 0.55, 0.75, 0.9, 1.0])
#: body builds: (width, depth) factors of the cross-section, slim to obese
BUILDS: dict[str, tuple[float, float]] = {"slim": (0.88, 0.82), "average": (1.0, 1.0),
                                          "broad": (1.1, 1.1), "obese": (1.22, 1.45)}


@dataclass(frozen=True, slots=True, eq=False)
class BodyShape:
    """Body proportions (vary with the seed).

    Parameters
    ----------
    length_m : float
        Axis length from the bottom ring to the top ring.
    base_height_m : float
        Height of the bottom ring's axis point above the floor (z).
    half_width_m, half_depth_m : (7,) ndarray
        Cross-section half-width (lateral) and half-depth at the knots ``s = 0, .15, .35, .55,
        .75, .9, 1``.
    boxiness : float
        ``β`` of the cross-section profile (0 ellipse … 1 rounded square).
    lordosis_rad : float
        Amplitude of the rest sagittal curve ``φ_rest(s) = lordosis·(s² − 0.8 s) + 0.12``.
    relief : BackRelief
        Furrow, muscles and bones on the back (default: none, the smooth torso).
    """

    length_m: float
    base_height_m: float
    half_width_m: FloatArray
    half_depth_m: FloatArray
    boxiness: float
    lordosis_rad: float
    relief: BackRelief = field(default_factory=BackRelief)
    _width: PchipInterpolator = field(init=False, repr=False)
    _depth: PchipInterpolator = field(init=False, repr=False)
    _furrow: PchipInterpolator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_width", PchipInterpolator(_KNOTS_S, np.asarray(self.half_width_m, float)))
        object.__setattr__(self, "_depth", PchipInterpolator(_KNOTS_S, np.asarray(self.half_depth_m, float)))
        amps = np.zeros_like(FURROW_KNOTS_S)
        object.__setattr__(self, "_furrow", PchipInterpolator(FURROW_KNOTS_S, amps))
        if self.relief.any:
            amps = calibrate_furrow(self.relief, self.rest_section, length_m=self.length_m)
            object.__setattr__(self, "_furrow", PchipInterpolator(FURROW_KNOTS_S, amps))

    @classmethod
    def from_seed(cls, seed: int, *, build: str = "average", relief: BackRelief = BackRelief()) -> BodyShape:
        """Proportions drawn from ``seed``; ``build`` scales widths and depths (see :data:`BUILDS`)."""
        if build not in BUILDS:
            raise ValueError(f"unknown body build {build!r}; choose one of: {', '.join(BUILDS)}")
        rng = np.random.default_rng([seed, 0xB0D7])
        scale = rng.uniform(0.92, 1.08)
        wide, deep = BUILDS[build]
        width = np.array([0.165, 0.160, 0.135, 0.150, 0.170, 0.185, 0.150]) * scale * rng.uniform(0.93, 1.07, 7)
        depth = np.array([0.110, 0.105, 0.095, 0.105, 0.115, 0.110, 0.090]) * scale * rng.uniform(0.93, 1.07, 7)
        return cls(length_m=0.60 * scale, base_height_m=0.92 + rng.uniform(-0.03, 0.03),
                   half_width_m=width * wide, half_depth_m=depth * deep, boxiness=rng.uniform(0.35, 0.6),
                   lordosis_rad=rng.uniform(0.8, 1.2), relief=relief)

    def furrow_amplitude(self, s: FloatArray) -> FloatArray:
        """Calibrated furrow amplitude (m) at levels ``s`` (zero without relief)."""
        return np.asarray(self._furrow(np.clip(s, 0, 1)), dtype=float)

    def profile(self, s: FloatArray, a: FloatArray, *, stretch: float = 1.0, flexion_rad: float = 0.0,
                lateral_rad: float = 0.0, arm_raise_rad: float = 0.0,
                furrow_amp_m: FloatArray | None = None,
                arms: tuple[tuple[float, float], tuple[float, float]] | None = None) -> FloatArray:
        """Cross-section points in the local frame (..., 2): lateral ``x`` and ``y`` (−posterior)."""
        s, a = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(a, dtype=float))
        width = self.half_width(s) * stretch
        depth = self.half_depth(s)
        sa, ca = np.sin(a), np.cos(a)
        beta = self.boxiness
        g = ((1 - beta) + beta * (sa**4 + ca**4)) ** -0.25
        x, y = width * g * sa, -depth * g * ca
        if not self.relief.any:
            return np.stack([x, y], axis=-1)
        # outward normal of the base profile in the section plane, by a central difference in a
        step = 1e-4
        sp, cp, sm, cm = np.sin(a + step), np.cos(a + step), np.sin(a - step), np.cos(a - step)
        gp = ((1 - beta) + beta * (sp**4 + cp**4)) ** -0.25
        gm = ((1 - beta) + beta * (sm**4 + cm**4)) ** -0.25
        tx, ty = width * (gp * sp - gm * sm), -depth * (gp * cp - gm * cm)
        norm = np.hypot(tx, ty)
        amp = self.furrow_amplitude(s) if furrow_amp_m is None else furrow_amp_m
        h = relief_m(self.relief, amp, s, x, length_m=self.length_m, flexion_rad=flexion_rad,
                     lateral_rad=lateral_rad, arm_raise_rad=arm_raise_rad, arms=arms)
        h = h * np.clip(ca / 0.35, 0.0, 1.0)
        return np.stack([x + h * ty / norm, y - h * tx / norm], axis=-1)

    def rest_section(self, s: float, furrow_amp_m: float) -> tuple[FloatArray, FloatArray]:
        """Rest cross-section near the midline at level ``s`` as (lateral_m, posterior_m) (N,)."""
        a = np.linspace(-0.9, 0.9, 3601)
        xy = self.profile(np.full_like(a, s), a, furrow_amp_m=np.full_like(a, furrow_amp_m))
        return xy[:, 0], -xy[:, 1]

    def half_width(self, s: FloatArray) -> FloatArray:
        return np.asarray(self._width(np.clip(s, 0, 1)), dtype=float)

    def half_depth(self, s: FloatArray) -> FloatArray:
        return np.asarray(self._depth(np.clip(s, 0, 1)), dtype=float)

    def rest_flexion(self, s: FloatArray) -> FloatArray:
        return self.lordosis_rad * (s * s - 0.8 * s) + 0.12


@dataclass(frozen=True, slots=True)
class SpinePose:
    """The pose of one frame. Angles in radians, totals over the whole axis.

    ``pelvis_m`` is the bottom axis point; ``pelvis_rotvec`` a rotation vector of the pelvis.
    ``flexion_rad`` (forward +), ``lateral_rad`` (to +X), ``twist_rad`` (about +Z) are spread
    along the axis by fixed weights (flexion mostly lumbar and thoracic, twist growing upwards).
    ``stretch_across`` scales the cross-section width (skin stretch across the back).

    The arms, relative to the thorax, per side ``(left, right)`` (the subject's left is −X):
    ``arm_elevation_rad`` of the upper arm from hanging (negative: behind the body), in the plane
    ``arm_plane_rad`` (0 = to the side (abduction), π/2 = forwards (flexion), π = across the
    chest); ``elbow_flexion_rad`` beyond the body's rest bend; ``arm_raise_rad`` adds the same
    elevation to both arms. Bodies with arms (anny) pose them, the shoulder girdle following
    (:mod:`spinemocap.synth.anny_body`); on a procedural back with relief the scapulae move with
    them (:func:`spinemocap.synth.relief.relief_m`).
    """

    pelvis_m: tuple[float, float, float]
    pelvis_rotvec: tuple[float, float, float]
    flexion_rad: float
    lateral_rad: float
    twist_rad: float
    stretch_across: float = 1.0
    arm_raise_rad: float = 0.0
    arm_elevation_rad: tuple[float, float] = (0.0, 0.0)
    arm_plane_rad: tuple[float, float] = (0.0, 0.0)
    elbow_flexion_rad: tuple[float, float] = (0.0, 0.0)

    def arm(self, side: int) -> tuple[float, float]:
        """``(elevation, plane)`` of arm ``side`` (0 left, 1 right), ``arm_raise_rad`` included."""
        return self.arm_raise_rad + self.arm_elevation_rad[side], self.arm_plane_rad[side]


def _rot_x(a: FloatArray) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rot_y(a: FloatArray) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rot_z(a: FloatArray) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def rotvec_to_matrix(rotvec: FloatArray) -> FloatArray:
    """Rodrigues' formula for one rotation vector (3,) → (3, 3)."""
    v = np.asarray(rotvec, dtype=float)
    theta = float(np.linalg.norm(v))
    if theta < 1e-12:
        return np.eye(3)
    k = v / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def _weight_cumulative(s: FloatArray, density: FloatArray, grid: FloatArray) -> FloatArray:
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(grid))])
    return np.interp(s, grid, cum / cum[-1])


_GRID = np.linspace(0.0, 1.0, 1025)
_FLEX_W = 0.6 + np.sin(np.pi * _GRID) ** 2          # lumbar and thoracic
_TWIST_W = 0.2 + _GRID                               # more twist higher up
_LAT_W = np.ones_like(_GRID)


class BackSurface:
    """The body surface of one frame: ``points(s, a)`` and ``normals(s, a)`` for any arrays.

    Built once per frame from a :class:`BodyShape` and a :class:`SpinePose`; the axis is
    integrated on a fine grid (1025 samples) and interpolated with a cubic spline.
    """

    def __init__(self, shape: BodyShape, pose: SpinePose) -> None:
        self.shape = shape
        self.pose = pose
        self._pelvis_rot = rotvec_to_matrix(np.asarray(pose.pelvis_rotvec))
        frames = self.frames(_GRID)  # (G, 3, 3)
        up = frames[:, :, 2]
        steps = 0.5 * (up[1:] + up[:-1]) * np.diff(_GRID)[:, None] * shape.length_m
        axis = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)]) + np.asarray(pose.pelvis_m)
        self._axis = CubicSpline(_GRID, axis, axis=0)

    def frames(self, s: FloatArray) -> FloatArray:
        """Local frames ``R(s)`` (..., 3, 3); columns lateral (+X at rest), posterior-free y, up."""
        s = np.asarray(s, dtype=float)
        p = self.pose
        phi = self.shape.rest_flexion(s) + p.flexion_rad * _weight_cumulative(s, _FLEX_W, _GRID)
        psi = p.lateral_rad * _weight_cumulative(s, _LAT_W, _GRID)
        tau = p.twist_rad * _weight_cumulative(s, _TWIST_W, _GRID)
        local = _rot_z(tau) @ _rot_y(psi) @ _rot_x(-phi)
        return np.asarray(self._pelvis_rot @ local)

    #: the material ``a`` range of the surface (the whole ring)
    a_limit = float(np.pi)

    @property
    def length_m(self) -> float:
        return self.shape.length_m

    def axis(self, s: FloatArray) -> FloatArray:
        return np.asarray(self._axis(np.clip(s, 0, 1)), dtype=float)

    def points(self, s: FloatArray, a: FloatArray) -> FloatArray:
        """Surface points ``S(s, a)``, broadcast shapes ``(...)`` → ``(..., 3)`` metres."""
        s, a = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(a, dtype=float))
        # everything but the profile depends on s only: evaluate it once per distinct level
        s_u, inv = np.unique(s.ravel(), return_inverse=True)
        frames = self.frames(s_u)[inv].reshape(*s.shape, 3, 3)
        axis = self.axis(s_u)[inv].reshape(*s.shape, 3)
        p = self.pose
        # posterior direction is local −y (the back faces −Y at rest)
        xy = self.shape.profile(s, a, stretch=p.stretch_across, flexion_rad=p.flexion_rad,
                                lateral_rad=p.lateral_rad, arms=(p.arm(0), p.arm(1)))
        local = np.concatenate([xy, np.zeros((*s.shape, 1))], axis=-1)
        return axis + np.einsum("...ij,...j->...i", frames, local)

    def normals(self, s: FloatArray, a: FloatArray, *, step: float = 1e-4) -> FloatArray:
        """Outward unit normals ``∂S/∂a × ∂S/∂s`` by central differences, ``(..., 3)``."""
        s, a = np.broadcast_arrays(np.asarray(s, dtype=float), np.asarray(a, dtype=float))
        ds = self.points(s + step, a) - self.points(s - step, a)
        da = self.points(s, a + step) - self.points(s, a - step)
        n = np.cross(da, ds)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)


@dataclass(frozen=True, slots=True, eq=False)
class TorsoMesh:
    """Topology of the torso mesh: rings × columns of material coordinates plus two cap centres.

    ``s`` and ``a`` (V,) are the vertices' material coordinates (caps: ``a`` = NaN);
    ``faces`` (F, 3) int32, counter-clockwise seen from outside.
    """

    s: FloatArray
    a: FloatArray
    faces: NDArray[np.int32]
    n_rings: int
    n_columns: int

    @classmethod
    def build(cls, n_rings: int, n_columns: int) -> TorsoMesh:
        ring_s = np.linspace(0.0, 1.0, n_rings)
        col_a = -np.pi + 2 * np.pi * np.arange(n_columns) / n_columns
        s = np.repeat(ring_s, n_columns)
        a = np.tile(col_a, n_rings)
        idx = np.arange(n_rings * n_columns).reshape(n_rings, n_columns)
        nxt = np.roll(idx, -1, axis=1)
        lo, lo_n, hi, hi_n = idx[:-1], nxt[:-1], idx[1:], nxt[1:]
        quads = np.concatenate([np.stack([lo, lo_n, hi], -1).reshape(-1, 3),
                                np.stack([lo_n, hi_n, hi], -1).reshape(-1, 3)])
        bottom, top = n_rings * n_columns, n_rings * n_columns + 1
        cap_lo = np.stack([np.full(n_columns, bottom), nxt[0], idx[0]], -1)
        cap_hi = np.stack([np.full(n_columns, top), idx[-1], nxt[-1]], -1)
        faces = np.concatenate([quads, cap_lo, cap_hi]).astype(np.int32)
        s = np.concatenate([s, [0.0, 1.0]])
        a = np.concatenate([a, [np.nan, np.nan]])
        return cls(s=s, a=a, faces=faces, n_rings=n_rings, n_columns=n_columns)

    @property
    def n_vertices(self) -> int:
        return len(self.s)

    def evaluate(self, surface: BackSurface) -> tuple[FloatArray, FloatArray]:
        """Vertex positions and normals (V, 3) of this frame."""
        ring = slice(0, self.n_rings * self.n_columns)
        pts = np.empty((self.n_vertices, 3))
        nrm = np.empty((self.n_vertices, 3))
        pts[ring] = surface.points(self.s[ring], self.a[ring])
        nrm[ring] = surface.normals(self.s[ring], self.a[ring])
        ends = np.array([0.0, 1.0])
        pts[-2:] = surface.axis(ends)
        up = surface.frames(ends)[:, :, 2]
        nrm[-2:] = np.stack([-up[0], up[1]])
        return pts, nrm
