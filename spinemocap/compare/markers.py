"""The MoSh-style marker set: standard Vicon/MoSh torso markers placed on a body model's surface.

**Marker set** (:data:`MARKER_SET`, 21 markers, Plug-in Gait upper-body names plus the MoSh/CMU
shoulder and flank markers). Each marker is a ray: from a point inside the neutral body, built
from the model's skeleton (:data:`~spinemocap.compare.body_model.ANCHORS`), in a direction of
the body's axes; the marker is the ray's first hit on the neutral surface, stored as a face and
barycentric coordinates, so that it moves with the skin on every shape and pose. With ``H`` the
hip centre, ``N`` the base of the neck, the trunk ``S(f) = H + f (N − H)``, ``w`` the shoulder
half-width and ``h_x`` a hip joint:

===========  ===============================  ==========  =====================================
marker       from                             towards     landmark
===========  ===============================  ==========  =====================================
C7           N                                back        7th cervical spinous process
T10          S(0.60)                          back        10th thoracic spinous process
CLAV         S(0.93)                          front       jugular notch
STRN         S(0.60)                          front       xiphoid process
RBAK         S(0.80) + 0.5 w right            back        middle of the right scapula
L/RSHO       shoulder + 0.1 (N − shoulder)    up          acromio-clavicular joint
L/RFSH       shoulder                         front       front of the shoulder
L/RBSH       shoulder                         back        back of the shoulder
L/RUPA       (shoulder + elbow) / 2           outwards    upper arm, lateral
L/RASI       H + 1.2 (h_x − H) + 0.2 L up     front       anterior superior iliac spine
L/RPSI       H + 0.45 (h_x − H) + 0.3 L up    back        posterior superior iliac spine
L/RFLK       S(0.35)                          outwards    flank, above the iliac crest
L/RRIB       S(0.60)                          outwards    lateral ribs (about the 10th)
===========  ===============================  ==========  =====================================

(``L = |N − H|``.) A marker's centre is taken on the skin (no marker radius), and C7 and T10 lie
on the tape when it runs over the spine (a marker stuck on the tape). The fit does not move the
markers on the body (MoSh also estimates the marker placement; this fit keeps the landmark
placement of the neutral body).

**Marker files** (:func:`read_marker_csv`): ``frame,marker,x,y,z`` per line (header optional,
``#`` comments), positions in the track's world frame, unit chosen by the caller.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.compare.body_model import BodyModel
from spinemocap.errors import InputError

FloatArray = NDArray[np.float64]

# name: (anchor recipe, direction); recipes are evaluated by _anchor_point
MARKER_SET: dict[str, tuple[tuple[str, float], str]] = {
    "C7": (("trunk", 1.0), "back"),
    "T10": (("trunk", 0.60), "back"),
    "CLAV": (("trunk", 0.93), "front"),
    "STRN": (("trunk", 0.60), "front"),
    "RBAK": (("scapula_r", 0.80), "back"),
    "LSHO": (("acromion_l", 0.1), "up"), "RSHO": (("acromion_r", 0.1), "up"),
    "LFSH": (("shoulder_l", 0.0), "front"), "RFSH": (("shoulder_r", 0.0), "front"),
    "LBSH": (("shoulder_l", 0.0), "back"), "RBSH": (("shoulder_r", 0.0), "back"),
    "LUPA": (("upper_arm_l", 0.5), "left"), "RUPA": (("upper_arm_r", 0.5), "right"),
    "LASI": (("asis_l", 0.0), "front"), "RASI": (("asis_r", 0.0), "front"),
    "LPSI": (("psis_l", 0.0), "back"), "RPSI": (("psis_r", 0.0), "back"),
    "LFLK": (("trunk", 0.35), "left"), "RFLK": (("trunk", 0.35), "right"),
    "LRIB": (("trunk", 0.60), "left"), "RRIB": (("trunk", 0.60), "right"),
}
MARKER_NAMES: tuple[str, ...] = tuple(MARKER_SET)
MIN_MARKERS = 6


@dataclass(frozen=True, slots=True, eq=False)
class MarkerPlacement:
    """Markers on a body model's surface: ``vertex_ids (M, 3)`` of their faces, ``barycentric (M, 3)``."""

    names: tuple[str, ...]
    vertex_ids: NDArray[np.int64]
    barycentric: FloatArray
    model: str

    def positions(self, vertices: Any) -> Any:
        """Marker positions ``(..., M, 3)`` on vertices ``(..., V, 3)`` (numpy or torch)."""
        tri = vertices[..., self.vertex_ids, :]  # (..., M, 3, 3)
        if isinstance(vertices, np.ndarray):
            return np.einsum("mk,...mki->...mi", self.barycentric, tri)
        import torch

        return torch.einsum("mk,...mki->...mi", torch.as_tensor(self.barycentric, dtype=vertices.dtype), tri)

    def subset(self, names: tuple[str, ...]) -> MarkerPlacement:
        rows = [self.names.index(n) for n in names]
        return MarkerPlacement(tuple(names), self.vertex_ids[rows], self.barycentric[rows], self.model)


def _anchor_point(recipe: tuple[str, float], a: dict[str, FloatArray], up: FloatArray, left: FloatArray) -> FloatArray:
    kind, f = recipe
    hip = (a["hip_l"] + a["hip_r"]) / 2
    neck = a["neck_base"]
    length = float(np.linalg.norm(neck - hip))
    half_width = float(np.linalg.norm(a["shoulder_l"] - a["shoulder_r"])) / 2
    side = kind[-1]
    if kind == "trunk":
        return hip + f * (neck - hip)
    if kind == "scapula_r":
        return hip + f * (neck - hip) - 0.5 * half_width * left
    if kind.startswith("acromion"):
        s = a[f"shoulder_{side}"]
        return s + f * (neck - s)
    if kind.startswith("shoulder"):
        return a[f"shoulder_{side}"]
    if kind.startswith("upper_arm"):
        return (1 - f) * a[f"shoulder_{side}"] + f * a[f"elbow_{side}"]
    if kind.startswith("asis"):
        return hip + 1.2 * (a[f"hip_{side}"] - hip) + 0.2 * length * up
    if kind.startswith("psis"):
        return hip + 0.45 * (a[f"hip_{side}"] - hip) + 0.3 * length * up
    raise ValueError(f"unknown marker anchor {kind!r}")


def first_hits(origins: FloatArray, directions: FloatArray, vertices: FloatArray,
               faces: NDArray[np.int64]) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
    """First intersection of each ray with the mesh (Möller–Trumbore over all faces).

    Returns face ids (R,) (−1: no hit), barycentric (R, 3) and distances (R,) (inf: no hit).
    """
    tri = np.asarray(vertices, dtype=float)[faces]  # (F, 3, 3)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    ids = np.full(len(origins), -1, dtype=np.int64)
    bary = np.zeros((len(origins), 3))
    dist = np.full(len(origins), np.inf)
    for r, (o, d) in enumerate(zip(np.asarray(origins, float), np.asarray(directions, float), strict=True)):
        p = np.cross(d, e2)
        det = np.einsum("fi,fi->f", e1, p)
        ok = np.abs(det) > 1e-14
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - tri[:, 0]
        u = np.einsum("fi,fi->f", s, p) * inv
        q = np.cross(s, e1)
        v = np.einsum("i,fi->f", d, q) * inv
        t = np.einsum("fi,fi->f", e2, q) * inv
        hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)
        if hit.any():
            k = int(np.flatnonzero(hit)[np.argmin(t[hit])])
            ids[r], dist[r] = k, t[k]
            bary[r] = 1 - u[k] - v[k], u[k], v[k]
    return ids, bary, dist


def place_markers(model: BodyModel, names: tuple[str, ...] = MARKER_NAMES) -> MarkerPlacement:
    """The markers ``names`` of :data:`MARKER_SET` on ``model``'s neutral surface (module docstring)."""
    import torch

    unknown = [n for n in names if n not in MARKER_SET]
    if unknown:
        raise InputError(f"unknown markers {', '.join(unknown)}; the marker set is {', '.join(MARKER_NAMES)}")
    axes = model.axes
    anchors = model.anchors()
    towards = {"back": axes.back, "front": -axes.back, "up": axes.up, "left": axes.left, "right": -axes.left}
    origins = np.stack([_anchor_point(MARKER_SET[n][0], anchors, axes.up, axes.left) for n in names])
    directions = np.stack([towards[MARKER_SET[n][1]] for n in names])
    pose_mean, _ = model.pose_prior()
    with torch.no_grad():
        neutral = model.vertices(torch.as_tensor(model.neutral_shape(), dtype=torch.float64),
                                 torch.zeros((1, *pose_mean.shape), dtype=torch.float64))[0].numpy()
    faces = np.asarray(model.faces, dtype=np.int64)
    face_ids, bary, _ = first_hits(origins, directions, neutral, faces)
    missed = [n for n, f in zip(names, face_ids, strict=True) if f < 0]
    if missed:
        raise InputError(f"body model {model.name!r}: no surface along the rays of markers {', '.join(missed)}")
    return MarkerPlacement(tuple(names), faces[face_ids], bary, model.name)


@dataclass(frozen=True, slots=True, eq=False)
class MarkerTrajectories:
    """Observed markers: ``positions_m (T, M, 3)`` (NaN where a marker is missing) at ``frames (T,)``."""

    frames: NDArray[np.int64]
    names: tuple[str, ...]
    positions_m: FloatArray
    source: str


_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}


def read_marker_csv(path: str | Path, *, unit: str = "mm") -> MarkerTrajectories:
    """Markers from a CSV ``frame,marker,x,y,z`` (module docstring); unknown marker names are an error."""
    p = Path(path)
    if unit not in _UNITS:
        raise InputError(f"unknown unit {unit!r}; choose one of: m, cm, mm")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {p}: {exc}") from None
    rows: list[tuple[int, str, float, float, float]] = []
    for number, row in enumerate(csv.reader(line for line in text.splitlines()
                                             if line.strip() and not line.lstrip().startswith("#")), 1):
        if number == 1 and row and row[0].strip().lower() == "frame":
            continue
        if len(row) != 5:
            raise InputError(f"{p}: row {number}: expected frame,marker,x,y,z, got {len(row)} fields")
        try:
            x, y, z = (float(v) * _UNITS[unit] for v in row[2:])
            rows.append((int(row[0]), row[1].strip(), x, y, z))
        except ValueError:
            raise InputError(f"{p}: row {number}: frame must be an integer and x, y, z numbers") from None
    if not rows:
        raise InputError(f"{p}: no markers")
    unknown = sorted({r[1] for r in rows} - set(MARKER_SET))
    if unknown:
        raise InputError(f"{p}: unknown markers {', '.join(unknown)}; the marker set is {', '.join(MARKER_NAMES)}")
    frames = np.unique([r[0] for r in rows])
    names = tuple(n for n in MARKER_NAMES if any(r[1] == n for r in rows))
    if len(names) < MIN_MARKERS:
        raise InputError(f"{p}: {len(names)} markers; the fit needs at least {MIN_MARKERS}")
    out = np.full((len(frames), len(names), 3), np.nan)
    row_of = {f: i for i, f in enumerate(frames)}
    for f, n, x, y, z in rows:
        out[row_of[f], names.index(n)] = (x, y, z)
    return MarkerTrajectories(frames.astype(np.int64), names, out, f"marker file {p.name}")


def markers_from_ground_truth(session: str | Path, *, noise_mm: float = 1.0, soft_tissue_mm: float = 0.0,
                              seed: int = 0, frames: NDArray[np.int64] | None = None,
                              names: tuple[str, ...] = MARKER_NAMES) -> MarkerTrajectories:
    """Markers on the true body surface of an anny-rendered synthetic capture.

    The markers are placed on anny's neutral body (:func:`place_markers`) and read on the
    capture's ground-truth mesh by the same vertex ids (the capture's mesh is anny's refined by
    Loop subdivision, which keeps the coarse vertices first), plus isotropic Gaussian noise
    ``noise_mm`` and, optionally, a soft-tissue artefact: each marker slides by
    ``soft_tissue_mm · sin(2π f t + ϕ)`` along a random direction tangent to its triangle
    (``f`` ∈ U(0.5, 1.5) Hz, ``ϕ`` ∈ U(0, 2π); seeded).
    """
    from spinemocap.io.ground_truth import load_ground_truth

    gt = load_ground_truth(session)
    if gt.meta.capture.get("body") != "anny":
        raise InputError(f"{session}: markers from the ground truth need a capture of the anny body "
                         "(spinemocap synth --body anny); give --markers FILE for other recordings")
    from spinemocap.compare.body_model import load_body_model

    placement = place_markers(load_body_model("anny"), names)
    rows = np.arange(gt.n_frames) if frames is None else np.asarray(frames, dtype=np.int64)
    vertices = np.asarray(gt.mesh_vertices_m[rows], dtype=float)
    if vertices.shape[1] <= int(placement.vertex_ids.max()):
        raise InputError(f"{session}: the ground-truth mesh is not anny's topology")
    tri = vertices[:, placement.vertex_ids]  # (T, M, 3, 3)
    markers = np.einsum("mk,tmki->tmi", placement.barycentric, tri)
    rng = np.random.default_rng([seed, 0x305])
    markers = markers + rng.normal(0.0, noise_mm / 1000.0, markers.shape)
    if soft_tissue_mm > 0:
        normal = np.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])
        normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
        direction = rng.normal(size=(len(names), 3))
        tangent = direction[None] - np.sum(direction[None] * normal, axis=-1, keepdims=True) * normal
        tangent /= np.maximum(np.linalg.norm(tangent, axis=-1, keepdims=True), 1e-300)
        freq, phase = rng.uniform(0.5, 1.5, len(names)), rng.uniform(0, 2 * np.pi, len(names))
        times = rows / gt.rate_hz
        slide = soft_tissue_mm / 1000.0 * np.sin(2 * np.pi * freq[None] * times[:, None] + phase[None])
        markers = markers + slide[..., None] * tangent
    extra = f", {soft_tissue_mm:g} mm soft-tissue sliding" if soft_tissue_mm else ""
    return MarkerTrajectories(rows.astype(np.int64), tuple(names), np.asarray(markers),
                              f"ground-truth surface + {noise_mm:g} mm noise{extra}")
