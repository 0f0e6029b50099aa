"""Registers the built-in body models ``anny`` and ``smplx``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from spinemocap.api import BodyModelPlugin, hookimpl


def _anny(model_path: Path | None = None) -> Any:
    from spinemocap_bodymodels.anny_model import AnnyBodyModel

    return AnnyBodyModel()


def _smplx(model_path: Path | None = None) -> Any:
    from spinemocap_bodymodels.smplx_model import SmplxBodyModel

    if model_path is None:
        raise ValueError("the smplx body model needs a model path")
    return SmplxBodyModel.load(model_path)


@hookimpl
def spinemocap_body_models() -> list[BodyModelPlugin]:
    return [
        BodyModelPlugin(
            name="anny",
            factory=_anny,
            requires=("torch", "anny"),
            description="anny (NAVER Labs, Apache-2.0; MakeHuman topology, 13,718 vertices): 6 phenotype "
                        "values, spine/neck/clavicle/shoulder rotations (default)",
        ),
        BodyModelPlugin(
            name="smplx",
            factory=_smplx,
            requires=("torch", "smplx"),
            needs_model_path=True,
            description="SMPL / SMPL-H / SMPL-X through the smplx package, from your licensed model files "
                        "(--model-path DIR or FILE): betas, spine/neck/collar/shoulder rotations",
        ),
    ]
