"""Comparisons that reproduce the paper's experiments (docs/comparisons.md).

* :mod:`~spinemocap.compare.mesh_registration` — closest point on a triangle mesh (face +
  barycentric coordinates + offset), carried over frames with consistent vertex ids;
* :mod:`~spinemocap.compare.mesh_file` — mesh sequences from ``.npz``, synthetic ground truth,
  or SMPL parameters (optional);
* :mod:`~spinemocap.compare.mesh_compare` — tracked dots against mesh-implied dots;
* :mod:`~spinemocap.compare.planes` — the 1/2/3-plane baselines (one-sided Hausdorff);
* :mod:`~spinemocap.compare.body_model`, :mod:`~spinemocap.compare.markers`,
  :mod:`~spinemocap.compare.mosh_fit` — the MoSh-style fit of a body model (plugin kind
  ``body_model``: anny, smplx) to torso markers, the tape carried by it;
* :mod:`~spinemocap.compare.mosh` — the older emulation (a smooth field on the true mesh), secondary;
* :mod:`~spinemocap.compare.paper`, :mod:`~spinemocap.compare.paper_realistic` and
  :mod:`~spinemocap.compare.tables` — the paper's tables (procedural and anny captures).
"""

from spinemocap.compare.mesh_compare import MeshComparison, compare_with_mesh, register_dots
from spinemocap.compare.mesh_file import MeshSequence, read_mesh_sequence
from spinemocap.compare.mesh_registration import (
    SurfaceRegistration,
    closest_points_on_mesh,
    propagate,
    register_points,
)
from spinemocap.compare.planes import (
    PlaneBaseline,
    fit_planes,
    keypoints_from_dots,
    keypoints_from_mesh,
    plane_baseline,
)

__all__ = ["MeshComparison", "MeshSequence", "PlaneBaseline", "SurfaceRegistration", "closest_points_on_mesh",
           "compare_with_mesh", "fit_planes", "keypoints_from_dots", "keypoints_from_mesh", "plane_baseline",
           "propagate", "read_mesh_sequence", "register_dots", "register_points"]
