"""Colour models of the tape: a lookup table over a quantised RGB cube.

Every classifier here ends as a boolean table ``lut[(r >> s) << 2b | (g >> s) << b | (b >> s)]``
with ``b`` bits per channel (``s = 8 − b``), so classifying an image is one index computation and
one gather, whatever model produced the table:

* :func:`fit_histogram_lut` — supervised: smoothed colour histograms of tape and non-tape pixels
  (images with masks: synthetic ground truth, annotations, or another detector's output);
  ``lut = h_tape ≥ ratio · h_other`` (likelihood ratio with equal priors).
* :func:`palette_clusters` — unsupervised: weighted k-means over the image's occupied colour bins
  in CIE Lab (lightness down-weighted, so shading matters less than hue); the classical detector
  picks the tape's cluster by the holes it encloses.
"""

from __future__ import annotations

import io
import json
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter

from spinemocap.api import InputError, atomic_path

FORMAT_NAME = "spinemocap-tape-colour"
FORMAT_VERSION = 1
LIGHTNESS_WEIGHT = 0.5
"""Weight of Lab lightness against the chroma axes in the unsupervised palette."""


def rgb_index(image: NDArray[np.uint8], bits: int) -> NDArray[np.int32]:
    """Bin index of every pixel of ``image (..., 3)`` in a cube of ``2**bits`` levels per channel."""
    q = np.asarray(image, dtype=np.uint8) >> (8 - bits)  # (..., 3)
    return (q[..., 0].astype(np.int32) << (2 * bits)) | (q[..., 1].astype(np.int32) << bits) | q[..., 2]


def cube_colours(bits: int) -> NDArray[np.uint8]:
    """The RGB colour at the centre of every bin, ``(2**(3 bits), 3)`` uint8, in index order."""
    levels = 1 << bits
    step = 256 // levels
    centres = (np.arange(levels) * step + step // 2).astype(np.uint8)
    r, g, b = np.meshgrid(centres, centres, centres, indexing="ij")
    return np.stack([r.ravel(), g.ravel(), b.ravel()], axis=1)


def lab_features(rgb: NDArray[np.uint8]) -> NDArray[np.float32]:
    """``(N, 3)`` RGB uint8 → ``(N, 3)`` float32 Lab features (8-bit OpenCV scale, L weighted)."""
    lab = cv2.cvtColor(rgb.reshape(-1, 1, 3), cv2.COLOR_RGB2LAB).reshape(-1, 3).astype(np.float32)
    lab[:, 0] *= LIGHTNESS_WEIGHT
    return lab


@dataclass(frozen=True, slots=True, eq=False)
class ColourLut:
    """A boolean tape-colour table over an RGB cube of ``2**bits`` levels per channel.

    table : (2**(3 bits),) bool, True where a colour is tape
    bits : bits per channel (4–8)
    source : how the table was made (for the model file and reports)
    """

    table: NDArray[np.bool_]
    bits: int = 6
    source: str = ""

    def __post_init__(self) -> None:
        if not 4 <= self.bits <= 8:
            raise ValueError(f"bits must be 4..8, got {self.bits}")
        table = np.array(self.table, dtype=bool).ravel()
        if table.shape != (1 << (3 * self.bits),):
            raise ValueError(f"table must have {1 << (3 * self.bits)} entries for {self.bits} bits, got {table.size}")
        table.flags.writeable = False
        object.__setattr__(self, "table", table)

    def classify(self, image: NDArray[np.uint8]) -> NDArray[np.bool_]:
        """Tape-coloured pixels of ``image (H, W, 3)`` RGB → ``(H, W)`` bool."""
        return self.table[rgb_index(image, self.bits)]


def fit_histogram_lut(images: Sequence[NDArray[np.uint8]], masks: Sequence[NDArray[np.bool_]], *,
                      bits: int = 6, smooth_bins: float = 1.0, ratio: float = 1.0,
                      min_tape_fraction: float = 1e-6, source: str = "histogram") -> ColourLut:
    """Learn a tape-colour table from images and their tape masks.

    Tape and non-tape pixel counts over the RGB cube are smoothed by a Gaussian of
    ``smooth_bins`` bins (so nearby unseen colours inherit their neighbours' class) and compared:
    a colour is tape if ``n_tape ≥ ratio · n_other`` — the Bayes decision with the priors of the
    training images — and ``n_tape`` carries at least ``min_tape_fraction`` of the tape pixels
    (colours never seen as tape stay non-tape). Hole pixels inside a mask that includes the holes
    are skin-coloured; the far larger skin count outside the masks outvotes them.

    Parameters
    ----------
    images : each (H, W, 3) uint8 RGB
    masks : each (H, W) bool, True on the tape
    """
    if len(images) != len(masks) or not images:
        raise ValueError("need one mask per image and at least one image")
    n_bins = 1 << (3 * bits)
    tape = np.zeros(n_bins, dtype=np.float64)
    other = np.zeros(n_bins, dtype=np.float64)
    for image, mask in zip(images, masks, strict=True):
        index = rgb_index(image, bits)
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != index.shape:
            raise ValueError(f"mask shape {mask.shape} differs from image shape {index.shape}")
        tape += np.bincount(index[mask], minlength=n_bins)
        other += np.bincount(index[~mask], minlength=n_bins)
    if tape.sum() == 0:
        raise InputError("the training masks contain no tape pixels")
    shape = (1 << bits,) * 3
    h_tape = gaussian_filter(tape.reshape(shape), smooth_bins, mode="constant").ravel()
    h_other = gaussian_filter(other.reshape(shape), smooth_bins, mode="constant").ravel()
    table = (h_tape >= ratio * h_other) & (h_tape >= min_tape_fraction * tape.sum())
    return ColourLut(table, bits, source)


@lru_cache(maxsize=4)
def _cube_features(bits: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Lab features of every cube bin and their squared norms (cached: the cube never changes)."""
    features = lab_features(cube_colours(bits))
    features.flags.writeable = False
    norms = np.sum(features.astype(np.float64) ** 2, axis=1).astype(np.float32)
    norms.flags.writeable = False
    return features, norms


def _nearest(features: NDArray[np.float32], norms: NDArray[np.float32], centres: NDArray[np.float64]) -> NDArray[np.intp]:
    """Index of the nearest centre for every feature row (squared distances by expansion)."""
    c = centres.astype(np.float32)
    d2 = norms[:, None] - 2.0 * (features @ c.T) + np.sum(c * c, axis=1)[None, :]
    return np.argmin(d2, axis=1)


def palette_clusters(image: NDArray[np.uint8], n_clusters: int, *, bits: int = 5, n_iter: int = 10,
                     seed: int = 0) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.float32]]:
    """Cluster the colours of ``image`` and return a per-bin cluster table and the centres.

    Weighted k-means (k-means++ start from a fixed seed, so deterministic) over the occupied bins
    of the image's RGB cube, in Lab with lightness weighted by :data:`LIGHTNESS_WEIGHT`; each bin
    counts with its pixel count. Classify pixels with ``labels[rgb_index(image, bits)]``.

    Returns
    -------
    labels : (2**(3 bits),) uint8 cluster of every bin (of unoccupied bins too: nearest centre)
    centres : (K, 3) Lab feature centres
    centres_rgb : (K, 3) the same centres as mean RGB colours of their pixels
    """
    n_bins = 1 << (3 * bits)
    counts = np.bincount(rgb_index(image, bits).ravel(), minlength=n_bins).astype(np.float64)
    occupied = np.flatnonzero(counts)
    all_features, all_norms = _cube_features(bits)
    features = all_features[occupied].astype(np.float64)
    weights = np.sqrt(counts[occupied])  # colour diversity matters more than area
    k = min(n_clusters, len(occupied))
    rng = np.random.default_rng(seed)
    centres = np.empty((k, 3), dtype=np.float64)
    centres[0] = features[int(np.argmax(weights))]
    d2 = np.sum((features - centres[0]) ** 2, axis=1)
    for i in range(1, k):  # k-means++ (weighted by counts)
        p = weights * d2
        total = p.sum()
        pick = int(rng.choice(len(features), p=p / total)) if total > 0 else int(rng.integers(len(features)))
        centres[i] = features[pick]
        d2 = np.minimum(d2, np.sum((features - centres[i]) ** 2, axis=1))
    occ_f32, occ_norms = all_features[occupied], all_norms[occupied]
    for _ in range(n_iter):
        assign = _nearest(occ_f32, occ_norms, centres)
        mass = np.bincount(assign, weights=weights, minlength=k)
        for axis in range(3):
            sums = np.bincount(assign, weights=weights * features[:, axis], minlength=k)
            centres[:, axis] = np.where(mass > 0, sums / np.maximum(mass, 1e-12), centres[:, axis])
    labels = _nearest(all_features, all_norms, centres).astype(np.uint8)
    rgb = cube_colours(bits)[occupied].astype(np.float64)
    assign_occ = labels[occupied]
    mass = np.maximum(np.bincount(assign_occ, weights=weights, minlength=k), 1e-12)
    centres_rgb = np.stack([np.bincount(assign_occ, weights=weights * rgb[:, i], minlength=k) for i in range(3)],
                           axis=1) / mass[:, None]
    return labels, centres.astype(np.float32), centres_rgb.astype(np.float32)


MAX_LUT_FILE_BYTES = 64_000_000
MAX_LUT_MEMBER_BYTES = (1 << 24) // 8 + 65_536
"""The largest table (8 bits per channel, bit-packed) plus room for an ``.npy`` header."""


def save_colour_lut(path: str | Path, lut: ColourLut) -> Path:
    """Write ``lut`` as an ``.npz`` (JSON meta + bit-packed table), atomically."""
    meta = json.dumps({"format": FORMAT_NAME, "version": FORMAT_VERSION, "bits": lut.bits, "source": lut.source})
    with atomic_path(path) as tmp, open(tmp, "wb") as handle:
        np.savez_compressed(handle, meta=np.frombuffer(meta.encode("utf-8"), dtype=np.uint8),
                            table=np.packbits(lut.table))
    return Path(path)


def load_colour_lut(path: str | Path) -> ColourLut:
    """Read a table written by :func:`save_colour_lut` (no pickles); errors name the file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read the tape colour model: {exc.strerror or exc}", path=path) from None
    if len(raw) > MAX_LUT_FILE_BYTES:
        raise InputError(f"file is {len(raw)} bytes, too large for a tape colour model", path=path)
    try:
        archive = np.load(io.BytesIO(raw), allow_pickle=False)
        for member in ("meta.npy", "table.npy"):  # only these are read, each bounded (no zip bombs)
            info = archive.zip.getinfo(member)
            if info.file_size > MAX_LUT_MEMBER_BYTES or info.flag_bits & 0x1:
                raise ValueError(f"{member} is encrypted or larger than {MAX_LUT_MEMBER_BYTES} bytes")
        meta = json.loads(archive["meta"].tobytes().decode("utf-8"))
        packed = archive["table"]
    except (ValueError, OSError, KeyError, zipfile.BadZipFile, EOFError, UnicodeDecodeError, zlib.error,
            NotImplementedError, RuntimeError, RecursionError, TypeError, AttributeError) as exc:
        raise InputError(f"not a tape colour model (.npz with meta and table): {exc}", path=path) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise InputError(f"not a {FORMAT_NAME} file", path=path)
    if meta.get("version") != FORMAT_VERSION:
        raise InputError(f"unsupported {FORMAT_NAME} version {meta.get('version')!r}", path=path)
    bits = meta.get("bits")
    if not isinstance(bits, int) or not 4 <= bits <= 8:
        raise InputError(f"meta.bits must be an integer 4..8, got {bits!r}", path=path)
    n_bins = 1 << (3 * bits)
    if packed.dtype != np.uint8 or packed.shape != ((n_bins + 7) // 8,):
        raise InputError(f"table has shape {packed.shape}, expected ({(n_bins + 7) // 8},) uint8", path=path)
    return ColourLut(np.unpackbits(packed)[:n_bins].astype(bool), bits, str(meta.get("source", "")))
