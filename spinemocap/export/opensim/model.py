"""Building the generated OpenSim spine model from a :class:`SpineGeometry`.

The model (Bruno-style names, OpenSim axes X anterior, Y up, Z right):

* bodies ``sacrum``, ``lumbar5`` … ``lumbar1``, ``thoracic12`` … (the levels the tape spans);
* ``ground_sacrum``: a FreeJoint (coordinates ``sacrum_rx/ry/rz`` body-fixed X-Y-Z rotations,
  ``sacrum_tx/ty/tz``) whose parent frame is the root's reference pose, so all coordinates are 0 in
  the reference frame;
* per intervertebral joint ``<upper>_<lower>_IVDjnt`` a CustomJoint with rotations, in this order,
  ``<upper>_<lower>_FE`` about −Z (positive = flexion), ``…_LB`` about X (positive = bending to the
  right), ``…_AR`` about −Y (positive = rotation to the right); ranges ±1.5 × the segmental range of
  motion (not clamped);
* one marker per tape dot, named by its label, on the body under its row;
* ``spine_dof="coupled"``: CoordinateCouplerConstraints make every level's LB (AR) the lowest
  joint's LB (AR) times the ratio of their ranges of motion (Christophy-style coupling); FE stays
  free per level.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from spinemocap.export.opensim.spine_geometry import SpineGeometry
from spinemocap.export.opensim.spine_levels import ROM_DEG
from spinemocap.export.opensim.util import euler_xyz, import_opensim, vec3

SpineDof = Literal["free", "regularised", "coupled"]
SPINE_DOFS: tuple[str, ...] = ("free", "regularised", "coupled")
MOTIONS: tuple[str, ...] = ("FE", "LB", "AR")
AXES: dict[str, tuple[float, float, float]] = {"FE": (0.0, 0.0, -1.0), "LB": (1.0, 0.0, 0.0), "AR": (0.0, -1.0, 0.0)}
ROOT_COORDINATES: tuple[str, ...] = ("sacrum_rx", "sacrum_ry", "sacrum_rz", "sacrum_tx", "sacrum_ty", "sacrum_tz")
_SEGMENT_MASS_KG = 1.0
_SEGMENT_INERTIA = 0.002


def _body(osim: Any, name: str) -> Any:
    body = osim.Body(name, _SEGMENT_MASS_KG, osim.Vec3(0), osim.Inertia(_SEGMENT_INERTIA, _SEGMENT_INERTIA,
                                                                      _SEGMENT_INERTIA))
    body.attachGeometry(osim.Ellipsoid(0.02, 0.012, 0.025))
    return body


def _spatial_transform(osim: Any, coordinate_names: tuple[str, str, str]) -> Any:
    transform = osim.SpatialTransform()
    for i, (name, motion) in enumerate(zip(coordinate_names, MOTIONS, strict=True)):
        axis = transform.updTransformAxis(i)
        axis.setCoordinateNames(osim.ArrayStr(name, 1))
        axis.setAxis(osim.Vec3(*AXES[motion]))
        axis.set_function(osim.LinearFunction(1.0, 0.0))  # set_function copies (setFunction adopts)
    for i in range(3, 6):
        transform.updTransformAxis(i).set_function(osim.Constant(0.0))
    return transform


def coordinate_names(joint: str) -> tuple[str, str, str]:
    """``(<joint>_FE, <joint>_LB, <joint>_AR)``."""
    fe, lb, ar = (f"{joint}_{motion}" for motion in MOTIONS)
    return fe, lb, ar


def generate_spine_model(geometry: SpineGeometry, labels: tuple[str, ...], *, spine_dof: SpineDof = "regularised",
                         name: str = "spinemocap_spine", markers: bool = True) -> Any:
    """Build the OpenSim model (finalised, not yet initialised) described in the module docstring.

    ``markers=False`` leaves the tape markers out (a bare Bruno-style spine).
    """
    osim = import_opensim()
    model = osim.Model()
    model.setName(name)
    model.set_gravity(osim.Vec3(0, -9.80665, 0))
    bodies = []
    for body_name in geometry.body_names:
        body = _body(osim, body_name)
        model.addBody(body)
        bodies.append(body)
    root = osim.FreeJoint("ground_sacrum", model.getGround(), vec3(geometry.origins_m[0]),
                          vec3(euler_xyz(geometry.axes[0])), bodies[0], osim.Vec3(0), osim.Vec3(0))
    for i, coord_name in enumerate(ROOT_COORDINATES):
        root.upd_coordinates(i).setName(coord_name)
    model.addJoint(root)
    locations, rotations = geometry.relative_joint_frames()
    for k, joint in enumerate(geometry.joint_names):
        names = coordinate_names(joint)
        custom = osim.CustomJoint(f"{joint}_IVDjnt", bodies[k], vec3(locations[k]), vec3(euler_xyz(rotations[k])),
                                  bodies[k + 1], osim.Vec3(0), osim.Vec3(0), _spatial_transform(osim, names))
        model.addJoint(custom)
    model.finalizeFromProperties()  # creates the CustomJoints' coordinates
    coordinates = model.updCoordinateSet()
    for joint, upper in zip(geometry.joint_names, geometry.levels[1:], strict=True):
        for coord_name, half in zip(coordinate_names(joint), ROM_DEG[upper], strict=True):
            coordinate = coordinates.get(coord_name)
            limit = float(np.deg2rad(1.5 * half))
            coordinate.setRangeMin(-limit)
            coordinate.setRangeMax(limit)
            coordinate.setDefaultValue(0.0)
            coordinate.setDefaultClamped(False)
    if markers:
        for label, body_index, location in zip(labels, geometry.marker_body, geometry.marker_location_m,
                                               strict=True):
            model.addMarker(osim.Marker(label, bodies[int(body_index)], vec3(location)))
    if spine_dof == "coupled":
        _add_couplers(osim, model, geometry)
    model.finalizeConnections()
    return model


def coupling_ratios(geometry: SpineGeometry) -> dict[str, tuple[float, float]]:
    """Per joint, LB and AR as multiples of the lowest joint's (ratio of ranges of motion)."""
    base = ROM_DEG[geometry.levels[1]]
    return {joint: (ROM_DEG[upper][1] / base[1], ROM_DEG[upper][2] / base[2])
            for joint, upper in zip(geometry.joint_names, geometry.levels[1:], strict=True)}


def _add_couplers(osim: Any, model: Any, geometry: SpineGeometry) -> None:
    ratios = coupling_ratios(geometry)
    lowest = geometry.joint_names[0]
    for joint in geometry.joint_names[1:]:
        for m, motion in enumerate(("LB", "AR")):
            coupler = osim.CoordinateCouplerConstraint()
            coupler.setName(f"{joint}_{motion}_con")
            coupler.setIndependentCoordinateNames(osim.ArrayStr(f"{lowest}_{motion}", 1))
            coupler.setDependentCoordinateName(f"{joint}_{motion}")
            function = osim.LinearFunction(ratios[joint][m], 0.0)
            function.thisown = False  # setFunction may adopt the pointer: never let Python free it
            coupler.setFunction(function)
            model.addConstraint(coupler)
