"""Synthetic captures with ground truth (docs/synth.md).

:func:`make_capture` renders a deforming torso with the perforated tape, falling-ball occluders
and a calibrated arc rig into a session folder (``calibration.toml``, ``images/<cam>/`` or
``videos/``) plus ``ground_truth/`` (see :mod:`spinemocap.io.ground_truth`).
"""

from spinemocap.synth.capture import CaptureInfo, make_capture
from spinemocap.synth.colours import SKIN_TONES, TAPE_COLOURS
from spinemocap.synth.motion import MOTIONS
from spinemocap.synth.presets import OCCLUDER_PRESETS, RIG_PRESETS

__all__ = ["MOTIONS", "OCCLUDER_PRESETS", "RIG_PRESETS", "SKIN_TONES", "TAPE_COLOURS", "CaptureInfo",
           "make_capture"]
