"""The body-model contract of the MoSh-style fit (:mod:`spinemocap.compare.mosh_fit`).

A body model is a plugin (kind ``body_model``, hook ``spinemocap_body_models``; built-ins
``anny`` and ``smplx`` in ``plugins/spinemocap_bodymodels``). It maps a shape vector
``(S,)`` and per-frame joint rotations ``(B, P, 3)`` (axis-angle, radians, of the ``P`` fitted
joints in ``pose_names``) to vertices ``(B, V, 3)`` in metres in its own frame, differentiably
in torch. It also tells the fit

* its axes (``up``, ``back``, ``left`` unit vectors of the neutral body in its frame), and the
  neutral skeleton points the marker set is placed from (:data:`ANCHORS`);
* its priors: neutral shape and shape standard deviations; pose mean and standard deviations
  (a Gaussian per component, the fit's pose prior).

The global rotation and translation of each frame are the fit's, not the model's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import UsageError

if TYPE_CHECKING:
    import torch

FloatArray = NDArray[np.float64]
ANCHORS: tuple[str, ...] = ("hip_l", "hip_r", "neck_base", "shoulder_l", "shoulder_r", "elbow_l", "elbow_r")
"""Neutral skeleton points (joint centres) every body model gives: hips, the base of the neck
(the C7 level), shoulders and elbows; ``_l`` is the subject's left."""


@dataclass(frozen=True, slots=True)
class BodyAxes:
    """Unit vectors of the neutral body in the model's frame."""

    up: FloatArray
    back: FloatArray
    left: FloatArray


class BodyModel(Protocol):
    """What :func:`spinemocap.compare.mosh_fit.fit_body` needs (module docstring)."""

    @property
    def name(self) -> str: ...

    @property
    def faces(self) -> NDArray[np.int64]:
        """Triangles (F, 3)."""
        ...

    @property
    def axes(self) -> BodyAxes: ...

    @property
    def shape_names(self) -> tuple[str, ...]: ...

    @property
    def pose_names(self) -> tuple[str, ...]:
        """The fitted joints, three axis-angle components each."""
        ...

    def neutral_shape(self) -> FloatArray:
        """(S,) the shape the fit starts from (and the shape prior's mean)."""
        ...

    def shape_std(self) -> FloatArray:
        """(S,) the shape prior's standard deviations."""
        ...

    def pose_prior(self) -> tuple[FloatArray, FloatArray]:
        """Mean and standard deviation (P, 3) of the pose prior, radians."""
        ...

    def anchors(self) -> dict[str, FloatArray]:
        """The :data:`ANCHORS` of the neutral body, metres, model frame."""
        ...

    def vertices(self, shape: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """Vertices (B, V, 3) float64 for shape (S,) and pose (B, P, 3)."""
        ...


def rotvec_to_matrix_torch(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula, differentiable at zero: (..., 3) → (..., 3, 3)."""
    import torch

    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    small = theta2 < 1e-12
    safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(safe)
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / safe)
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*rotvec.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(k)
    return eye + a * k + b * (k @ k)


def load_body_model(name: str, *, model_path: str | Path | None = None, registry: Any = None) -> BodyModel:
    """The body model ``name`` from the plugin registry (``model_path`` for models that read files).

    Raises :class:`~spinemocap.errors.PluginError` for an unknown or unavailable model and
    :class:`UsageError` when ``--model-path`` is missing or not wanted.
    """
    from spinemocap.plugin.registry import Registry

    record = (registry or Registry.load()).body_models.get(name)
    if record.needs_model_path and model_path is None:
        raise UsageError(f"body model {name!r} reads your model files: give --model-path DIR")
    if not record.needs_model_path and model_path is not None:
        raise UsageError(f"body model {name!r} takes no --model-path")
    model: BodyModel = record.factory(model_path=None if model_path is None else Path(model_path))
    return model
