"""The OpenSim export: a spine model with the tape's markers, inverse kinematics, and its files.

``export_opensim(trajectories, out_dir, layout, options)`` writes into ``out_dir``:

=============================  ==============================================================
``spine_model.osim``           the generated model, or the user's model with the tape markers
``markers.trc``                the markers (OpenSim frame, metres) — the IK input
``ik_setup.xml``               an InverseKinematicsTool setup to rerun IK in the OpenSim GUI
``ik.mot``                     every model coordinate per frame (rotations in degrees)
``intervertebral_angles.mot``  FE, LB, AR per intervertebral joint (degrees)
``marker_errors.sto``          per-marker IK error (mm), NaN where the marker is missing
``ik_summary.json``            settings, model facts, per-marker and overall errors, timing
``angles.png``                 the angles over time
``marker_errors.png``          per-marker RMS and maximum error
=============================  ==============================================================

Steps: the reference posture (the given frames averaged, else the frame with most present dots)
defines the model (:mod:`spine_geometry`) or places the markers on the user's model
(:mod:`opensim_user_model`); all angles are 0 there. With ``spine_dof="regularised"`` the lateral
bending and axial rotation of each free level get a coordinate task towards 0 of weight
``k · (σ / ROM)²`` — a Gaussian prior whose width is the level's range of motion against marker
noise ``σ`` (estimated from the fit residual of an unregularised IK pass over up to 100 frames:
``σ² = Σ e² / (3 · (n_obs − n_dof))``, unless given).
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import ExportError, UsageError
from spinemocap.export.axes import to_opensim
from spinemocap.export.opensim.files import (
    plot_angles,
    plot_marker_errors,
    write_ik_setup,
    write_model,
    write_storage,
)
from spinemocap.export.opensim.ik import (
    DEFAULT_STATUS_WEIGHTS,
    IkResult,
    IkSettings,
    run_ik,
    status_weights,
)
from spinemocap.export.opensim.model import SPINE_DOFS, coordinate_names, generate_spine_model
from spinemocap.export.opensim.spine_geometry import DEFAULT_SKIN_DEPTH_M, generated_geometry
from spinemocap.export.opensim.spine_levels import (
    LEVELS,
    ROM_DEG,
    check_levels,
    default_levels,
    motion_of_coordinate,
)
from spinemocap.export.opensim.user_model import (
    attach_tape_markers,
    read_marker_map,
    spine_joints,
    unspanned_joints,
    use_model_markers,
    welded_levels,
)
from spinemocap.export.opensim.util import import_opensim, quiet_opensim
from spinemocap.export.prepare import check_layout, present_mask
from spinemocap.export.tape_geometry import complete_reference, reference_frame_index, tape_shape
from spinemocap.export.trc import write_trc
from spinemocap.io.atomic import atomic_dir, write_text_atomic
from spinemocap.io.outputs import check_replaceable_dir
from spinemocap.layout import TapeLayout
from spinemocap.types import Trajectories

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]
NOISE_FRAMES = 100
MIN_NOISE_M = 5e-5
FREE_ACCURACY = 1e-7


@dataclass(frozen=True, slots=True)
class OpenSimOptions:
    """Options of :func:`export_opensim`.

    model_path : a user model (``.osim``) to attach the markers to; None = generate one
    levels : levels the tape spans, caudal first (None = from the tape length, starting at S1)
    reference : session frames ``(start, stop)`` averaged as the reference posture (None = best frame)
    spine_dof : "regularised" (default), "free" or "coupled" (generated model only)
    regularisation_scale : ``k`` in the regularisation weight
    marker_noise_mm : σ for the regularisation (None = estimated)
    skin_depth_m : joint depth under the skin for a nominal-size spine
    status_weights : IK weight per DotStatus code
    accuracy : OpenSim assembler accuracy (None: see :attr:`resolved_accuracy`)
    plots : write the PNG plots
    s1_body : the user model's body that is S1 (None: a sacrum body, else the parent of the lowest lumbar)
    model_markers : use the user model's markers named like the dots instead of placing new ones
    marker_map : CSV ``label,marker[,body]``: the user model's marker for each dot (implies model markers)
    """

    model_path: Path | None = None
    levels: tuple[str, ...] | None = None
    reference: tuple[int, int] | None = None
    spine_dof: str = "regularised"
    regularisation_scale: float = 1.0
    marker_noise_mm: float | None = None
    skin_depth_m: float = DEFAULT_SKIN_DEPTH_M
    status_weights: Mapping[int, float] = field(default_factory=lambda: dict(DEFAULT_STATUS_WEIGHTS))
    accuracy: float | None = None
    plots: bool = True
    s1_body: str | None = None
    model_markers: bool = False
    marker_map: Path | None = None

    @property
    def resolved_accuracy(self) -> float:
        """1e-5 (OpenSim's default) unless the generated model is ``free``: its lateral bending is so
        weakly determined that the assembler would stop early there (up to 2° off on noise-free
        data at 1e-5, 0.1° at 1e-7)."""
        if self.accuracy is not None:
            return self.accuracy
        return FREE_ACCURACY if self.spine_dof == "free" and self.model_path is None else 1e-5


@dataclass(frozen=True, slots=True, eq=False)
class OpenSimExport:
    """What :func:`export_opensim` wrote and computed."""

    files: tuple[Path, ...]
    ik: IkResult
    summary: dict[str, Any]


def reference_points(trajectories: Trajectories, markers_m: FloatArray, layout: TapeLayout,
                     reference: tuple[int, int] | None) -> tuple[FloatArray, tuple[int, int]]:
    """The reference posture ``(D, 3)`` (OpenSim frame) and the session frames it came from."""
    present = present_mask(trajectories)
    if reference is None:
        row = reference_frame_index(trajectories)
        lo, hi = row, row + 1
    else:
        lo, hi = reference[0] - trajectories.first_frame, reference[1] - trajectories.first_frame
        if lo < 0 or hi > trajectories.n_frames or hi <= lo:
            raise UsageError(f"reference frames {reference[0]}:{reference[1]} are outside the exported frames "
                             f"{trajectories.first_frame}..{trajectories.first_frame + trajectories.n_frames - 1}")
    window = np.where(present[lo:hi, :, None], markers_m[lo:hi], np.nan)
    counts = present[lo:hi].sum(axis=0)
    mean = np.full((len(trajectories.labels), 3), np.nan)
    mean[counts > 0] = np.nanmean(window[:, counts > 0], axis=0)
    return complete_reference(mean, layout), (trajectories.first_frame + lo, trajectories.first_frame + hi)


def _coupled_coordinates(model: Any) -> set[str]:
    osim = import_opensim()
    names: set[str] = set()
    for constraint in model.getConstraintSet():
        coupler = osim.CoordinateCouplerConstraint.safeDownCast(constraint)
        if coupler is not None and coupler.get_isEnforced():
            names.add(coupler.getDependentCoordinateName())
            independent = coupler.getIndependentCoordinateNames()
            names.update(independent.get(i) for i in range(independent.getSize()))
    return names


def _free_dof(model: Any) -> int:
    coords = model.getCoordinateSet()
    locked = sum(coords.get(i).getDefaultLocked() for i in range(coords.getSize()))
    osim = import_opensim()
    dependent = sum(1 for c in model.getConstraintSet()
                    if osim.CoordinateCouplerConstraint.safeDownCast(c) is not None and c.get_isEnforced())
    return coords.getSize() - locked - dependent


def estimate_marker_noise_m(model: Any, labels: tuple[str, ...], markers_m: FloatArray, weights: FloatArray,
                            times_s: FloatArray, joints: list[tuple[str, str]], accuracy: float) -> float:
    """σ per coordinate from an unregularised IK pass: ``σ² = Σ e² / (3 (n_obs − n_dof))``."""
    frames = np.unique(np.linspace(0, len(times_s) - 1, min(NOISE_FRAMES, len(times_s))).astype(int))
    result = run_ik(model, labels, markers_m[frames], weights[frames], times_s[frames], joints,
                    IkSettings(accuracy=accuracy))
    errors = result.marker_errors_m[result.solved]
    present = np.isfinite(errors)
    n_obs = 3 * present.sum()
    n_dof = _free_dof(model) * int(result.solved.sum())
    if n_obs <= n_dof + 3:
        return MIN_NOISE_M
    return max(float(np.sqrt(np.sum(errors[present] ** 2) / (n_obs - n_dof))), MIN_NOISE_M)


def _regularisation(coordinates: list[tuple[str, str, str]], sigma_m: float, scale: float) -> dict[str, float]:
    """``coordinate → k (σ / ROM)²`` for ``(coordinate, motion, upper level)`` triples."""
    out = {}
    for name, motion, upper in coordinates:
        rom = np.deg2rad(ROM_DEG[upper][("FE", "LB", "AR").index(motion)])
        out[name] = float(scale * (sigma_m / rom) ** 2)
    return out


def _summary_stats(result: IkResult) -> tuple[dict[str, Any], FloatArray, FloatArray]:
    errors_mm = result.marker_errors_m * 1000.0
    present = np.isfinite(errors_mm)
    counts = present.sum(axis=0)
    rms = np.full(len(result.marker_labels), np.nan)
    peak = np.full(len(result.marker_labels), np.nan)
    rms[counts > 0] = np.sqrt(np.nanmean(errors_mm[:, counts > 0] ** 2, axis=0))
    peak[counts > 0] = np.nanmax(errors_mm[:, counts > 0], axis=0)

    def clean(values: FloatArray) -> list[float | None]:
        return [None if not np.isfinite(v) else round(float(v), 4) for v in values]

    solved = result.solved
    ranges = {}
    for j, label in enumerate(result.joint_labels):
        angles = result.angles_deg[solved, j]
        ranges[label] = {m: ([round(float(np.min(angles[:, k])), 3), round(float(np.max(angles[:, k])), 3)]
                             if len(angles) and np.isfinite(angles[:, k]).all() else None)
                         for k, m in enumerate(("FE", "LB", "AR"))}
    return {
        "marker_rms_mm": dict(zip(result.marker_labels, clean(rms), strict=True)),
        "marker_max_mm": dict(zip(result.marker_labels, clean(peak), strict=True)),
        "marker_frames_present": dict(zip(result.marker_labels, [int(c) for c in counts], strict=True)),
        "rms_mm": None if not np.isfinite(result.rms_error_mm()) else round(result.rms_error_mm(), 4),
        "frames": len(result.times_s),
        "solved_frames": int(solved.sum()),
        "ms_per_frame": round(result.ms_per_frame, 3),
        "cpu_ms_per_frame": round(result.cpu_ms_per_frame, 3),
        "angle_range_deg": ranges,
    }, rms, peak


def export_opensim(trajectories: Trajectories, out_dir: str | Path, layout: TapeLayout,
                   options: OpenSimOptions = OpenSimOptions(), *,
                   progress: Callable[[int, int], None] | None = None) -> OpenSimExport:
    """Build or adapt a spine model, run IK, and write the files listed in the module docstring.

    Parameters
    ----------
    trajectories : Trajectories
        World frame, any up axis (rotated to OpenSim's +Y up).
    out_dir : path
        Folder for the outputs (created).
    layout : TapeLayout
        The tape's layout (rows decide which vertebra each dot belongs to).
    options : OpenSimOptions
    progress : callback ``(frames done, frames)`` of the IK pass
    """
    check_layout(trajectories, layout)
    if options.spine_dof not in SPINE_DOFS:
        raise UsageError(f"spine DOF mode must be one of {', '.join(SPINE_DOFS)}, got {options.spine_dof!r}")
    if options.model_path is not None and options.spine_dof == "coupled":
        raise UsageError("--spine-dof coupled applies to the generated model; a user model keeps its own "
                         "couplers (choose regularised or free)")
    if trajectories.n_frames == 0:
        raise ExportError("no frames to export")
    final = check_replaceable_dir(out_dir, option="--opensim", signature=SUMMARY_FILE)
    with atomic_dir(final) as out:  # all files or none: a killed or failed export leaves the old folder
        written = _export_into(out, trajectories, layout, options, progress)
    return OpenSimExport(files=tuple(final / p.relative_to(out) for p in written.files), ik=written.ik,
                         summary=written.summary)


SUMMARY_FILE = "ik_summary.json"


def _export_into(out: Path, trajectories: Trajectories, layout: TapeLayout, options: OpenSimOptions,
                 progress: Callable[[int, int], None] | None) -> OpenSimExport:
    labels = tuple(trajectories.labels)
    markers = np.where(present_mask(trajectories)[:, :, None], to_opensim(trajectories.positions_m,
                                                                             trajectories.up_axis), np.nan)
    reference, reference_frames = reference_points(trajectories, markers, layout, options.reference)
    shape = tape_shape(reference, layout)
    levels = check_levels(options.levels) if options.levels else default_levels(shape.length_m * 1000.0)
    weights = status_weights(trajectories.status, options.status_weights) * present_mask(trajectories)
    times = trajectories.times_s
    summary: dict[str, Any] = {
        "spinemocap_export": "opensim", "levels": list(levels), "reference_frames": list(reference_frames),
        "tape_length_mm": round(shape.length_m * 1000.0, 3), "spine_dof": options.spine_dof,
        "skin_depth_m": options.skin_depth_m, "accuracy": options.resolved_accuracy, "status_weights": {str(k): v for k, v in options.status_weights.items()},
        "up_axis": trajectories.up_axis, "first_frame": trajectories.first_frame, "rate_hz": trajectories.rate_hz,
    }
    with quiet_opensim() as osim:
        if options.model_path is None:
            geometry = generated_geometry(shape, reference, layout, levels, skin_depth_m=options.skin_depth_m)
            model = generate_spine_model(geometry, labels, spine_dof=options.spine_dof)  # type: ignore[arg-type]
            joints = [(name, f"{name}_IVDjnt") for name in geometry.joint_names]
            free_spine = [] if options.spine_dof != "regularised" else [
                (coordinate, motion, upper)
                for joint, upper in zip(geometry.joint_names, levels[1:], strict=True)
                for coordinate, motion in zip(coordinate_names(joint)[1:], ("LB", "AR"), strict=True)]
            summary.update(model="generated", style="bruno", scale=round(geometry.scale, 5),
                           marker_bodies=dict(zip(labels, (geometry.body_names[b] for b in geometry.marker_body),
                                                  strict=True)))
        else:
            model = _load_model(osim, Path(options.model_path))
            if options.model_markers or options.marker_map is not None:
                mapping = read_marker_map(options.marker_map) if options.marker_map is not None else None
                report = use_model_markers(model, labels, s1_body=options.s1_body, mapping=mapping)
            else:
                report = attach_tape_markers(model, shape, reference, layout, labels, levels,
                                             skin_depth_m=options.skin_depth_m, s1_body=options.s1_body)
            joints = spine_joints(model, report.spine)
            welded = welded_levels(model, report.spine)
            unmeasured = unspanned_joints(report.spine, joints, model, set(report.marker_bodies))
            in_span = [w for w in welded if w.split("_")[0] in levels[1:]]
            if in_span:
                log.warning("model %r welds level(s) under the tape: %s (no angle for them)", model.getName(),
                            ", ".join(in_span))
            if unmeasured:
                log.warning("no marker spans level(s) %s of model %r: written as NaN", ", ".join(unmeasured),
                            model.getName())
            summary.update(welded_levels=welded, unmeasured_levels=unmeasured, s1_body=report.spine.chain[0],
                           model_markers=bool(options.model_markers or options.marker_map is not None))
            coupled = _coupled_coordinates(model)
            free_spine = []
            if options.spine_dof == "regularised":
                joint_set = model.getJointSet()
                for label, joint_name in joints:
                    joint = joint_set.get(joint_name)
                    for i in range(joint.numCoordinates()):
                        coordinate = joint.get_coordinates(i)
                        motion = motion_of_coordinate(coordinate.getName())
                        if motion in ("LB", "AR") and coordinate.getName() not in coupled \
                                and not coordinate.getDefaultLocked():
                            free_spine.append((coordinate.getName(), motion, _upper_level(label)))
            registration = report.registration_rms_mm
            summary.update(model=str(options.model_path), style=report.spine.style, scale=round(report.scale, 5),
                           registration_rms_mm=round(registration, 3) if np.isfinite(registration) else None,
                           root_joint=report.root_joint,
                           root_replaced=report.root_replaced, locked_coordinates=list(report.locked),
                           disabled_constraints=list(report.disabled_constraints),
                           marker_bodies=dict(zip(labels, report.marker_bodies, strict=True)))
        summary["joints"] = {label: name for label, name in joints}
        files = [write_model(out / "spine_model.osim", model),
                 write_trc(trajectories, out / "markers.trc", units="m", opensim_axes=True)]
        regularisation: dict[str, float] = {}
        if free_spine:
            if options.marker_noise_mm is not None:
                sigma = options.marker_noise_mm / 1000.0
            else:
                sigma = estimate_marker_noise_m(model, labels, markers, weights, times, joints, 1e-5)
            summary["marker_noise_mm"] = round(sigma * 1000.0, 4)
            regularisation = _regularisation(free_spine, sigma, options.regularisation_scale)
        summary["regularisation"] = regularisation
        result = run_ik(model, labels, markers, weights, times, joints,
                        IkSettings(accuracy=options.resolved_accuracy, regularisation=regularisation),
                        progress=progress)
        unmeasured_set = set(summary.get("unmeasured_levels", ()))
        if unmeasured_set:  # the model keeps them at their defaults (or drives them by couplers): not measured
            angles = result.angles_deg.copy()
            angles[:, [j for j, label in enumerate(result.joint_labels) if label in unmeasured_set]] = np.nan
            result = dataclasses.replace(result, angles_deg=angles)
        mean_weights = {label: float(np.mean(weights[weights[:, i] > 0, i])) if np.any(weights[:, i] > 0) else 0.0
                        for i, label in enumerate(labels)}
        files.append(write_ik_setup(out / "ik_setup.xml", model_file="spine_model.osim", marker_file="markers.trc",
                                    output_motion_file="ik_opensim.mot", start_s=float(times[0]),
                                    end_s=float(times[-1]), marker_weights=mean_weights,
                                    coordinate_weights=regularisation, accuracy=options.resolved_accuracy))
    files.extend(_write_results(out, result, summary, options.plots))
    files.append(write_text_atomic(out / SUMMARY_FILE, json.dumps(
        {**summary, "files": [p.name for p in files] + [SUMMARY_FILE]}, indent=2, allow_nan=False)))
    return OpenSimExport(files=tuple(files), ik=result, summary=summary)


def opensim_message(exc: BaseException, *, max_chars: int = 1000) -> str:
    """OpenSim's own error text on one line, whole: SimTK puts the location ("SimTK Exception thrown
    at Xml.cpp:817:") on the first line and the reason on the next ones."""
    text = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
    return text if len(text) <= max_chars else text[: max_chars - 1].rstrip() + "…"


def _upper_level(joint_label: str) -> str:
    upper = joint_label.split("_")[0]
    return upper if upper in LEVELS else "L3"


def _load_model(osim: Any, path: Path) -> Any:
    if not path.is_file():
        raise ExportError("model file not found", path=path)
    try:
        model = osim.Model(str(path))
    except RuntimeError as exc:
        raise ExportError(f"OpenSim cannot read the model: {opensim_message(exc)}", path=path) from None
    return model


def _write_results(out: Path, result: IkResult, summary: dict[str, Any], plots: bool) -> list[Path]:
    values = np.where(result.rotational[None], np.degrees(result.coordinates), result.coordinates)
    files = [write_storage(out / "ik.mot", "ik", result.times_s, result.coordinate_names, values, in_degrees=True)]
    columns = tuple(f"{label}_{m}" for label in result.joint_labels for m in ("FE", "LB", "AR"))
    files.append(write_storage(out / "intervertebral_angles.mot", "intervertebral_angles", result.times_s, columns,
                               result.angles_deg.reshape(len(result.times_s), -1), in_degrees=True,
                               extra_header={"conventions": "FE+ flexion, LB+ right, AR+ right (degrees)"}))
    files.append(write_storage(out / "marker_errors.sto", "marker_errors", result.times_s, result.marker_labels,
                               result.marker_errors_m * 1000.0, in_degrees=False,
                               extra_header={"units": "mm", "missing": "NaN (marker missing or frame not solved)"}))
    stats, rms, peak = _summary_stats(result)
    summary.update(stats)
    if plots:
        files.append(plot_angles(out / "angles.png", result.times_s, result.joint_labels, result.angles_deg))
        files.append(plot_marker_errors(out / "marker_errors.png", result.marker_labels, rms, peak))
    return files
