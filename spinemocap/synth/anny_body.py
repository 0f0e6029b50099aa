"""The ``anny`` parametric body model (NAVER Labs, Apache-2.0 code, CC0 MakeHuman data) as a
capture body.

Only anny's default MakeHuman topology is used (13,718 vertices), never its ``smpl``/``smplx``
topologies (non-commercial data). The model is built once per process; anny caches the build
in ``$ANNY_CACHE_DIR`` (about 0.8 GB, a few minutes the first time) and warp its kernels in
``$WARP_CACHE_PATH``.

Posing. anny is Z up with its back towards +Y and its left side towards +X; the capture world
has the back towards −Y, so vertices are turned by 180° about Z. A :class:`SpinePose` is spread
evenly over the five spine bones ``spine05..spine01`` (flexion about the lateral axis, lateral
bending about the antero-posterior axis, twist about the vertical), the pelvis rotation and
translation move the root, and the arms hang beside the torso (about 8° of abduction from
anny's A-pose), so they occlude the side views.

The arms follow the pose's ``arm_elevation_rad`` / ``arm_plane_rad`` / ``elbow_flexion_rad``
(relative to the thorax; see :class:`~spinemocap.synth.body.SpinePose`). The upper arm's
direction is ``cos e · down + sin e · (cos p · out + sin p · forwards)`` in the frame of the
hanging arm; the shoulder girdle (``clavicle``, which carries the skin over the scapula) takes
part of it as a scapulohumeral rhythm: it elevates by ``0.25·(e − 30°)`` above 30° of elevation
and protracts by ``0.25 · sin e · sin p`` (retracts when the arm swings back), and the
``upperarm01`` bone turns the rest of the way (the smallest rotation onto the target direction).
The elbow bends ``lowerarm01`` about the axis normal to the rest upper arm and forearm. anny's
bone deltas act in axes aligned with the rest pose's, so each child's delta is expressed in its
parent's posed frame.

The body build sets anny's phenotype (``weight``, ``muscle``); the seed draws gender, height
and proportions.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import UsageError
from spinemocap.synth.bodies import RefinedMesh
from spinemocap.synth.body import BodyShape, SpinePose
from spinemocap.synth.tape import BodySurface

FloatArray = NDArray[np.float64]
SPINE_BONES = ("spine05", "spine04", "spine03", "spine02", "spine01")
#: phenotype (weight, muscle) per body build
BUILD_PHENOTYPE = {"slim": (0.15, 0.45), "average": (0.5, 0.5), "broad": (0.6, 0.85), "obese": (1.0, 0.3)}
_TURN = np.diag([-1.0, -1.0, 1.0])  # capture world ↔ anny frame (180° about Z)
_ARM_HANG_RAD = 0.62                # from anny's A-pose down to about 8° of abduction
_GIRDLE_START_RAD = np.deg2rad(30.0)  # arm elevation where the scapula starts to rotate
_GIRDLE_ELEVATION = 0.25              # girdle elevation per radian of arm elevation above that
_GIRDLE_PROTRACTION_RAD = 0.25        # girdle protraction at full forward reach


def _rotation_between(a: FloatArray, b: FloatArray) -> FloatArray:
    """The smallest rotation (3, 3) turning direction ``a`` onto direction ``b``."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    sin, cos = float(np.linalg.norm(axis)), float(np.dot(a, b))
    if sin < 1e-9:
        if cos > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return _rotvec_matrix(np.pi * perp / np.linalg.norm(perp))
    return _rotvec_matrix(axis / sin * np.arctan2(sin, cos))


def anny_available() -> str | None:
    """``None`` if anny can be imported, else why not."""
    try:
        import anny  # noqa: F401
    except ImportError as exc:
        return f"the anny body model is not installed ({exc}); pip install 'spinemocap[body]'"
    return None


def import_before_rendering() -> None:
    """Import anny (and torch's triton) now if it is installed: loaded after Mesa's LLVM (any
    OpenGL render in the process) it crashes the process, so a program that renders other
    captures before an anny one calls this first."""
    if anny_available() is None:
        import anny  # noqa: F401


@lru_cache(maxsize=1)
def _model() -> Any:
    reason = anny_available()
    if reason:
        raise UsageError(reason)
    import anny

    return anny.Anny()  # the default MakeHuman topology and rig


def anny_model() -> Any:
    """The process's shared ``anny.Anny()`` model (built once; UsageError when anny is missing)."""
    return _model()


def _rotvec_matrix(rotvec: FloatArray) -> FloatArray:
    from spinemocap.synth.body import rotvec_to_matrix

    return rotvec_to_matrix(np.asarray(rotvec, dtype=float))


class AnnyBody:
    """An anny body posed from :class:`SpinePose` values (see the module docstring)."""

    name = "anny"

    def __init__(self, phenotype: dict[str, float], *, levels: int) -> None:
        import torch

        self._torch = torch
        self.phenotype = phenotype
        model = _model()
        self._labels = list(model.bone_labels)
        self._arm_dirs: dict[str, tuple[FloatArray, FloatArray]] | None = None
        rest = self._anny_vertices(None)
        self._floor_m = -float(rest[:, 2].min())
        world = self._to_world(rest, np.zeros(3))
        h = float(world[:, 2].max())
        base = BodyShape.from_seed(0)
        self.shape = BodyShape(length_m=0.35 * h, base_height_m=0.52 * h, half_width_m=base.half_width_m,
                               half_depth_m=base.half_depth_m, boxiness=base.boxiness, lordosis_rad=base.lordosis_rad)
        self._mesh = RefinedMesh(np.asarray(model.faces), world, levels=levels, shape=self.shape)
        self.faces = self._mesh.faces
        self.material_sa = self._mesh.material_sa

    @classmethod
    def create(cls, *, seed: int, build: str = "average", levels: int = 2) -> AnnyBody:
        if build not in BUILD_PHENOTYPE:
            raise UsageError(f"unknown body build {build!r}; choose one of: {', '.join(BUILD_PHENOTYPE)}")
        rng = np.random.default_rng([seed, 0xA22E])
        weight, muscle = BUILD_PHENOTYPE[build]
        phenotype = {"gender": float(rng.uniform(0.0, 1.0)), "age": float(rng.uniform(0.45, 0.6)),
                     "height": float(rng.uniform(0.35, 0.65)), "proportions": float(rng.uniform(0.4, 0.6)),
                     "weight": weight, "muscle": muscle}
        return cls(phenotype, levels=levels)

    @property
    def n_vertices(self) -> int:
        return self._mesh.n_vertices

    def _delta(self, rotvec_anny: FloatArray) -> Any:
        return self._delta_matrix(_rotvec_matrix(rotvec_anny))

    def _delta_matrix(self, rotation: FloatArray) -> Any:
        m = np.eye(4)
        m[:3, :3] = rotation
        return self._torch.tensor(m[None], dtype=self._torch.float32)

    def _rest_arms(self) -> dict[str, tuple[FloatArray, FloatArray]]:
        """Per side (anny's ``L``/``R``): rest upper-arm and forearm directions (anny frame)."""
        if self._arm_dirs is None:
            torch = self._torch
            with torch.no_grad():
                heads = _model()(pose_parameters={"root": self._delta(np.zeros(3))},
                                 phenotype_kwargs=self.phenotype)["rest_bone_heads"][0].double().numpy()
            idx = {name: i for i, name in enumerate(self._labels)}
            self._arm_dirs = {side: (heads[idx[f"lowerarm01.{side}"]] - heads[idx[f"upperarm01.{side}"]],
                                     heads[idx[f"wrist.{side}"]] - heads[idx[f"lowerarm01.{side}"]])
                              for side in ("L", "R")}
        return self._arm_dirs

    def _arm_deltas(self, pose: SpinePose | None) -> dict[str, Any]:
        """Deltas of ``clavicle``, ``upperarm01`` and ``lowerarm01`` on both sides (module docstring)."""
        deltas: dict[str, Any] = {}
        for k, (side, sign) in enumerate((("L", 1.0), ("R", -1.0))):  # anny: the left side is +x
            elevation, plane = (0.0, 0.0) if pose is None else pose.arm(k)
            elbow = 0.0 if pose is None else pose.elbow_flexion_rad[k]
            hang = _rotvec_matrix(np.array([0.0, sign * _ARM_HANG_RAD, 0.0]))
            upper, fore = self._rest_arms()[side]
            h0 = hang @ upper
            h0 /= np.linalg.norm(h0)
            # target direction in the hanging arm's frame (down −z, out ±x, forwards −y)
            ideal = np.array([sign * np.sin(elevation) * np.cos(plane), -np.sin(elevation) * np.sin(plane),
                              -np.cos(elevation)])
            target = _rotation_between(np.array([0.0, 0.0, -1.0]), h0) @ ideal
            girdle_up = _GIRDLE_ELEVATION * max(elevation - _GIRDLE_START_RAD, 0.0)
            girdle_fwd = _GIRDLE_PROTRACTION_RAD * np.sin(elevation) * np.sin(plane)
            girdle = _rotvec_matrix(np.array([0.0, -sign * girdle_up, 0.0])) \
                @ _rotvec_matrix(np.array([0.0, 0.0, -sign * girdle_fwd]))
            deltas[f"clavicle.{side}"] = self._delta_matrix(girdle)
            deltas[f"upperarm01.{side}"] = self._delta_matrix(_rotation_between(h0, girdle.T @ target) @ hang)
            if elbow:
                axis = np.cross(upper, fore)
                deltas[f"lowerarm01.{side}"] = self._delta(axis / np.linalg.norm(axis) * elbow)
        return deltas

    def _anny_vertices(self, pose: SpinePose | None) -> FloatArray:
        torch = self._torch
        deltas = self._arm_deltas(pose)
        if pose is not None:
            n = len(SPINE_BONES)
            # capture → anny: flexion about +x, lateral (to the subject's right, anny −x) about −y
            step = np.array([pose.flexion_rad, -pose.lateral_rad, pose.twist_rad]) / n
            for bone in SPINE_BONES:
                deltas[bone] = self._delta(step)
            deltas["root"] = self._delta(_TURN @ np.asarray(pose.pelvis_rotvec, dtype=float))
        with torch.no_grad():
            out = _model()(pose_parameters=deltas, phenotype_kwargs=self.phenotype)
        return np.asarray(out["vertices"][0].double().numpy())

    def _to_world(self, anny_vertices: FloatArray, offset_m: FloatArray) -> FloatArray:
        v = anny_vertices @ _TURN.T
        v[:, 2] += self._floor_m
        return v + offset_m

    def rest_surface(self) -> BodySurface:
        return self._mesh.rest_surface()

    def frame(self, pose: SpinePose, t_s: float) -> tuple[BodySurface, FloatArray, FloatArray]:
        offset = np.asarray(pose.pelvis_m, dtype=float) - np.array([0.0, 0.0, self.shape.base_height_m])
        return self._mesh.refine(self._to_world(self._anny_vertices(pose), offset))
