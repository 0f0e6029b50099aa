"""The ``anny`` body model for the MoSh-style fit (the capture bodies' own model, see
:mod:`spinemocap.synth.anny_body`).

* **shape**: anny's six phenotype values ``gender, age, muscle, weight, height, proportions``
  (each in 0..1; neutral 0.5, prior σ 0.25). anny's "local changes" are not used (they need a
  second model build).
* **pose**: the fitted joints ``spine05..spine01``, ``neck01``, ``clavicle.L/R``,
  ``upperarm01.L/R`` (axis-angle deltas on the rest pose, anny's frame); every other bone stays
  at rest. Prior: mean 0; σ 0.25 rad per component for the spine, neck and clavicles, 1 rad for
  the upper arms (the neutral body is in A-pose; the arms are free to hang).
* **frame**: Z up, back towards +Y, the subject's left towards +X (metres).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.api import BodyAxes, rotvec_to_matrix_torch

FloatArray = NDArray[np.float64]
PHENOTYPE = ("gender", "age", "muscle", "weight", "height", "proportions")
POSE_BONES = ("spine05", "spine04", "spine03", "spine02", "spine01", "neck01", "clavicle.L", "clavicle.R",
              "upperarm01.L", "upperarm01.R")
_ANCHOR_BONES = {"hip_l": "upperleg01.L", "hip_r": "upperleg01.R", "neck_base": "neck01",
                 "shoulder_l": "upperarm01.L", "shoulder_r": "upperarm01.R",
                 "elbow_l": "lowerarm01.L", "elbow_r": "lowerarm01.R"}


class AnnyBodyModel:
    """anny as a :class:`~spinemocap.compare.body_model.BodyModel` (module docstring)."""

    name = "anny"
    shape_names = PHENOTYPE
    pose_names = POSE_BONES

    def __init__(self) -> None:
        from spinemocap.api import anny_model

        self._model: Any = anny_model()
        self.faces: NDArray[np.int64] = np.asarray(self._model.faces, dtype=np.int64)
        self.axes = BodyAxes(up=np.array([0.0, 0.0, 1.0]), back=np.array([0.0, 1.0, 0.0]),
                             left=np.array([1.0, 0.0, 0.0]))
        self._anchors: dict[str, FloatArray] | None = None

    def neutral_shape(self) -> FloatArray:
        return np.full(len(PHENOTYPE), 0.5)

    def shape_std(self) -> FloatArray:
        return np.full(len(PHENOTYPE), 0.25)

    def pose_prior(self) -> tuple[FloatArray, FloatArray]:
        std = np.full((len(POSE_BONES), 3), 0.25)
        std[[POSE_BONES.index("upperarm01.L"), POSE_BONES.index("upperarm01.R")]] = 1.0
        return np.zeros((len(POSE_BONES), 3)), std

    def anchors(self) -> dict[str, FloatArray]:
        if self._anchors is None:
            import torch

            with torch.no_grad():
                out = self._model(phenotype_kwargs=dict.fromkeys(PHENOTYPE, 0.5))
            heads = out["rest_bone_heads"][0].double().numpy()
            index = {label: i for i, label in enumerate(self._model.bone_labels)}
            self._anchors = {k: np.asarray(heads[index[b]], dtype=float) for k, b in _ANCHOR_BONES.items()}
        return dict(self._anchors)

    def vertices(self, shape: Any, pose: Any) -> Any:
        import torch

        batch = pose.shape[0]
        rot = rotvec_to_matrix_torch(pose)  # (B, P, 3, 3)
        deltas = {}
        for k, bone in enumerate(POSE_BONES):
            m = torch.zeros((batch, 4, 4), dtype=rot.dtype)
            m[:, :3, :3] = rot[:, k]
            m[:, 3, 3] = 1.0
            deltas[bone] = m
        phenotype = {label: shape[i].reshape(1).expand(batch) for i, label in enumerate(PHENOTYPE)}
        out = self._model(pose_parameters=deltas, phenotype_kwargs=phenotype)
        return out["vertices"].to(torch.float64)
