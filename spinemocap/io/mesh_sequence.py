"""Reading a user's mesh sequence: a folder of per-frame OBJ/PLY files with one topology, or an
``.npz`` holding ``vertices`` (T, V, 3) and ``faces`` (F, 3|4).

Files are read in name order. Coordinates are converted into the capture's world frame (metres,
Z up, the back facing −Y where the cameras are) with ``up``/``back`` axis names and ``scale``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.errors import UsageError

FloatArray = NDArray[np.float64]
AXES = {"+x": (1.0, 0, 0), "-x": (-1.0, 0, 0), "+y": (0, 1.0, 0), "-y": (0, -1.0, 0), "+z": (0, 0, 1.0),
        "-z": (0, 0, -1.0)}


@dataclass(frozen=True, slots=True, eq=False)
class MeshSequence:
    """``vertices_m`` (T, V, 3) in the world frame and ``faces`` (F, 3|4) int."""

    vertices_m: FloatArray
    faces: NDArray[np.int64]
    source: Path


def _read_obj(path: Path) -> tuple[FloatArray, NDArray[np.int64]]:
    verts, faces = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
            faces.append([i - 1 if i > 0 else len(verts) + i for i in idx])
    if not verts or not faces:
        raise UsageError(f"{path}: no vertices or faces")
    lens = {len(f) for f in faces}
    if not lens <= {3, 4} or len(lens) != 1:
        raise UsageError(f"{path}: faces must be all triangles or all quads")
    return np.array(verts, dtype=float), np.array(faces, dtype=np.int64)


def _read_ply(path: Path) -> tuple[FloatArray, NDArray[np.int64]]:
    try:
        import trimesh
    except ImportError:
        raise UsageError(f"{path}: reading PLY needs trimesh (pip install trimesh); OBJ and .npz need nothing") from None
    mesh: Any = trimesh.load(path, process=False, force="mesh")
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _world(vertices: FloatArray, up: str, back: str, scale: float) -> FloatArray:
    if up not in AXES or back not in AXES:
        raise UsageError(f"mesh axes must be one of {', '.join(AXES)}; got up={up!r}, back={back!r}")
    u, b = np.array(AXES[up]), np.array(AXES[back])
    if abs(u @ b) > 0:
        raise UsageError(f"mesh up {up} and back {back} must be different axes")
    # rows: world Y = −back, Z = up, X = Y × Z (right-handed)
    rot = np.stack([np.cross(-b, u), -b, u])
    return scale * np.asarray(vertices, dtype=float) @ rot.T


def load_mesh_sequence(path: str | Path, *, up: str = "+z", back: str = "-y", scale: float = 1.0) -> MeshSequence:
    """Read a mesh sequence (see the module docstring); raises :class:`UsageError` on bad input."""
    p = Path(path)
    if p.is_file() and p.suffix == ".npz":
        with np.load(p) as data:
            if "vertices" not in data or "faces" not in data:
                raise UsageError(f"{p}: an .npz mesh sequence needs arrays 'vertices' (T, V, 3) and 'faces' (F, 3)")
            verts, faces = np.asarray(data["vertices"], dtype=float), np.asarray(data["faces"], dtype=np.int64)
        if verts.ndim != 3 or verts.shape[2] != 3:
            raise UsageError(f"{p}: 'vertices' must be (T, V, 3), got {verts.shape}")
    elif p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in (".obj", ".ply"))
        if not files:
            raise UsageError(f"{p}: no .obj or .ply files")
        frames: list[FloatArray] = []
        first: NDArray[np.int64] | None = None
        for f in files:
            v, fc = _read_obj(f) if f.suffix.lower() == ".obj" else _read_ply(f)
            if first is None:
                first = fc
            elif fc.shape != first.shape or not np.array_equal(fc, first) or len(v) != len(frames[0]):
                raise UsageError(f"{f}: topology differs from {files[0].name} (all frames need the same faces)")
            frames.append(v)
        assert first is not None
        faces = first
        verts = np.stack(frames)
    else:
        raise UsageError(f"{p}: not a folder of OBJ/PLY files nor an .npz file")
    if faces.ndim != 2 or faces.shape[1] not in (3, 4) or faces.min() < 0 or faces.max() >= verts.shape[1]:
        raise UsageError(f"{p}: faces must be (F, 3) or (F, 4) indices into the {verts.shape[1]} vertices")
    world = np.stack([_world(v, up, back, scale) for v in verts])
    return MeshSequence(vertices_m=world, faces=faces, source=p)
