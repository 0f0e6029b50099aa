"""The ``anipose-toml`` calibration reader: Anipose/aniposelib and Pose2Sim ``calibration.toml``."""

from __future__ import annotations

from pathlib import Path

from spinemocap.api import Rig, read_anipose_toml


class AniposeTomlReader:
    """The ``anipose-toml`` calibration reader (parsing: :mod:`spinemocap.io.anipose_toml`)."""

    def read(self, path: Path, *, translation_unit: str = "m") -> Rig:
        return read_anipose_toml(path, translation_unit=translation_unit)
