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
translation move the root, and the arms hang beside the torso (``arm_raise_rad`` abducts them
from 8°), so they occlude the side views and the scapulae move with them. The body build sets
anny's phenotype (``weight``, ``muscle``); the seed draws gender, height and proportions.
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


def anny_available() -> str | None:
    """``None`` if anny can be imported, else why not."""
    try:
        import anny  # noqa: F401
    except ImportError as exc:
        return f"the anny body model is not installed ({exc}); pip install 'spinemocap[body]'"
    return None


@lru_cache(maxsize=1)
def _model() -> Any:
    reason = anny_available()
    if reason:
        raise UsageError(reason)
    import anny

    return anny.Anny()  # the default MakeHuman topology and rig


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
        m = np.eye(4)
        m[:3, :3] = _rotvec_matrix(rotvec_anny)
        return self._torch.tensor(m[None], dtype=self._torch.float32)

    def _anny_vertices(self, pose: SpinePose | None) -> FloatArray:
        torch = self._torch
        deltas: dict[str, Any] = {}
        raise_rad = 0.0 if pose is None else pose.arm_raise_rad
        for side, sign in (("L", 1.0), ("R", -1.0)):
            deltas[f"upperarm01.{side}"] = self._delta(np.array([0.0, sign * (_ARM_HANG_RAD - raise_rad), 0.0]))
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
