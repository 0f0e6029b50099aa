"""SMPL-family body models through the ``smplx`` package (``pip install 'spinemocap[smplx]'``),
from the user's own (licensed) model files.

``--model-path`` is a model file or a folder holding one: ``SMPL_NEUTRAL.npz`` / ``.pkl``
(else ``SMPL_MALE``/``SMPL_FEMALE``), ``SMPLH_*``, ``SMPLX_*``. A SMPL ``.npz`` holds
``v_template (V, 3)``, ``shapedirs (V, 3, B)``, ``posedirs (V, 3, 9·(J−1))``,
``J_regressor (J, V)``, ``weights (V, J)``, ``kintree_table (2, J)``, ``f (F, 3)`` and is read
with ``allow_pickle=False`` into smplx's ``SMPL`` class; ``.pkl`` files and SMPL-H / SMPL-X
are loaded by ``smplx.create`` (only the SMPL ``.npz`` path is exercised by the tests: no
licensed files here).

* **shape**: the first ``min(10, B)`` betas (neutral 0, prior σ 1).
* **pose**: SMPL joints ``spine1, spine2, spine3, neck, left/right collar, left/right
  shoulder`` (3, 6, 9, 12, 13, 14, 16, 17); the others stay at 0. Prior: mean 0, σ 0.25 rad,
  1 rad for the shoulders (SMPL's rest pose is a T-pose). Vertices by smplx's linear blend
  skinning (``smplx.lbs.lbs``) with pose blend shapes.
* **frame**: SMPL's: Y up, facing +Z (back towards −Z), the subject's left towards +X.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.api import BodyAxes, InputError

FloatArray = NDArray[np.float64]
POSE_JOINTS = {"spine1": 3, "spine2": 6, "spine3": 9, "neck": 12, "left_collar": 13, "right_collar": 14,
               "left_shoulder": 16, "right_shoulder": 17}
_ANCHOR_JOINTS = {"hip_l": 1, "hip_r": 2, "neck_base": 12, "shoulder_l": 16, "shoulder_r": 17,
                  "elbow_l": 18, "elbow_r": 19}
_FILES = tuple(f"{kind}_{gender}.{ext}" for kind in ("SMPL", "SMPLH", "SMPLX")
               for gender in ("NEUTRAL", "MALE", "FEMALE") for ext in ("npz", "pkl"))
NPZ_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")


def find_model_file(path: str | Path) -> Path:
    """The model file at ``path`` (a file, or the first of :data:`_FILES` in a folder)."""
    p = Path(path)
    if p.is_file():
        return p
    if p.is_dir():
        for name in _FILES:
            if (p / name).is_file():
                return p / name
        raise InputError(f"{p}: no SMPL-family model file (SMPL_NEUTRAL.npz, SMPLX_NEUTRAL.npz, …) in this folder")
    raise InputError(f"{p}: no such model file or folder")


class SmplxBodyModel:
    """A SMPL-family model as a :class:`~spinemocap.compare.body_model.BodyModel` (module docstring)."""

    name = "smplx"
    pose_names = tuple(POSE_JOINTS)

    def __init__(self, layer: Any, source: Path) -> None:
        self._layer = layer
        self.source = source
        self.faces: NDArray[np.int64] = np.asarray(layer.faces, dtype=np.int64)
        self.n_betas = int(layer.num_betas)
        self.shape_names = tuple(f"beta{i}" for i in range(self.n_betas))
        self.n_joints = int(layer.J_regressor.shape[0])
        self.axes = BodyAxes(up=np.array([0.0, 1.0, 0.0]), back=np.array([0.0, 0.0, -1.0]),
                             left=np.array([1.0, 0.0, 0.0]))

    @classmethod
    def load(cls, path: str | Path) -> SmplxBodyModel:
        import smplx
        import torch

        file = find_model_file(path)
        kind = file.name.split("_")[0].lower() if "_" in file.name else "smpl"
        quiet = io.StringIO()  # smplx prints notes on stdout
        try:
            with contextlib.redirect_stdout(quiet):
                if file.suffix == ".npz" and kind not in ("smplh", "smplx"):
                    with np.load(file, allow_pickle=False) as data:
                        missing = [k for k in NPZ_KEYS if k not in data.files]
                        if missing:
                            raise InputError(f"{file}: not a SMPL model file (missing {', '.join(missing)})")
                        arrays = {k: np.asarray(data[k]) for k in NPZ_KEYS}
                    if arrays["J_regressor"].shape[0] != 24:
                        raise InputError(f"{file}: a SMPL .npz has 24 joints, this one "
                                         f"{arrays['J_regressor'].shape[0]}")
                    layer = smplx.SMPL(str(file), data_struct=smplx.utils.Struct(**arrays), dtype=torch.float64,
                                       num_betas=min(10, arrays["shapedirs"].shape[-1]))
                else:
                    layer = smplx.create(str(file), model_type=kind, dtype=torch.float64, ext=file.suffix[1:],
                                         use_pca=False)
        except InputError:
            raise
        except (OSError, ValueError, KeyError, AssertionError, RuntimeError) as exc:
            raise InputError(f"{file}: cannot load the body model: {' '.join(str(exc).split())}") from None
        return cls(layer, file)

    def neutral_shape(self) -> FloatArray:
        return np.zeros(self.n_betas)

    def shape_std(self) -> FloatArray:
        return np.ones(self.n_betas)

    def pose_prior(self) -> tuple[FloatArray, FloatArray]:
        std = np.full((len(POSE_JOINTS), 3), 0.25)
        std[[self.pose_names.index("left_shoulder"), self.pose_names.index("right_shoulder")]] = 1.0
        return np.zeros((len(POSE_JOINTS), 3)), std

    def anchors(self) -> dict[str, FloatArray]:
        import torch

        with torch.no_grad():
            joints = (self._layer.J_regressor @ self._layer.v_template).double().numpy()
        return {k: np.asarray(joints[j], dtype=float) for k, j in _ANCHOR_JOINTS.items()}

    def vertices(self, shape: Any, pose: Any) -> Any:
        import torch
        from smplx.lbs import lbs

        layer = self._layer
        batch = pose.shape[0]
        full = torch.zeros((batch, self.n_joints, 3), dtype=torch.float64)
        full = full.index_copy(1, torch.tensor(list(POSE_JOINTS.values())), pose.to(torch.float64))
        betas = shape.to(torch.float64).reshape(1, -1).expand(batch, -1)
        vertices, _ = lbs(betas, full.reshape(batch, -1), layer.v_template, layer.shapedirs, layer.posedirs,
                          layer.J_regressor, layer.parents, layer.lbs_weights, pose2rot=True)
        return vertices
