"""Registers the built-in detectors: tape detectors ``classical`` and ``maskrcnn``, dot detector ``centroid``."""

from __future__ import annotations

from typing import Any

from spinemocap.api import DotDetectorPlugin, TapeDetectorPlugin, hookimpl


def _classical(**options: Any) -> Any:
    from spinemocap_detectors.classical import ClassicalTapeDetector

    return ClassicalTapeDetector(**options)


def _maskrcnn(**options: Any) -> Any:
    # torch is imported here, when the detector is built, never at plugin registration
    from spinemocap_detectors.maskrcnn.detector import MaskRcnnTapeDetector

    return MaskRcnnTapeDetector(**options)


def _centroid(**options: Any) -> Any:
    from spinemocap_detectors.dots import CentroidDotDetector

    return CentroidDotDetector(**options)


@hookimpl
def spinemocap_tape_detectors() -> list[TapeDetectorPlugin]:
    return [
        TapeDetectorPlugin(
            name="classical",
            factory=_classical,
            description="colour segmentation at reduced resolution, refined at full resolution (CPU, "
                        "default); options: weights (colour model from 'detector train'), scale, min_holes",
        ),
        TapeDetectorPlugin(
            name="maskrcnn",
            factory=_maskrcnn,
            description="torchvision Mask R-CNN (MobileNetV3-FPN by default) from a local weights file "
                        "(spinemocap detector train); options: weights, device, threads, refine (colour|edges|none)",
            requires=("torch", "torchvision"),
        ),
    ]


@hookimpl
def spinemocap_dot_detectors() -> list[DotDetectorPlugin]:
    return [
        DotDetectorPlugin(
            name="centroid",
            factory=_centroid,
            description="coverage-weighted centroids of the holes inside the mask, ellipse fits for "
                        "partly hidden ones, scored; options: min_score, min_arc, split",
        )
    ]
