"""Synthetic spine trials with known intervertebral angles (for tests and the IK benchmark).

A tape lies on a lordotic back (an arc of radius ``lordosis_radius_m`` in the sagittal plane); the
generated spine model under it (:mod:`spinemocap.export.opensim.spine_geometry`) — optionally with other
segment proportions and skin depth than the exporter will assume — is driven through known angles,
and OpenSim's forward kinematics gives the marker positions. Noise, missing dots and inferred dots
are added to make :class:`~spinemocap.types.Trajectories` in a Z-up world.

Motion per joint ``k`` (deg): ``FE = A_FE · ρ_k · sin(2π f_FE t + φ_k)`` with ``ρ_k`` the joint's
range of motion over the mean range of the trial's joints, likewise LB and AR with their own
frequencies; ``φ_k`` small per-level phase shifts. All angles are 0 at ``t = 0`` when
``start_at_zero`` (frame 0 then is the reference posture). The root sways and turns slowly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinemocap.export.axes import from_opensim
from spinemocap.export.opensim.model import ROOT_COORDINATES, coordinate_names, generate_spine_model
from spinemocap.export.opensim.spine_geometry import (
    DEFAULT_SKIN_DEPTH_M,
    SpineGeometry,
    generated_geometry,
    nominal_arcs,
)
from spinemocap.export.opensim.spine_levels import ROM_DEG, default_levels
from spinemocap.export.opensim.util import quiet_opensim
from spinemocap.export.tape_geometry import tape_shape
from spinemocap.layout import TapeLayout
from spinemocap.types import DotStatus, Trajectories

FloatArray = NDArray[np.float64]


def lordotic_tape(layout: TapeLayout, *, lordosis_radius_m: float = 0.35, height_m: float = 1.0) -> FloatArray:
    """The tape's dots ``(D, 3)`` in the OpenSim frame on a back bent as an arc (concave backwards).

    The subject faces +X; the tape's midline runs up the back (−X side) with curvature
    ``1 / lordosis_radius_m``, lateral offsets along +Z (the subject's right).
    """
    y_m = layout.xy_m[:, 1] - layout.xy_m[:, 1].mean()
    theta = y_m / lordosis_radius_m
    x = -0.1 - lordosis_radius_m * (1.0 - np.cos(theta))  # the ends lie further back
    midline = np.stack([x, height_m + lordosis_radius_m * np.sin(theta), np.zeros_like(theta)], axis=1)
    return midline + np.stack([np.zeros_like(theta), np.zeros_like(theta), layout.xy_m[:, 0]], axis=1)


@dataclass(frozen=True, slots=True, eq=False)
class SyntheticSpineTrial:
    """A synthetic trial and its truth.

    trajectories : the observed dots (world frame, Z up)
    truth_markers_m : (T, D, 3) noise-free markers (world frame)
    joint_labels : (J,) e.g. ``L5_S1``
    truth_angles_deg : (T, J, 3) FE, LB, AR
    geometry : the truth model's geometry
    """

    trajectories: Trajectories
    truth_markers_m: FloatArray
    joint_labels: tuple[str, ...]
    truth_angles_deg: FloatArray
    geometry: SpineGeometry


def synthetic_spine_trial(layout: TapeLayout, *, n_frames: int = 200, rate_hz: float = 100.0,
                          amplitude_deg: tuple[float, float, float] = (8.0, 4.0, 3.0),
                          frequency_hz: tuple[float, float, float] = (0.5, 0.35, 0.25),
                          noise_mm: float = 0.5, missing_fraction: float = 0.0, inferred_fraction: float = 0.0,
                          pitch_jitter: float = 0.0, skin_depth_m: float = DEFAULT_SKIN_DEPTH_M,
                          levels: tuple[str, ...] | None = None, start_at_zero: bool = True,
                          static_s: float = 0.0, distribution: str = "rom", seed: int = 0) -> SyntheticSpineTrial:
    """Make a trial (see the module docstring).

    ``pitch_jitter`` perturbs the truth model's segment lengths (relative, uniform ±); frame 0 is
    always complete and measured so it can serve as the reference frame; for the first ``static_s``
    seconds the subject stands still in the reference posture (a static trial to average).
    ``distribution="random"`` spreads each motion over the levels with random factors in
    0.2–1.8 instead of in proportion to the ranges of motion (which ``spine_dof="coupled"`` assumes).
    """
    rng = np.random.default_rng(seed)
    reference = lordotic_tape(layout)
    shape = tape_shape(reference, layout)
    levels = levels or default_levels(shape.length_m * 1000.0)
    nominal = nominal_arcs(levels)
    pitches = np.diff(nominal) * (1.0 + rng.uniform(-pitch_jitter, pitch_jitter, len(levels) - 1))
    arcs = np.concatenate([[0.0], np.cumsum(pitches)])
    geometry = generated_geometry(shape, reference, layout, levels, skin_depth_m=skin_depth_m,
                                  level_arc_m=shape.length_m * arcs / arcs[-1])
    times = np.clip(np.arange(n_frames) / rate_hz - static_s, 0.0, None)  # still for the first static_s
    rom = np.array([ROM_DEG[level] for level in levels[1:]])  # (J, 3)
    if distribution == "rom":
        rho = rom / rom.mean(axis=0)
    elif distribution == "random":  # motion spread over the levels unlike any prior
        rho = rng.uniform(0.2, 1.8, rom.shape)
    else:
        raise ValueError(f"distribution must be 'rom' or 'random', got {distribution!r}")
    phase = rng.uniform(-0.3, 0.3, rom.shape)
    wave = np.sin(2 * np.pi * np.asarray(frequency_hz)[None, None, :] * times[:, None, None] + phase[None])
    if start_at_zero:
        wave = wave - np.sin(phase)[None]
    angles = np.asarray(amplitude_deg)[None, None, :] * rho[None] * wave  # (T, J, 3)
    root = np.stack([np.deg2rad(5.0) * np.sin(2 * np.pi * 0.2 * times), np.deg2rad(10.0) * np.sin(2 * np.pi * 0.15 * times),
                     np.deg2rad(3.0) * np.sin(2 * np.pi * 0.3 * times), 0.03 * np.sin(2 * np.pi * 0.25 * times),
                     0.01 * np.sin(2 * np.pi * 0.4 * times), 0.02 * np.sin(2 * np.pi * 0.1 * times)], axis=1)
    markers = _forward_kinematics(geometry, layout, angles, root)
    world = from_opensim(markers, "z")
    observed = world + rng.normal(0.0, noise_mm / 1000.0, world.shape)
    status = np.full(observed.shape[:2], DotStatus.MEASURED, dtype=np.int8)
    draw = rng.uniform(size=status.shape)
    status[draw < missing_fraction + inferred_fraction] = DotStatus.INFERRED_ONE_VIEW
    status[draw < missing_fraction] = DotStatus.MISSING
    status[0] = DotStatus.MEASURED
    observed[status == DotStatus.MISSING] = np.nan
    n_cams = np.where(status == DotStatus.MEASURED, 3, np.where(status == DotStatus.MISSING, 0, 1)).astype(np.int16)
    residual = np.where(status == DotStatus.MISSING, np.nan, 0.5)
    trajectories = Trajectories(labels=layout.labels, positions_m=observed, status=status, n_cams=n_cams,
                                residual_mm=residual, rate_hz=rate_hz, first_frame=0, up_axis="z")
    return SyntheticSpineTrial(trajectories=trajectories, truth_markers_m=world, joint_labels=geometry.joint_names,
                               truth_angles_deg=angles, geometry=geometry)


def _forward_kinematics(geometry: SpineGeometry, layout: TapeLayout, angles_deg: FloatArray,
                        root: FloatArray) -> FloatArray:
    """Marker positions ``(T, D, 3)`` (OpenSim frame) of the model at the given coordinates."""
    with quiet_opensim():
        model = generate_spine_model(geometry, layout.labels, spine_dof="free")
        state = model.initSystem()
        coords = model.getCoordinateSet()
        handles = [coords.get(name) for name in ROOT_COORDINATES]
        for joint in geometry.joint_names:
            handles.extend(coords.get(name) for name in coordinate_names(joint))
        values = np.concatenate([root, np.deg2rad(angles_deg).reshape(len(root), -1)], axis=1)
        markers = model.getMarkerSet()
        out = np.zeros((len(root), markers.getSize(), 3))
        for f, row in enumerate(values):
            for handle, value in zip(handles, row, strict=True):
                handle.setValue(state, float(value), False)
            model.realizePosition(state)
            out[f] = [markers.get(i).getLocationInGround(state).to_numpy() for i in range(markers.getSize())]
    return out
