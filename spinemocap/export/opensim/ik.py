"""Inverse kinematics with OpenSim's own solver, frame by frame, with per-frame marker weights.

Per frame ``f`` the solver (``opensim.InverseKinematicsSolver``, a SimTK Assembler) minimises

    Σ_m w_m(f) ‖x_m(q) − x̂_m(f)‖² + Σ_c w_c (q_c − q_c⁰)²

over the model's free coordinates ``q`` subject to the model's constraints (couplers), enforced
exactly (``constraint_weight = ∞``). ``x̂_m(f)`` are the observed markers (missing ones are NaN and
skipped by OpenSim), ``w_m(f)`` the weight of the dot's status in that frame
(:data:`DEFAULT_STATUS_WEIGHTS`), and the second sum the regularisation (coordinate tasks towards
the default value, used for lateral bending and axial rotation with ``spine_dof="regularised"``).
Frames with fewer than ``min_markers`` present markers are not solved (NaN rows); the next solved
frame starts again with a full assembly instead of tracking from the previous solution.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from spinemocap.export.opensim.util import frame_in_ground, import_opensim
from spinemocap.types import DotStatus

FloatArray = NDArray[np.float64]

DEFAULT_STATUS_WEIGHTS: Mapping[int, float] = {
    DotStatus.MEASURED: 1.0,
    DotStatus.INFERRED_ONE_VIEW: 0.5,
    DotStatus.GAP_FILLED: 0.5,
    DotStatus.INFERRED_MODEL: 0.2,
    DotStatus.MISSING: 0.0,
}
"""IK marker weight per :class:`DotStatus`: measured dots count most, model-inferred ones least."""

DEFAULT_REGULARISATION_WEIGHT = 0.002
"""Weight of the LB/AR coordinate tasks (per rad², against marker errors in m²)."""


def status_weights(status: NDArray[np.int8], weights: Mapping[int, float] = DEFAULT_STATUS_WEIGHTS) -> FloatArray:
    """Per-frame marker weights ``(T, D)`` from dot status codes ``(T, D)``."""
    table = np.zeros(max(int(s) for s in DotStatus) + 1)
    for code, weight in weights.items():
        table[int(code)] = float(weight)
    return table[np.asarray(status, dtype=np.int64)]


@dataclass(frozen=True, slots=True)
class IkSettings:
    """Solver settings.

    accuracy : OpenSim assembler accuracy (as the IK tool's ``accuracy``)
    regularisation : coordinate name → weight of a task pulling it to its default value
    min_markers : frames with fewer present markers are not solved
    constraint_weight : ∞ enforces the model's constraints exactly; a finite weight makes them soft
    """

    accuracy: float = 1e-5
    regularisation: Mapping[str, float] = field(default_factory=dict)
    min_markers: int = 4
    constraint_weight: float = float("inf")


@dataclass(frozen=True, slots=True, eq=False)
class IkResult:
    """Inverse kinematics over a trial.

    times_s : (T,)
    solved : (T,) bool
    coordinate_names : (Q,)
    rotational : (Q,) bool — rotational coordinates are in rad, translational in m
    coordinates : (T, Q) (NaN where not solved)
    marker_labels : (D,)
    marker_errors_m : (T, D) distance model marker ↔ observed marker (NaN where missing or not solved)
    joint_labels : (J,) intervertebral joints, e.g. ``L5_S1``
    angles_deg : (T, J, 3) FE, LB, AR per joint (see :func:`intervertebral_angles`)
    solve_s : wall time of the frame loop
    solve_cpu_s : CPU time of the frame loop (this process; independent of other load)
    """

    times_s: FloatArray
    solved: NDArray[np.bool_]
    coordinate_names: tuple[str, ...]
    rotational: NDArray[np.bool_]
    coordinates: FloatArray
    marker_labels: tuple[str, ...]
    marker_errors_m: FloatArray
    joint_labels: tuple[str, ...]
    angles_deg: FloatArray
    solve_s: float
    solve_cpu_s: float = float("nan")

    @property
    def ms_per_frame(self) -> float:
        return 1000.0 * self.solve_s / max(len(self.times_s), 1)

    @property
    def cpu_ms_per_frame(self) -> float:
        return 1000.0 * self.solve_cpu_s / max(len(self.times_s), 1)

    def rms_error_mm(self) -> float:
        """RMS over all present markers and solved frames."""
        errors = self.marker_errors_m[np.isfinite(self.marker_errors_m)]
        return float(np.sqrt(np.mean(errors ** 2)) * 1000.0) if errors.size else float("nan")


def intervertebral_angles(parent_rotation: FloatArray, child_rotation: FloatArray) -> FloatArray:
    """FE, LB, AR (deg) of child joint frames relative to parent joint frames, ``(..., 3)``.

    The relative rotation ``R = R_parentᵀ R_child`` is decomposed as the body-fixed sequence
    ``R = Rot(−Z, FE) · Rot(X, LB) · Rot(−Y, AR)`` (OpenSim axes X anterior, Y up, Z right): FE > 0
    is flexion, LB > 0 bending to the right, AR > 0 rotation to the right. For the generated model
    these are exactly its coordinates; for other models they are the same anatomical angles
    whatever the model calls its coordinates.
    """
    relative = np.einsum("...ji,...jk->...ik", parent_rotation, child_rotation)
    zxy = Rotation.from_matrix(relative.reshape(-1, 3, 3)).as_euler("ZXY")
    angles = np.degrees(np.stack([-zxy[:, 0], zxy[:, 1], -zxy[:, 2]], axis=1))
    return angles.reshape((*relative.shape[:-2], 3))


def _markers_table(osim: Any, labels: tuple[str, ...], markers_m: FloatArray, times_s: FloatArray) -> Any:
    table = osim.TimeSeriesTableVec3()
    table.setColumnLabels(list(labels))  # a list: ezc3d's SWIG module shadows std::vector<std::string>
    for time_s, frame in zip(times_s, markers_m, strict=True):
        row = osim.RowVectorVec3(len(labels))
        for i, point in enumerate(frame):
            row[i] = osim.Vec3(float(point[0]), float(point[1]), float(point[2]))
        table.appendRow(float(time_s), row)
    table.addTableMetaDataString("Units", "m")
    return table


MAX_WEIGHT_CLASSES = 8


def weight_classes(weights: FloatArray) -> FloatArray:
    """The distinct positive weights ``(C,)``, largest first (at most :data:`MAX_WEIGHT_CLASSES`)."""
    classes = np.unique(np.asarray(weights, dtype=float)[np.asarray(weights) > 0])[::-1]
    if len(classes) > MAX_WEIGHT_CLASSES:
        raise ValueError(f"at most {MAX_WEIGHT_CLASSES} distinct marker weights (status classes), got {len(classes)}")
    return classes


def class_marker_name(label: str, weight_class: int) -> str:
    """Marker name of weight class ``c`` (class 0 keeps the label)."""
    return label if weight_class == 0 else f"{label}__w{weight_class}"


def run_ik(model: Any, labels: tuple[str, ...], markers_m: FloatArray, weights: FloatArray, times_s: FloatArray,
           joints: list[tuple[str, str]], settings: IkSettings = IkSettings(), *,
           progress: Callable[[int, int], None] | None = None) -> IkResult:
    """Solve IK for every frame.

    Per-frame weights without re-initialising the solver: OpenSim's solver must re-assemble from
    scratch whenever a marker weight changes (``updateMarkerWeight`` invalidates ``track``), which
    costs ~10× a tracking step. So a working copy of the model carries one marker per dot and
    *weight class* (the distinct weights, e.g. measured / inferred), each with a constant weight; in
    each frame only the copy of the dot's class has data, the others are NaN (ignored).

    Parameters
    ----------
    model : opensim.Model
        With a marker per label (finalised); it is copied, not changed.
    labels : (D,) marker names
    markers_m : (T, D, 3) observed markers in the OpenSim frame, metres, NaN where missing
    weights : (T, D) per-frame marker weights (0 where missing), at most 8 distinct values
    times_s : (T,)
    joints : ``(label, joint name)`` of the intervertebral joints whose angles to report
    settings : IkSettings
    progress : callback ``(frames done, frames)``
    """
    osim = import_opensim()
    markers_m = np.asarray(markers_m, dtype=float)
    weights = np.asarray(weights, dtype=float)
    t, d = markers_m.shape[:2]
    present = np.all(np.isfinite(markers_m), axis=2) & (weights > 0)
    observed = np.where(present[:, :, None], markers_m, np.nan)
    classes = weight_classes(weights)
    work = osim.Model(model)
    work.updForceSet().clearAndDestroy()  # muscles and other forces play no part in kinematics
    work.finalizeConnections()
    model_markers = work.getMarkerSet()
    column_names: list[str] = []
    columns = []
    marker_weights = osim.SetMarkerWeights()
    for c, weight in enumerate(classes):
        in_class = present & (weights == weight)
        for i, label in enumerate(labels):
            name = class_marker_name(label, c)
            if c > 0:
                if not in_class[:, i].any():
                    continue
                original = model_markers.get(label)
                work.addMarker(osim.Marker(name, original.getParentFrame(), original.get_location()))
            column_names.append(name)
            columns.append(np.where(in_class[:, i, None], observed[:, i], np.nan))
            marker_weights.cloneAndAppend(osim.MarkerWeight(name, float(weight)))
    work.finalizeConnections()
    table = _markers_table(osim, tuple(column_names), np.stack(columns, axis=1), times_s)
    reference = osim.MarkersReference(table, marker_weights)
    dot_of_marker = {name: labels.index(name.split("__w")[0]) for name in column_names}
    coordinate_refs = osim.SimTKArrayCoordinateReference()
    keep_alive = []
    for name, weight in settings.regularisation.items():
        function = osim.Constant(work.getCoordinateSet().get(name).getDefaultValue())
        keep_alive.append(function)
        ref = osim.CoordinateReference(name, function)
        ref.setWeight(float(weight))
        coordinate_refs.push_back(ref)
    state = work.initSystem()
    solver = osim.InverseKinematicsSolver(work, reference, coordinate_refs, settings.constraint_weight)
    solver.setAccuracy(settings.accuracy)
    coords = work.getCoordinateSet()
    names = tuple(coords.get(i).getName() for i in range(coords.getSize()))
    rotational = np.array([coords.get(i).getMotionType() == 1 for i in range(coords.getSize())])
    joint_set = work.getJointSet()
    frames = [(joint_set.get(name).getParentFrame(), joint_set.get(name).getChildFrame()) for _, name in joints]
    solvable = present.sum(axis=1) >= settings.min_markers
    values = np.full((t, len(names)), np.nan)
    errors = np.full((t, d), np.nan)
    angles = np.full((t, len(joints), 3), np.nan)
    solved = np.zeros(t, dtype=bool)
    locations = osim.SimTKArrayVec3()
    need_assembly = True
    order: NDArray[np.int64] | None = None
    start = time.perf_counter()
    cpu_start = time.process_time()
    for f in range(t):
        if not solvable[f]:
            need_assembly = True
            continue
        state.setTime(float(times_s[f]))
        try:
            if need_assembly:
                solver.assemble(state)
            else:
                solver.track(state)
        except RuntimeError:
            need_assembly = True
            continue
        need_assembly = False
        solved[f] = True
        work.realizePosition(state)
        values[f] = [coords.get(i).getValue(state) for i in range(len(names))]
        solver.computeCurrentMarkerLocations(locations)
        if order is None:
            order = np.array([dot_of_marker[solver.getMarkerNameForIndex(i)]
                              for i in range(solver.getNumMarkersInUse())], dtype=np.int64)
        predicted = np.array([locations.getElt(i).to_numpy() for i in range(len(order))])
        first_copy = np.unique(order, return_index=True)[1]
        errors[f, order[first_copy]] = np.linalg.norm(predicted[first_copy] - observed[f, order[first_copy]], axis=1)
        if frames:
            rotations = [(frame_in_ground(p, state)[0], frame_in_ground(c, state)[0]) for p, c in frames]
            angles[f] = intervertebral_angles(np.stack([r[0] for r in rotations]), np.stack([r[1] for r in rotations]))
        if progress is not None:
            progress(f + 1, t)
    elapsed = time.perf_counter() - start
    cpu = time.process_time() - cpu_start
    del keep_alive
    return IkResult(times_s=np.asarray(times_s, dtype=float), solved=solved, coordinate_names=names,
                    rotational=rotational, coordinates=values, marker_labels=tuple(labels), marker_errors_m=errors,
                    joint_labels=tuple(label for label, _ in joints), angles_deg=angles, solve_s=elapsed,
                    solve_cpu_s=cpu)
