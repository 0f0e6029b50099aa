"""Registers the built-in calibration readers."""

from __future__ import annotations

from spinemocap.api import CalibrationReaderPlugin, hookimpl
from spinemocap_calibration.anipose import AniposeTomlReader


@hookimpl
def spinemocap_calibration_readers() -> list[CalibrationReaderPlugin]:
    return [
        CalibrationReaderPlugin(
            name="anipose-toml",
            factory=AniposeTomlReader,
            description="Anipose/aniposelib and Pose2Sim calibration.toml (OpenCV pinhole, k1 k2 p1 p2 [k3])",
            suffixes=(".toml",),
        )
    ]
