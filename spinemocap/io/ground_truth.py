"""Ground-truth files of synthetic captures (schema: ``schemas/ground_truth.schema.json``).

Layout, next to the session's ``calibration.toml`` and ``images/`` (or ``videos/``)::

    SESSION/ground_truth/
      ground_truth.json        metadata (GroundTruthModel): labels, cameras, rate, units, definitions
      arrays.npz               numeric arrays (names, shapes and dtypes listed in the metadata)
      layout.json              the tape layout used (layout schema)
      calibration_true.toml    the calibration the images were rendered with (the session's
                               calibration.toml may be deliberately off from it)
      masks/<camera>/<frame:06d>.png   tape masks per camera and frame (0 / 255, holes included)

Arrays (T frames, D dots, C cameras, V mesh vertices, F faces, B balls):

=====================  =============  =======  ======================================================
name                   shape          dtype    meaning
=====================  =============  =======  ======================================================
``dots_m``             (T, D, 3)      float64  hole centres on the tape's outer surface, world metres
``normals``            (T, D, 3)      float64  outward unit tape normals at the hole centres
``projected_px``       (T, D, C, 2)   float64  where the hole centre is in camera C's image: projected
                                               with the true calibration (``calibration_true.toml``)
                                               at the camera's capture time (its desync offset and,
                                               with a rolling shutter, its row's time); distorted
                                               pixels, NaN behind the camera
``visible``            (T, D, C)      bool     ``in_image & facing & unoccluded``
``in_image``           (T, D, C)      bool     projected centre inside the image
``facing``             (T, D, C)      bool     angle between normal and view ray below ``max_view_angle_deg``
``unoccluded``         (T, D, C)      bool     the rendered id at the centre is this hole (nothing in front)
``mesh_vertices_m``    (T, V, 3)      float32  torso surface mesh, consistent vertex ids over frames
``mesh_faces``         (F, 3)         int32    its triangles (counter-clockwise seen from outside)
``mesh_material_sa``   (V, 2)         float64  material coordinates (s, a) of the vertices
``dots_material_sa``   (D, 2)         float64  material coordinates of the hole centres
``ball_centres_m``     (T, B, 3)      float32  occluding balls' centres (B may be 0)
``ball_radii_m``       (B,)           float32  their radii
``dots_material_sa_t`` (T, D, 2)      float64  the holes' material coordinates per frame (skin sliding)
``camera_time_offsets_s`` (C,)        float64  each camera's sub-frame offset (desync)
``blur_px``            (T, D, C)      float64  image path length of each hole during the exposure
``renders_per_image``  (T, C)         int32    renders integrated into each image
=====================  =============  =======  ======================================================
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from spinemocap._arrays import set_frozen
from spinemocap.errors import TrackFileError
from spinemocap.geometry import Rig
from spinemocap.io._files import validation_message
from spinemocap.io.atomic import write_atomic, write_text_atomic

GT_DIRNAME = "ground_truth"
META_NAME = "ground_truth.json"
ARRAYS_NAME = "arrays.npz"
MASKS_DIRNAME = "masks"
LAYOUT_NAME = "layout.json"
FORMAT_NAME = "spinemocap-ground-truth"
FORMAT_VERSION = 1
MAX_META_BYTES = 20_000_000
MAX_ARRAYS_BYTES = 8_000_000_000
MAX_FRAMES = 1_000_000

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class ArraySpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    shape: list[int] = Field(description="array shape")
    dtype: str = Field(description="numpy dtype name")
    description: str = ""


class GroundTruthModel(BaseModel):
    """``ground_truth/ground_truth.json`` of a synthetic capture."""

    model_config = ConfigDict(extra="forbid", title="spinemocap ground truth")
    format: Literal["spinemocap-ground-truth"] = "spinemocap-ground-truth"
    version: Literal[1] = 1
    generator: str = Field(description="program and version that wrote the capture")
    units: Literal["m"] = Field("m", description="units of all lengths in arrays.npz")
    up_axis: Literal["+Z"] = "+Z"
    rate_hz: float = Field(gt=0)
    n_frames: int = Field(ge=1, le=MAX_FRAMES)
    labels: list[str] = Field(min_length=1, description="dot labels, axis D of the arrays")
    camera_names: list[str] = Field(min_length=1, description="camera names, axis C, as in calibration.toml")
    image_sizes_px: list[tuple[int, int]] = Field(description="(width, height) per camera")
    layout_name: str
    layout_file: str = LAYOUT_NAME
    arrays_file: str = ARRAYS_NAME
    mask_pattern: str = Field(f"{MASKS_DIRNAME}/{{camera}}/{{frame:06d}}.png",
                              description="tape mask PNG per camera and frame, relative to ground_truth/")
    max_view_angle_deg: float = Field(description="'facing': angle between the normal and the view ray below this")
    dot_definition: str = "centre of the hole on the tape's outer surface (skin + tape thickness along the normal)"
    visibility_definition: str = ("in_image & facing & unoccluded; unoccluded = the renderer's id at the "
                                  "pixel of the ideal projection is this hole (self-occlusion and balls)")
    true_calibration_file: str | None = Field(
        None, description="the calibration the images were rendered with, relative to ground_truth/ (the "
        "session's calibration.toml may be deliberately off from it, see capture.calibration_error_px); "
        "null in captures older than this field, which were rendered with calibration.toml itself")
    arrays: dict[str, ArraySpec] = Field(description="contents of arrays.npz")
    capture: dict[str, str | int | float | bool | list[float]] = Field(
        default_factory=dict, description="generator settings: preset, seed, motion, occluders, colours, ...")
    visibility_table: dict[str, int] = Field(
        default_factory=dict, description="dot-frames seen by 0, 1, 2, 3, 4+ cameras")


def ground_truth_schema() -> dict[str, object]:
    """The JSON Schema of :class:`GroundTruthModel` (written to ``schemas/ground_truth.schema.json``)."""
    return GroundTruthModel.model_json_schema()


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Ground truth of a capture, loaded by :func:`load_ground_truth`. Arrays are read-only.

    Parameters
    ----------
    labels : tuple of str, (D,)
    rate_hz : float
    camera_names : tuple of str, (C,)
    dots_m, normals : (T, D, 3)
    visible, in_image, facing, unoccluded : (T, D, C) bool
    projected_px : (T, D, C, 2) distorted pixels
    mesh_vertices_m : (T, V, 3)
    mesh_faces : (F, 3) int
    ball_centres_m : (T, B, 3); ball_radii_m : (B,)
    directory : the ``ground_truth`` folder
    meta : the validated metadata
    """

    labels: tuple[str, ...]
    rate_hz: float
    camera_names: tuple[str, ...]
    dots_m: FloatArray
    normals: FloatArray
    visible: BoolArray
    in_image: BoolArray
    facing: BoolArray
    unoccluded: BoolArray
    projected_px: FloatArray
    mesh_vertices_m: NDArray[np.float32]
    mesh_faces: NDArray[np.int32]
    ball_centres_m: NDArray[np.float32]
    ball_radii_m: NDArray[np.float32]
    directory: Path
    meta: GroundTruthModel = field(repr=False)

    def __post_init__(self) -> None:
        t, d = len(self.dots_m), len(self.labels)
        c = len(self.camera_names)
        set_frozen(self, "dots_m", self.dots_m, shape=(t, d, 3))
        set_frozen(self, "normals", self.normals, shape=(t, d, 3))
        for name in ("visible", "in_image", "facing", "unoccluded"):
            set_frozen(self, name, getattr(self, name), dtype=bool, shape=(t, d, c))
        set_frozen(self, "projected_px", self.projected_px, shape=(t, d, c, 2))
        set_frozen(self, "mesh_vertices_m", self.mesh_vertices_m, dtype=np.float32, shape=(t, None, 3))
        set_frozen(self, "mesh_faces", self.mesh_faces, dtype=np.int32, shape=(None, 3))
        set_frozen(self, "ball_centres_m", self.ball_centres_m, dtype=np.float32, shape=(t, None, 3))
        set_frozen(self, "ball_radii_m", self.ball_radii_m, dtype=np.float32, shape=(None,))

    @property
    def n_frames(self) -> int:
        return len(self.dots_m)

    def camera_index(self, camera: str | int) -> int:
        if isinstance(camera, int):
            if not 0 <= camera < len(self.camera_names):
                raise TrackFileError(f"camera index {camera} out of range 0..{len(self.camera_names) - 1}")
            return camera
        if camera not in self.camera_names:
            raise TrackFileError(f"unknown camera {camera!r}; choose one of: {', '.join(self.camera_names)}")
        return self.camera_names.index(camera)

    def mask_path(self, camera: str | int, frame: int) -> Path:
        name = self.camera_names[self.camera_index(camera)]
        if not 0 <= frame < self.n_frames:
            raise TrackFileError(f"frame {frame} out of range 0..{self.n_frames - 1}")
        return self.directory / self.meta.mask_pattern.format(camera=name, frame=frame)

    def tape_mask(self, camera: str | int, frame: int) -> BoolArray:
        """The ground-truth tape mask (H, W) bool of one camera and frame (holes included)."""
        import cv2

        path = self.mask_path(camera, frame)
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise TrackFileError("cannot read mask image", path=path)
        w, h = self.meta.image_sizes_px[self.camera_index(camera)]
        if image.shape != (h, w):
            raise TrackFileError(f"mask is {image.shape[1]}x{image.shape[0]}, expected {w}x{h}", path=path)
        return np.asarray(image > 127)

    @property
    def true_calibration_path(self) -> Path:
        """The calibration the images were rendered with: ``ground_truth/calibration_true.toml``,
        or, for captures older than that file, the session's ``calibration.toml`` (they were
        rendered with it)."""
        if self.meta.true_calibration_file is None:
            return self.directory.parent / "calibration.toml"
        return _inside(self.directory, self.meta.true_calibration_file, "true_calibration_file")

    def true_rig(self) -> Rig:
        """The true rig (see :attr:`true_calibration_path`)."""
        from spinemocap.io.calibration import read_calibration

        path = self.true_calibration_path
        if not path.is_file():
            raise TrackFileError("true calibration missing", path=path)
        return read_calibration(path)

    def visibility_counts(self) -> NDArray[np.int64]:
        """Dot-frames seen by 0, 1, 2, 3 and 4+ cameras, (5,)."""
        return visibility_counts(self.visible)


def visibility_counts(visible: BoolArray, *, max_bin: int = 4) -> NDArray[np.int64]:
    """Histogram of cameras per dot-frame: ``visible (T, D, C)`` → counts of 0..max_bin−1, max_bin+."""
    n = np.asarray(visible, bool).sum(axis=-1).ravel()
    return np.bincount(np.minimum(n, max_bin), minlength=max_bin + 1).astype(np.int64)


def write_ground_truth(directory: str | Path, meta: GroundTruthModel, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``ground_truth.json`` and ``arrays.npz`` into ``directory`` (atomically)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    specs = {k: ArraySpec(shape=list(v.shape), dtype=str(v.dtype), description=meta.arrays.get(k, ArraySpec(
        shape=[], dtype="")).description) for k, v in arrays.items()}
    meta = meta.model_copy(update={"arrays": specs})

    def _save(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]

    write_atomic(directory / meta.arrays_file, _save)
    write_text_atomic(directory / META_NAME, meta.model_dump_json(indent=2))
    return directory


_REQUIRED = ("dots_m", "normals", "projected_px", "visible", "in_image", "facing", "unoccluded",
             "mesh_vertices_m", "mesh_faces", "ball_centres_m", "ball_radii_m")


def _inside(base: Path, relative: str, what: str) -> Path:
    if os.path.isabs(relative) or ".." in Path(relative).parts:
        raise TrackFileError(f"{what} {relative!r} must be a relative path inside {base}", path=base / META_NAME)
    return base / relative


def load_ground_truth(session_dir: str | Path) -> GroundTruth:
    """Load ``SESSION/ground_truth`` (or a ``ground_truth`` folder given directly)."""
    path = Path(session_dir)
    directory = path if (path / META_NAME).is_file() else path / GT_DIRNAME
    meta_path = directory / META_NAME
    if not meta_path.is_file():
        raise TrackFileError("no ground truth here (expected ground_truth/ground_truth.json)", path=path)
    size = meta_path.stat().st_size
    if size > MAX_META_BYTES:
        raise TrackFileError(f"file is {size} bytes; at most {MAX_META_BYTES}", path=meta_path)
    try:
        meta = GroundTruthModel.model_validate(json.loads(meta_path.read_text(encoding="utf-8")))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise TrackFileError(f"not valid JSON: {exc}", path=meta_path) from None
    except ValidationError as exc:
        raise TrackFileError(validation_message(exc), path=meta_path) from None
    arrays_path = _inside(directory, meta.arrays_file, "arrays_file")
    _inside(directory, meta.mask_pattern.split("{")[0] or ".", "mask_pattern")
    if not arrays_path.is_file():
        raise TrackFileError("arrays file missing", path=arrays_path)
    if arrays_path.stat().st_size > MAX_ARRAYS_BYTES:
        raise TrackFileError("arrays file too large", path=arrays_path)
    t, d, c = meta.n_frames, len(meta.labels), len(meta.camera_names)
    try:
        with open(arrays_path, "rb") as fh:
            npz = np.load(fh, allow_pickle=False)
            if not isinstance(npz, np.lib.npyio.NpzFile):
                raise TrackFileError("not an .npz archive", path=arrays_path)
            missing = [k for k in _REQUIRED if k not in npz.files]
            if missing:
                raise TrackFileError(f"missing arrays: {', '.join(missing)}", path=arrays_path)
            with npz:
                data = {k: npz[k] for k in _REQUIRED}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise TrackFileError(f"cannot read arrays: {exc}", path=arrays_path) from None
    if len(data["dots_m"]) != t:
        raise TrackFileError(f"arrays have {len(data['dots_m'])} frames, the metadata says {t}", path=arrays_path)
    if len(meta.image_sizes_px) != c:
        raise TrackFileError(f"image_sizes_px has {len(meta.image_sizes_px)} entries for {c} cameras", path=meta_path)
    try:
        return GroundTruth(
            labels=tuple(meta.labels), rate_hz=meta.rate_hz, camera_names=tuple(meta.camera_names),
            dots_m=data["dots_m"], normals=data["normals"], visible=data["visible"], in_image=data["in_image"],
            facing=data["facing"], unoccluded=data["unoccluded"], projected_px=data["projected_px"],
            mesh_vertices_m=data["mesh_vertices_m"], mesh_faces=data["mesh_faces"],
            ball_centres_m=data["ball_centres_m"], ball_radii_m=data["ball_radii_m"],
            directory=directory, meta=meta)
    except ValueError as exc:
        raise TrackFileError(f"{exc} (metadata: {t} frames, {d} dots, {c} cameras)", path=arrays_path) from None
