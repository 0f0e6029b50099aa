"""Rig and occluder presets, and the calibrated rig they build.

``paper``: 6 global-shutter cameras, 2448×1600 px, 100 fps, 1 ms exposure, on a 180° arc of
radius 2.5 m behind the subject (the paper's rig); a 12 mm lens on 3.45 µm pixels gives
``f ≈ 3500 px``. ``hd1080`` (1920×1080, ``f = 2745 px``) and ``hd720`` (1280×720, ``f = 1830 px``):
the same field of view across on cheaper cameras, so the holes are 78 % and 52 % as wide.
``small``: the same arc at 612×400 px with a longer lens (``f = 1750 px``) so the holes stay ~7 px
wide, for fast tests. ``half``: the paper's rig at half the resolution (1224×800 px, ``f = 1750 px``,
the same field of view). ``small-fisheye``: 612×400 px fisheye lenses (OpenCV's fisheye model,
``f = 600 px``, ±35° across the diagonal) on a 1.2 m arc, for fisheye tests. The camera count, arc
and frame rate can be overridden per capture.

Every camera gets realistic, slightly different intrinsics (fx/fy within 0.3 %, principal point
within 1 % of the image size) and mild barrel distortion (``k1 ∈ [−0.12, −0.06]``,
``k2 ∈ [0.02, 0.08]``, tangential ≤ 3·10⁻⁴), drawn from the seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import UsageError
from spinemocap.geometry import Camera, Rig
from spinemocap.synth.observe import look_at_camera

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class RigPreset:
    """A camera rig and render-quality preset."""

    name: str
    size_px: tuple[int, int]
    focal_px: float
    n_cams: int = 6
    rate_hz: float = 100.0
    exposure_ms: float = 1.0
    radius_m: float = 2.5
    arc_deg: float = 180.0
    camera_height_m: float = 1.25
    body_rings: int = 160
    body_columns: int = 180
    tape_step_mm: float = 1.0
    noise_dn: float = 1.5
    shot_noise_gain: float = 0.15
    fisheye: bool = False


RIG_PRESETS: dict[str, RigPreset] = {
    "paper": RigPreset("paper", (2448, 1600), 3500.0),
    "hd1080": RigPreset("hd1080", (1920, 1080), 2745.0),
    "hd720": RigPreset("hd720", (1280, 720), 1830.0, body_rings=120, body_columns=150),
    "small": RigPreset("small", (612, 400), 1750.0, body_rings=100, body_columns=120),
    "half": RigPreset("half", (1224, 800), 1750.0),
    "small-fisheye": RigPreset("small-fisheye", (612, 400), 600.0, radius_m=1.2, body_rings=100, body_columns=120,
                               fisheye=True),
}


@dataclass(frozen=True, slots=True)
class OccluderPreset:
    """``count`` falling balls of radius ``radius_m`` and ``rolling`` balls of radius
    ``rolling_radius_m`` rolling down the back (radii ± ``radius_spread``, relative)."""

    name: str
    count: int
    radius_m: float = 0.0037
    radius_spread: float = 0.3
    rolling: int = 0
    rolling_radius_m: float = 0.015
    paper_label: str = ""


OCCLUDER_PRESETS: dict[str, OccluderPreset] = {
    "none": OccluderPreset("none", 0, paper_label="no balls"),
    # tuned (benchmarks/bench_synth.py, docs/benchmarks.md) to the paper's occlusion table
    "moderate": OccluderPreset("moderate", 5000, 0.0037, rolling=8, rolling_radius_m=0.015, paper_label="5000 balls"),
    "heavy": OccluderPreset("heavy", 10000, 0.0037, rolling=18, rolling_radius_m=0.015, paper_label="10000 balls"),
}


def rig_preset(name: str) -> RigPreset:
    if name not in RIG_PRESETS:
        raise UsageError(f"unknown preset {name!r}; choose one of: {', '.join(RIG_PRESETS)}")
    return RIG_PRESETS[name]


def occluder_preset(value: int | str) -> OccluderPreset:
    """A preset by name, or a ball count with the default radius."""
    if isinstance(value, str) and not value.strip().isdigit():
        if value not in OCCLUDER_PRESETS:
            raise UsageError(f"unknown occluder preset {value!r}; choose one of: {', '.join(OCCLUDER_PRESETS)} "
                             "or a ball count")
        return OCCLUDER_PRESETS[value]
    count = int(value)
    if count < 0 or count > 200_000:
        raise UsageError(f"occluder count must be in 0..200000, got {count}")
    base = OCCLUDER_PRESETS["moderate"]
    return OccluderPreset(f"{count} balls", count, base.radius_m, base.radius_spread,
                          rolling=round(count * base.rolling / base.count) if base.count else 0)


def build_rig(preset: RigPreset, target_m: FloatArray, *, seed: int) -> Rig:
    """The preset's calibrated arc rig looking at ``target_m``; intrinsics and distortion vary by seed."""
    rng = np.random.default_rng([seed, 0xCA3])
    w, h = preset.size_px
    target = np.asarray(target_m, dtype=float)
    angles = np.deg2rad(np.linspace(-preset.arc_deg / 2, preset.arc_deg / 2, preset.n_cams))
    cams = []
    for i, ang in enumerate(angles):
        centre = np.array([target[0] + preset.radius_m * np.sin(ang), target[1] - preset.radius_m * np.cos(ang),
                           preset.camera_height_m])
        aim = target + rng.normal(0, 0.01, 3)
        base = look_at_camera(f"cam{i + 1}", centre, aim, size_px=preset.size_px, focal_px=preset.focal_px)
        fx = preset.focal_px * (1 + rng.uniform(-0.003, 0.003))
        fy = fx * (1 + rng.uniform(-0.001, 0.001))
        cx = (w - 1) / 2 + rng.uniform(-0.01, 0.01) * w
        cy = (h - 1) / 2 + rng.uniform(-0.01, 0.01) * h
        dist = np.array([rng.uniform(-0.12, -0.06), rng.uniform(0.02, 0.08),
                         rng.uniform(-3e-4, 3e-4), rng.uniform(-3e-4, 3e-4), 0.0])
        if preset.fisheye:  # cv2.fisheye (k1, k2, k3, k4)
            dist = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.02, 0.02), rng.uniform(-0.005, 0.005),
                             rng.uniform(-0.001, 0.001), 0.0])
        cams.append(Camera(name=base.name, size_px=preset.size_px,
                           matrix=np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]),
                           distortion=dist, rotation_rodrigues=base.rotation_rodrigues,
                           translation_m=base.translation_m, fisheye=preset.fisheye))
    return Rig(tuple(cams))
