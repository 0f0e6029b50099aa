"""Attaching the tape's markers to a spine model the user brings (``--model FILE.osim``).

Both naming styles in the wild work, because vertebrae are found by *body* name and joints by the
kinematic chain, not by coordinate names:

* bodies ``sacrum``, ``lumbar1…5`` / ``L1…L5``, ``thoracic1…12`` / ``T1…T12``; a lumped ``torso`` /
  ``thorax`` above the highest vertebra holds the thoracic levels above it;
* Bruno style (``<upper>_<lower>_FE/_LB/_AR`` coordinates, one CustomJoint per level) and
  Christophy/Raabe style (``*_IVDjnt`` joints whose coordinates are coupled to the lowest level's
  ``flex_extension``/``lat_bending``/``axial_rotation`` by CoordinateCouplerConstraints) are both
  kept as they are: IK honours the model's own couplers.

Placement (a static-pose marker placement with the reference frame as the static trial, the model in
its default pose):

1. **level centres** in the default pose: for a vertebra with joints below and above, the midpoint
   of the two joint centres; the sacrum's S1 half a scaled pitch below L5-S1 along the sacrum's Y;
   thoracic levels lumped in the torso step up the torso's Y by scaled nominal pitches
   (``scale`` = median ratio of the model's joint spacing to the nominal pitches);
2. the tape's rows are spread over the model's spine polyline from ``levels[0]`` to ``levels[-1]``
   in proportion to their arc length; at each row's point the polyline's tangent (central
   differences, interpolated) and the bodies' +Z (right, interpolated, made orthogonal) give the
   anterior direction ``tangent × right``; the row's target is the point plus ``skin_depth_m ·
   scale`` posterior, and a second target ``20 mm`` to the right pairs with the row centre moved
   20 mm along the row's right direction;
3. a rigid Kabsch fit maps the tape onto those targets; each dot's marker is its mapped reference
   position in the frame of the body under its row;
4. the model is moved rigidly onto the tape: the root joint's parent frame (in ground) is composed
   with the inverse fit, so the default pose *is* the reference frame; a root joint with fewer than
   6 coordinates (e.g. a sacrum welded to ground) becomes a FreeJoint with the same frames;
5. coordinates that move no marker body (legs, arms, head) are locked at their defaults and couplers
   among such coordinates are disabled; couplers that tie them to spine coordinates stay.
"""

from __future__ import annotations

import itertools
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import ExportError
from spinemocap.export.opensim.spine_levels import LEVELS, PITCH_MM, is_torso, level_of_body
from spinemocap.export.opensim.util import (
    euler_xyz,
    frame_in_ground,
    import_opensim,
    offset_frame_transform,
    vec3,
)
from spinemocap.export.tape_geometry import TapeShape, kabsch
from spinemocap.layout import TapeLayout

FloatArray = NDArray[np.float64]
LATERAL_LEVER_M = 0.02
_BRUNO = re.compile(r"^(T\d{1,2}|L\d)_(T\d{1,2}|L\d|S1)_(FE|LB|AR)$")


@dataclass(frozen=True, slots=True)
class ModelSpine:
    """The spine of a model: bodies by level and the chain they form.

    body_of_level : level → body (levels lumped in a torso map to the torso)
    chain : spine bodies, caudal first
    style : ``"bruno"``, ``"christophy"`` or ``"unknown"`` (informational)
    """

    body_of_level: dict[str, str]
    chain: tuple[str, ...]
    style: str


@dataclass(frozen=True, slots=True)
class AttachReport:
    """What :func:`attach_tape_markers` did."""

    spine: ModelSpine
    marker_bodies: tuple[str, ...]
    registration_rms_mm: float
    scale: float
    root_joint: str
    root_replaced: bool
    locked: tuple[str, ...] = field(default_factory=tuple)
    disabled_constraints: tuple[str, ...] = field(default_factory=tuple)


def _parent_joint_of(model: Any) -> dict[str, Any]:
    """Child body name → the joint whose child frame sits on it."""
    return {joint.getChildFrame().findBaseFrame().getName(): joint for joint in model.getJointSet()}


def _parent_body(joint: Any) -> str:
    return str(joint.getParentFrame().findBaseFrame().getName())


def find_spine(model: Any, s1_body: str | None = None) -> ModelSpine:
    """Vertebra bodies by level, the torso (if any) and the naming style.

    S1 is ``s1_body`` if given, else a sacrum body, else the parent of the lowest lumbar body (the
    pelvis of full-body models whose sacrum is fused into it); an ExportError if none of these."""
    names = [body.getName() for body in model.getBodySet()]
    levels = {name: level_of_body(name) for name in names}
    parents = _parent_joint_of(model)
    if s1_body is not None:
        if s1_body not in names:
            raise ExportError(f"model {model.getName()!r} has no body {s1_body!r} (--s1-body; bodies: "
                              f"{', '.join(names[:20])})")
        levels = {name: (None if level == "S1" else level) for name, level in levels.items()}
        levels[s1_body] = "S1"
    by_level = {level: name for name, level in levels.items() if level is not None}
    if "S1" not in by_level:
        lumbar = [name for name, level in levels.items() if level is not None and level.startswith("L")]
        if lumbar:
            lowest = min(lumbar, key=lambda name: LEVELS.index(str(levels[name])))
            if lowest in parents and _parent_body(parents[lowest]) in names:
                pelvis = _parent_body(parents[lowest])
                levels[pelvis] = "S1"
                by_level["S1"] = pelvis
    if "S1" not in by_level:
        raise ExportError(f"model {model.getName()!r} has no sacrum body and no lumbar body whose parent could "
                          f"stand for S1; name it with --s1-body (bodies: {', '.join(names[:20])})")
    children: dict[str, list[str]] = {}
    for child, joint in parents.items():
        children.setdefault(_parent_body(joint), []).append(child)
    chain = [by_level["S1"]]
    while True:
        here = LEVELS.index(str(levels[chain[-1]]))
        below_or_torso = [c for c in children.get(chain[-1], [])
                          if (levels.get(c) is not None and LEVELS.index(str(levels[c])) > here)
                          or (levels.get(c) is None and is_torso(c))]
        if not below_or_torso:
            break
        vertebrae = [c for c in below_or_torso if levels.get(c) is not None]
        chain.append(min(vertebrae, key=lambda c: LEVELS.index(str(levels[c]))) if vertebrae
                     else below_or_torso[0])
        if levels.get(chain[-1]) is None:
            break
    body_of_level = {str(levels[b]): b for b in chain if levels.get(b) is not None}
    if is_torso(chain[-1]):
        top = max((LEVELS.index(lv) for lv in body_of_level), default=0)
        for level in LEVELS[top + 1:]:
            if level.startswith("T"):
                body_of_level[level] = chain[-1]
    style = _naming_style(model, chain, parents)
    return ModelSpine(body_of_level=body_of_level, chain=tuple(chain), style=style)


def welded_levels(model: Any, spine: ModelSpine) -> list[str]:
    """Labels ``<upper>_<lower>`` of joints between two vertebrae of the chain that have no
    coordinate (welded): their angles cannot be measured."""
    parents = _parent_joint_of(model)
    level_of = {body: level for level, body in sorted(spine.body_of_level.items(),
                                                       key=lambda kv: -LEVELS.index(kv[0]))}
    out = []
    for lower, upper in zip(spine.chain[:-1], spine.chain[1:], strict=True):
        if parents[upper].numCoordinates() == 0 and lower in level_of and upper in level_of:
            out.append(f"{level_of[upper]}_{level_of[lower]}")
    return out


def unspanned_joints(spine: ModelSpine, joints: list[tuple[str, str]], model: Any,
                     marker_bodies: set[str]) -> list[str]:
    """Joint labels whose angle no marker determines: no marker body on both sides in the chain."""
    parents = _parent_joint_of(model)
    index = {body: i for i, body in enumerate(spine.chain)}
    marked = [index[b] for b in marker_bodies if b in index]
    out = []
    for label, joint_name in joints:
        child = next((b for b, j in parents.items() if j.getName() == joint_name), None)
        if child is None or child not in index:
            continue
        upper = index[child]
        if not marked or min(marked) >= upper or max(marked) < upper:
            out.append(label)
    return out


def _naming_style(model: Any, chain: list[str], parents: dict[str, Any]) -> str:
    """``christophy`` if couplers drive spine coordinates, ``bruno`` if per-level ``_FE/_LB/_AR``."""
    osim = import_opensim()
    spine_coords = {parents[b].get_coordinates(i).getName() for b in chain[1:] if b in parents
                    for i in range(parents[b].numCoordinates())}
    for constraint in model.getConstraintSet():
        coupler = osim.CoordinateCouplerConstraint.safeDownCast(constraint)
        if coupler is not None and coupler.get_isEnforced() and coupler.getDependentCoordinateName() in spine_coords:
            return "christophy"
    if any(_BRUNO.match(name) for name in spine_coords):
        return "bruno"
    return "unknown"


def spine_joints(model: Any, spine: ModelSpine) -> list[tuple[str, str]]:
    """``(label, joint name)`` of the intervertebral joints with coordinates, caudal first.

    The label is ``<upper level>_<lower level>`` (a torso is named by its lowest lumped level).
    """
    parents = _parent_joint_of(model)
    level_of: dict[str, str] = {}
    for level, body in spine.body_of_level.items():
        if body not in level_of or LEVELS.index(level) < LEVELS.index(level_of[body]):
            level_of[body] = level
    out = []
    for lower, upper in zip(spine.chain[:-1], spine.chain[1:], strict=True):
        joint = parents[upper]
        if joint.numCoordinates() > 0 and lower in level_of and upper in level_of:
            out.append((f"{level_of[upper]}_{level_of[lower]}", joint.getName()))
    return out


def _level_centres(model: Any, state: Any, spine: ModelSpine, levels: tuple[str, ...]
                   ) -> tuple[FloatArray, FloatArray, float]:
    """Level centres ``(K, 3)`` and body axes ``(K, 3, 3)`` in the default pose, and the model scale."""
    parents = _parent_joint_of(model)
    chain = spine.chain
    pose = {body: frame_in_ground(model.getBodySet().get(body), state) for body in chain}
    joint_centre: dict[str, FloatArray] = {}
    for body in chain[1:]:
        joint = parents[body]
        if joint.numCoordinates() > 0:
            joint_centre[body] = frame_in_ground(joint.getChildFrame(), state)[1]
    vertebrae = [b for b in chain if not is_torso(b)]
    level_of_body_ = {b: ("S1" if b == chain[0] else level_of_body(b)) for b in vertebrae}
    ratios = []
    for lower_v, upper_v in itertools.pairwise(vertebrae):
        if lower_v in joint_centre and upper_v in joint_centre:
            ratios.append(np.linalg.norm(joint_centre[upper_v] - joint_centre[lower_v])
                          / (PITCH_MM[str(level_of_body_[upper_v])] / 1000.0))
    scale = float(np.median(ratios)) if ratios else 1.0
    centres: dict[str, FloatArray] = {}
    for body in vertebrae:
        level = str(level_of_body_[body])
        position = chain.index(body)
        upper = chain[position + 1] if position + 1 < len(chain) else None  # the next vertebra or the torso
        above = LEVELS[LEVELS.index(level) + 1] if LEVELS.index(level) + 1 < len(LEVELS) else level
        half = 0.5 * scale * PITCH_MM[above] / 1000.0
        y_axis = pose[body][0][:, 1]
        if body in joint_centre and upper is not None and upper in joint_centre:
            centres[level] = 0.5 * (joint_centre[body] + joint_centre[upper])
        elif upper is not None and upper in joint_centre:
            centres[level] = joint_centre[upper] - half * y_axis
        elif body in joint_centre:
            centres[level] = joint_centre[body] + half * y_axis
        else:
            centres[level] = pose[body][1]
    if is_torso(chain[-1]):
        torso_y = pose[chain[-1]][0][:, 1]
        last = max(centres, key=LEVELS.index)
        point = centres[last]
        for level in LEVELS[LEVELS.index(last) + 1:]:
            if spine.body_of_level.get(level) != chain[-1]:
                break
            point = point + scale * PITCH_MM[level] / 1000.0 * torso_y
            centres[level] = point
    missing = [level for level in levels if level not in centres]
    if missing:
        raise ExportError(f"model {model.getName()!r} has no body for level(s) {', '.join(missing)} "
                          f"(spine bodies: {', '.join(chain)})")
    axes = np.stack([pose[spine.body_of_level[level]][0] for level in levels])
    return np.stack([centres[level] for level in levels]), axes, scale


def _chain_to_ground(model: Any, body: str) -> list[Any]:
    """Joints from ``body`` down to ground (body's own joint first)."""
    parents = _parent_joint_of(model)
    joints = []
    current = body
    while current in parents:
        joint = parents[current]
        joints.append(joint)
        current = _parent_body(joint)
        if current == model.getGround().getName():
            break
    return joints


def _move_root(osim: Any, model: Any, root_body: str, rotation: FloatArray, translation: FloatArray
               ) -> tuple[str, bool]:
    """Compose the root joint's parent frame with ``x ↦ R x + t``; make it free if it is not."""
    chain = _chain_to_ground(model, root_body)
    if not chain or _parent_body(chain[-1]) != model.getGround().getName():
        raise ExportError(f"model {model.getName()!r}: cannot find the joint from ground to {root_body!r}")
    root = chain[-1]
    rp, tp = offset_frame_transform(root.getParentFrame())
    new_r, new_t = rotation @ rp, rotation @ tp + translation
    name = root.getName()
    if root.numCoordinates() >= 6:
        parent_name = root.getParentFrame().getName()
        for i in range(root.getPropertyByName("frames").size()):
            frame = osim.PhysicalOffsetFrame.safeDownCast(root.upd_frames(i))
            if frame is not None and frame.getName() == parent_name:
                frame.set_translation(vec3(new_t))
                frame.set_orientation(vec3(euler_xyz(new_r)))
                return name, False
    child_name = root.getChildFrame().findBaseFrame().getName()
    rc, tc = offset_frame_transform(root.getChildFrame())
    joints = model.updJointSet()
    joints.remove(joints.getIndex(name))
    free = osim.FreeJoint(f"ground_{child_name}", model.getGround(), vec3(new_t), vec3(euler_xyz(new_r)),
                          model.getBodySet().get(child_name), vec3(tc), vec3(euler_xyz(rc)))
    for i, suffix in enumerate(("rx", "ry", "rz", "tx", "ty", "tz")):
        free.upd_coordinates(i).setName(f"{child_name}_{suffix}")
    model.addJoint(free)
    return free.getName(), True


def _lock_off_chain(model: Any, marker_bodies: set[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Lock coordinates that move no marker body; disable couplers among locked coordinates only."""
    needed: set[str] = set()
    for body in marker_bodies:
        for joint in _chain_to_ground(model, body):
            needed.update(joint.get_coordinates(i).getName() for i in range(joint.numCoordinates()))
    couplers = []
    for constraint in model.getConstraintSet():
        coupler = import_opensim().CoordinateCouplerConstraint.safeDownCast(constraint)
        if coupler is None:
            continue
        names = {coupler.getDependentCoordinateName()}
        independent = coupler.getIndependentCoordinateNames()
        names.update(independent.get(i) for i in range(independent.getSize()))
        couplers.append((coupler, names))
    tied = set().union(*(names for _, names in couplers if names & needed)) if couplers else set()
    keep = needed | tied
    locked = []
    coords = model.updCoordinateSet()
    for i in range(coords.getSize()):
        coordinate = coords.get(i)
        if coordinate.getName() not in keep and not coordinate.getDefaultLocked():
            coordinate.setDefaultLocked(True)
            locked.append(coordinate.getName())
    disabled = []
    for coupler, names in couplers:
        if not names & keep and coupler.get_isEnforced():
            coupler.set_isEnforced(False)
            disabled.append(coupler.getName())
    return tuple(locked), tuple(disabled)


def _interp_rows(arc: FloatArray, knots: FloatArray, values: FloatArray) -> FloatArray:
    """Piecewise-linear interpolation of ``values (K, 3)`` at ``knots (K,)`` to ``arc (R,)``."""
    return np.stack([np.interp(arc, knots, values[:, i]) for i in range(values.shape[1])], axis=1)


def use_model_markers(model: Any, labels: tuple[str, ...], *, s1_body: str | None = None,
                      mapping: dict[str, tuple[str, str | None]] | None = None) -> AttachReport:
    """Use markers the model already carries (named like the dots, or renamed by ``mapping``:
    label → (model marker, expected body or None)); in place. No registration is done: the model's
    markers are taken as placed."""
    markers = model.updMarkerSet()
    existing = {markers.get(i).getName() for i in range(markers.getSize())}
    if mapping:
        unknown = sorted({m for m, _ in mapping.values()} - existing)
        if unknown:
            raise ExportError(f"marker map: model {model.getName()!r} has no marker(s) {', '.join(unknown[:5])}")
        for label, (marker_name, body) in mapping.items():
            marker = markers.get(marker_name)
            parent = marker.getParentFrame().findBaseFrame().getName()
            if body is not None and parent != body:
                raise ExportError(f"marker map: marker {marker_name!r} is on body {parent!r}, not {body!r}")
            if marker_name != label:
                if label in existing:
                    raise ExportError(f"marker map: the model already has a marker named {label!r}")
                marker.setName(label)
        existing = {markers.get(i).getName() for i in range(markers.getSize())}
    missing = [label for label in labels if label not in existing]
    if missing:
        raise ExportError(f"model {model.getName()!r} has no marker for {len(missing)} dot(s): "
                          f"{', '.join(missing[:5])} (use a marker map for other names)")
    for name in sorted(existing - set(labels)):
        markers.remove(markers.get(name))
    model.finalizeConnections()
    model.initSystem()
    spine = find_spine(model, s1_body)
    marker_bodies = tuple(str(markers.get(label).getParentFrame().findBaseFrame().getName()) for label in labels)
    locked, disabled = _lock_off_chain(model, set(marker_bodies))
    model.finalizeConnections()
    root = _chain_to_ground(model, spine.chain[0])
    return AttachReport(spine=spine, marker_bodies=marker_bodies, registration_rms_mm=float("nan"), scale=1.0,
                        root_joint=root[-1].getName() if root else "", root_replaced=False, locked=locked,
                        disabled_constraints=disabled)


def read_marker_map(path: Any) -> dict[str, tuple[str, str | None]]:
    """A marker-mapping CSV: ``label,marker[,body]`` per line (a header line starting ``label`` and
    ``#`` comments allowed) → label → (model marker, body or None)."""
    import csv
    from pathlib import Path

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ExportError(f"cannot read the marker map: {exc}", path=path) from None
    out: dict[str, tuple[str, str | None]] = {}
    for number, row in enumerate(csv.reader(text.splitlines()), start=1):
        cells = [c.strip() for c in row]
        if not cells or not any(cells) or cells[0].startswith("#") or (number == 1 and cells[0].lower() == "label"):
            continue
        if len(cells) not in (2, 3) or not cells[0] or not cells[1]:
            raise ExportError(f"line {number}: expected 'label,marker[,body]', got {','.join(row)!r}", path=path)
        if cells[0] in out:
            raise ExportError(f"line {number}: label {cells[0]!r} mapped twice", path=path)
        out[cells[0]] = (cells[1], cells[2] if len(cells) == 3 and cells[2] else None)
    if not out:
        raise ExportError("the marker map maps no label", path=path)
    return out


def attach_tape_markers(model: Any, shape: TapeShape, reference_m: FloatArray, layout: TapeLayout,
                        labels: tuple[str, ...], levels: tuple[str, ...], *, skin_depth_m: float,
                        s1_body: str | None = None) -> AttachReport:
    """Place one marker per dot on ``model`` and move the model onto the reference frame (in place).

    Parameters
    ----------
    model : opensim.Model
        The user's model (modified in place; finalise and initialise it afterwards).
    shape : TapeShape
        The tape in the reference frame (OpenSim frame).
    reference_m : (D, 3) ndarray
        Every dot in the reference frame.
    layout : TapeLayout
    labels : tuple of str
        Marker names (the dot labels).
    levels : tuple of str
        The levels the tape spans, caudal first.
    skin_depth_m : float
        Depth of the spine under the tape for a nominal-size spine.
    """
    osim = import_opensim()
    existing = {marker.getName() for marker in model.getMarkerSet()}
    clash = sorted(existing & set(labels))
    if clash:
        raise ExportError(f"model {model.getName()!r} already has markers named {', '.join(clash[:5])}; use "
                          "them with --model-markers (or map them with --marker-map)")
    model.finalizeConnections()
    state = model.initSystem()
    spine = find_spine(model, s1_body)
    centres, axes, scale = _level_centres(model, state, spine, levels)
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    model_arc = np.concatenate([[0.0], np.cumsum(steps)])
    row_model_arc = shape.row_arc_m / shape.length_m * model_arc[-1]
    joint_arc = 0.5 * (model_arc[:-1] + model_arc[1:])
    row_level = np.searchsorted(joint_arc, row_model_arc, side="right")
    on_spine = _interp_rows(row_model_arc, model_arc, centres)
    tangent = _interp_rows(row_model_arc, model_arc, np.gradient(centres, model_arc, axis=0))
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    right = _interp_rows(row_model_arc, model_arc, axes[:, :, 2])
    right -= np.sum(right * tangent, axis=1, keepdims=True) * tangent
    right /= np.linalg.norm(right, axis=1, keepdims=True)
    anterior = np.cross(tangent, right)
    depth = skin_depth_m * scale
    targets = on_spine - depth * anterior
    lateral_targets = targets + LATERAL_LEVER_M * right
    source = np.concatenate([shape.row_centres_m, shape.row_centres_m + LATERAL_LEVER_M * shape.row_right])
    target = np.concatenate([targets, lateral_targets])
    rotation, translation = kabsch(source, target)
    rms_mm = float(np.sqrt(np.mean(np.sum((source @ rotation.T + translation - target) ** 2, axis=1))) * 1000)
    placed = np.asarray(reference_m, dtype=float) @ rotation.T + translation
    dot_level = row_level[layout.rows - 1]
    marker_bodies = tuple(spine.body_of_level[levels[k]] for k in dot_level)
    poses = {name: frame_in_ground(model.getBodySet().get(name), state) for name in set(marker_bodies)}
    for label, body_name, point in zip(labels, marker_bodies, placed, strict=True):  # adding invalidates state
        r_body, p_body = poses[body_name]
        model.addMarker(osim.Marker(label, model.getBodySet().get(body_name), vec3(r_body.T @ (point - p_body))))
    root_joint, replaced = _move_root(osim, model, spine.chain[0], rotation.T, -rotation.T @ translation)
    model.finalizeConnections()
    locked, disabled = _lock_off_chain(model, set(marker_bodies))
    model.finalizeConnections()
    return AttachReport(spine=spine, marker_bodies=marker_bodies, registration_rms_mm=rms_mm, scale=scale,
                        root_joint=root_joint, root_replaced=replaced, locked=locked,
                        disabled_constraints=disabled)
