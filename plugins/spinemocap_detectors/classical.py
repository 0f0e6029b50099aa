"""The classical tape detector: colour segmentation at reduced resolution, refined at full resolution.

1. Downscale the image by ``scale`` (bilinear: each output pixel averages 2×2 input pixels).
2. Classify colours with a tape-colour table (:mod:`.colour`): a learned one (``weights`` file,
   :meth:`ClassicalTapeDetector.fit`, or :meth:`~ClassicalTapeDetector.learn` without labels), or
   — with none — one found per image: the image's colours are clustered and the tape is the
   cluster with the strongest perforation evidence (:func:`lattice_evidence`): holes of one size
   and one colour — the skin around the tape — in a lattice, covering a good share of the
   component (gaps between skin-coloured occluders, or shading on them, vary in size and content
   and lie scattered).
3. Close (3 px disc: bridges holes that cut the edge at oblique views); keep connected components
   of plausible size (``min_area_frac`` to ``max_tape_frac`` of the image, ≥ ``rel_area`` of the
   largest one) — without a colour model only those that are tape-like by their perforations
   (or small enough to check at full resolution).
4. For each kept component, classify the full-resolution pixels of its bounding box (near the
   component only) and keep it if it encloses ≥ ``min_holes`` perforations (without a colour model
   also covering ``density_range`` of it); move its outer edge to half coverage, fill its holes up
   to 2.5 perforation areas (larger ones are occluders lying on the tape) and close the notches
   left by holes that an occluder or the tape's edge cut open (a disc of the image's perforation
   diameter).

The mask covers the tape's silhouette including its holes: the region the dot detector searches.
Several pieces of tape (or one split by an occluder) give several components.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.api import InputError
from spinemocap_detectors._morphology import disc, enclosed_holes, fill_holes, hole_labels, u8
from spinemocap_detectors._noise import blur_for, denoised, noise_sigma, smoothed
from spinemocap_detectors._perforations import (
    LatticeEvidence,
    Perforations,
    find_perforations,
    lattice_evidence,
    ring_contrast,
)
from spinemocap_detectors.colour import (
    ColourLut,
    fit_histogram_lut,
    lab_features,
    load_colour_lut,
    palette_clusters,
    rgb_index,
)
from spinemocap_detectors.training_data import TrainReport

Image = NDArray[np.uint8]
Mask = NDArray[np.bool_]


FAINT_CLUSTERS = 8
"""Colour clusters per image when a faint tape is searched with its contrast raised."""
FAINT_BITS = 7
"""Colour-table bits (128 levels, 2 units per bin) of a tape found only with its contrast raised."""
FAINT_TABLE: dict[str, float] = {"bits": FAINT_BITS, "smooth_bins": 1.5, "ratio": 0.5}
"""Such a tape's :func:`~spinemocap_detectors.colour.fit_histogram_lut` options: 7 bits, smoothed by
1.5 bins, a colour is tape where the tape's count is at least half the rest's."""
LOCAL_SPREAD = 40.0
"""Robust spread of :func:`local_contrast`'s output, 8-bit units."""


def check_image(image: NDArray[np.uint8]) -> Image:
    """Return ``image`` as a contiguous ``(H, W, 3)`` uint8 array or raise ValueError."""
    array = np.asarray(image)
    if array.ndim != 3 or array.shape[2] != 3 or array.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {array.shape} {array.dtype}")
    return np.ascontiguousarray(array)


class ClassicalTapeDetector:
    """Colour segmentation of the tape, recognised by its perforations (the default tape detector).

    Parameters
    ----------
    weights : a tape-colour model file (:func:`~spinemocap_detectors.colour.save_colour_lut`,
        written by ``spinemocap detector train --detector classical``); None: per-image clustering
    colour : a :class:`ColourLut` (instead of ``weights``)
    scale : the mask is searched at 1/``scale`` resolution, refined at full resolution; default
        ``max(1, round(long side / 612))`` (4 for 2448×1600 images, 1 for 612×400)
    n_clusters : colour clusters per image when there is no colour model
    min_area_frac, max_tape_frac : tape components cover this share of the image, at least / at most
    rel_area : components smaller than this fraction of the largest one are dropped
    min_holes : perforations (at full resolution) a component must enclose to be kept; default 1
        without a colour model, 0 with one (a piece of tape cut by an occluder may show no whole
        hole, and a learned colour is evidence enough)
    min_hole_px : smallest perforation counted, full-resolution pixels
    hole_contrast : a hole is a perforation if its mean colour differs from its surroundings' by
        at least this (RGB units); noise holes along the border between two shades do not
    density_range : a component's perforations cover this share of it (holes included)
    min_auto_holes : without a colour model, the tape's cluster must have this many lattice perforations
        (:meth:`auto_evidence`) in one component
    merge_distance : without a colour model, pairs of colour clusters closer than this (Lab,
        lightness weighted) are also tried as the tape's colour
    lattice_ratio, colour_tolerance : without a colour model, what makes perforations a lattice
        of consistent holes (:func:`lattice_evidence`)
    min_lattice_density : without a colour model, the tape's cluster must have a component whose
        lattice perforations cover at least this share of it (the kinesio tape: 0.18; skin with
        round occluders in front of it, whose shading leaves hole-like patches: ≤ 0.04)
    max_surround : … and whose holes look like its surroundings (:class:`LatticeEvidence`
        ``surround`` at most this)
    lattice_pieces : without a colour model, keep only the components whose own perforations
        pass that lattice test (the faint-tape search; default False: every tape-like component
        of the tape's colour)
    """

    def __init__(self, *, weights: str | Path | None = None, colour: ColourLut | None = None,
                 scale: int | None = None, n_clusters: int = 6, min_area_frac: float = 3e-5,
                 max_tape_frac: float = 0.3, rel_area: float = 0.02, min_holes: int | None = None,
                 min_hole_px: float = 5.0, hole_contrast: float = 15.0,
                 density_range: tuple[float, float] = (0.02, 0.6), min_auto_holes: int = 5,
                 merge_distance: float = 20.0, lattice_ratio: float = 3.0, colour_tolerance: float = 0.4,
                 min_lattice_density: float = 0.05, max_surround: float = 0.5,
                 lattice_pieces: bool = False) -> None:
        if weights is not None and colour is not None:
            raise ValueError("give weights or colour, not both")
        if scale is not None and scale < 1:
            raise ValueError(f"scale must be ≥ 1, got {scale}")
        self.colour = load_colour_lut(weights) if weights is not None else colour
        self.scale = None if scale is None else int(scale)
        self.n_clusters = int(n_clusters)
        self.min_area_frac = float(min_area_frac)
        self.max_tape_frac = float(max_tape_frac)
        self.rel_area = float(rel_area)
        self.min_holes = None if min_holes is None else int(min_holes)
        self.min_hole_px = float(min_hole_px)
        self.hole_contrast = float(hole_contrast)
        self.density_range = (float(density_range[0]), float(density_range[1]))
        self.min_auto_holes = int(min_auto_holes)
        self.merge_distance = float(merge_distance)
        self.lattice_ratio = float(lattice_ratio)
        self.colour_tolerance = float(colour_tolerance)
        self.min_lattice_density = float(min_lattice_density)
        self.max_surround = float(max_surround)
        self.lattice_pieces = bool(lattice_pieces)

    def _options(self) -> dict[str, object]:
        return {"scale": self.scale, "n_clusters": self.n_clusters, "min_area_frac": self.min_area_frac,
                "max_tape_frac": self.max_tape_frac, "rel_area": self.rel_area, "min_holes": self.min_holes,
                "min_hole_px": self.min_hole_px, "hole_contrast": self.hole_contrast,
                "density_range": self.density_range, "min_auto_holes": self.min_auto_holes,
                "merge_distance": self.merge_distance, "lattice_ratio": self.lattice_ratio,
                "colour_tolerance": self.colour_tolerance, "min_lattice_density": self.min_lattice_density,
                "max_surround": self.max_surround, "lattice_pieces": self.lattice_pieces}

    # -- learning -------------------------------------------------------------------------------
    def with_colour(self, colour: ColourLut | None) -> ClassicalTapeDetector:
        """The same detector with another colour model (None: per-image clustering)."""
        return ClassicalTapeDetector(colour=colour, **self._options())  # type: ignore[arg-type]

    def fit(self, images: Sequence[Image], masks: Sequence[Mask], **options: float) -> ClassicalTapeDetector:
        """A detector with a colour model learned from ``images`` and their tape ``masks``."""
        quiet = [denoised(check_image(image)) for image in images]
        return self.with_colour(fit_histogram_lut(quiet, masks, **options))  # type: ignore[arg-type]

    def learn(self, images: Sequence[Image], **options: float) -> ClassicalTapeDetector:
        """A detector with a colour model learned without labels from ``images`` (a few frames of
        every camera): per-image clustering finds their masks, :meth:`fit` learns from the best.

        Only the images whose evidence is strongest are learned from: the masks' tape colours
        (median Lab) are compared, each image is supported by the evidence (lattice holes,
        :meth:`auto_evidence`) of the images of the same colour (within ``merge_distance``), and
        of the best-supported colour the images with at least half the best evidence are fitted.
        Then one round of self-training: the learned model detects every image (it also finds
        the tape where the clustering saw too few perforations) and is refitted on all images
        where it found tape, unless that more than doubles the share of pixels it calls tape.
        When the clustering finds the tape in no image (a tape nearly the skin's colour: beige on
        skin), the images are searched again with their contrast raised (:func:`local_contrast`,
        ``FAINT_CLUSTERS`` clusters), the masks' colours are compared there, and the model is
        fitted on the images themselves with the finer ``FAINT_TABLE``
        (docs/detection.md#faint-tape-beige-on-skin).
        Raises ValueError if no image shows the tape, or if the learned colour covers more than
        ``max_tape_frac`` of those images (not a tape).
        """
        return self._learn(images, **options)[0]

    def _learn(self, images: Sequence[Image], **options: float) -> tuple[ClassicalTapeDetector, list[int], list[Mask]]:
        """:meth:`learn`, also returning the indices of the images learned from and their masks."""
        auto = self.with_colour(None)
        searched: Sequence[Image] = images
        found = [auto.detect_with_evidence(image) for image in searched]
        evidence = np.array([score for _, score in found], dtype=np.float64)
        faint = not evidence.any()
        if faint:  # a tape nearly the skin's colour: search the images with their contrast raised
            searched = [local_contrast(image, self._scale_of(image)) for image in images]
            # raised, the noise takes colours of its own: more clusters keep the tape's apart
            # and the noise's patches pass for perforations: keep only the pieces that are a lattice
            options_faint = {**auto._options(), "n_clusters": max(self.n_clusters, FAINT_CLUSTERS),
                             "lattice_pieces": True}
            auto = ClassicalTapeDetector(**options_faint)  # type: ignore[arg-type]
            found = [auto.detect_with_evidence(image) for image in searched]
            evidence = np.array([score for _, score in found], dtype=np.float64)
        if not evidence.any():
            raise ValueError("the tape was found in none of the images")
        shown = np.flatnonzero(evidence > 0)
        # the masks' colours as the search saw them (raised contrast: the tape's apart from the skin's)
        colour = lab_features(np.stack([np.median(np.asarray(searched[i])[found[i][0]][::7], axis=0)
                                        for i in shown.tolist()]).astype(np.uint8))
        same = np.linalg.norm(colour[:, None] - colour[None], axis=2) < self.merge_distance  # (S, S)
        ref = int(np.argmax(same.astype(np.float64) @ evidence[shown]))
        agree = shown[same[ref]]
        picks: list[int] = agree[evidence[agree] >= 0.5 * evidence[agree].max()].tolist()
        if faint and "bits" not in options:
            # the tape's colours lie next to the skin's: finer bins, and the overlap called tape
            # (the masks' perforation and component tests, not the colour, then tell skin apart)
            options = {**options, **FAINT_TABLE}
        learned = self.fit([images[i] for i in picks], [found[i][0] for i in picks], **options)
        covered = learned._coverage([images[i] for i in picks])
        if covered > self.max_tape_frac:
            raise ValueError(f"the learned tape colour covers {100 * covered:.0f} % of the images: not a tape")
        # self-training: the learned colour finds the tape where clustering saw too few perforations
        masks = [learned.detect(image) for image in images]
        seen = [i for i, mask in enumerate(masks) if mask.any()]
        if len(seen) > len(picks):
            refined = self.fit([images[i] for i in seen], [masks[i] for i in seen], **options)
            if refined._coverage([images[i] for i in seen]) <= max(2.0 * covered, 1e-3):
                return refined, seen, [masks[i] for i in seen]
        return learned, picks, [found[i][0] for i in picks]

    def _scale_of(self, image: Image) -> int:
        """The reduction factor of ``image``'s mask search (``scale``, or its default)."""
        return self.scale if self.scale is not None else max(1, round(max(image.shape[:2]) / 612))

    def _coverage(self, images: Sequence[Image]) -> float:
        """Mean share of the pixels of ``images`` that the colour model calls tape (every 4th pixel)."""
        assert self.colour is not None
        return float(np.mean([self.colour.classify(denoised(check_image(image))[::4, ::4]).mean()
                              for image in images]))

    def train(self, data: Sequence[Path], out: Path, *, max_frames: int | None = 10,
              load_progress: Callable[[str, int, int], None] | None = None, **_: object) -> TrainReport:
        """Learn a colour model from ``data`` and write it to ``out`` (for ``weights=``).

        Sources with masks (synthetic captures, COCO files: :mod:`.training_data`) train it
        supervised; a plain session folder trains it without labels (the images and masks
        :meth:`learn` picks) from up to ``max_frames`` evenly spaced frames. Options of iterative
        trainers (epochs, …) do not apply.
        """
        from spinemocap.api import open_session
        from spinemocap_detectors.colour import save_colour_lut
        from spinemocap_detectors.training_data import load_samples

        t0 = time.perf_counter()
        images: list[Image] = []
        masks: list[Mask] = []
        table: dict[str, float] = {}
        for path in map(Path, data):
            if path.is_dir() and (path / "calibration.toml").is_file() and not (path / "ground_truth").is_dir():
                session_images: list[Image] = []
                with open_session(path) as sess:
                    n = sess.n_frames if max_frames is None else min(max_frames, sess.n_frames)
                    frames = sorted({round(f) for f in np.linspace(0, sess.n_frames - 1, n)})
                    for done, frame in enumerate(frames, start=1):
                        session_images.extend(sess.read_frame(frame))
                        if load_progress is not None:
                            load_progress(str(path), done, len(frames))
                try:
                    learned, picks, found = self._learn(session_images)
                except ValueError:  # no tape found in this session: it adds nothing
                    continue
                if learned.colour is not None and learned.colour.bits == FAINT_BITS:
                    table = FAINT_TABLE  # a faint tape (docs/detection.md): its finer table
                images.extend(session_images[i] for i in picks)
                masks.extend(found)
            else:
                for sample in load_samples([path], image_size=1224, max_frames=max_frames, progress=load_progress):
                    images.append(sample.image)
                    masks.append(sample.mask)
        if not any(mask.any() for mask in masks):
            raise InputError("no tape in the training images (no mask has tape pixels)")
        quiet = [denoised(check_image(image)) for image in images]
        lut = fit_histogram_lut(quiet, masks, source=f"{len(images)} images of " + ", ".join(map(str, data)),
                                **table)  # type: ignore[arg-type]
        save_colour_lut(out, lut)
        return TrainReport(epochs_done=1, stopped_by_time=False, elapsed_s=time.perf_counter() - t0, weights=out)

    def auto_table(self, small: Image) -> NDArray[np.bool_] | None:
        """The tape-colour table of one (reduced) image by clustering, or None if no cluster is tape-like."""
        return self.auto_evidence(small)[0]

    def auto_evidence(self, small: Image) -> tuple[NDArray[np.bool_] | None, int]:
        """The tape-colour table of one (reduced) image by clustering and its evidence (lattice holes).

        A component of a colour cluster is tape-like if it covers ``min_area_frac`` to
        ``max_tape_frac`` of the image and its perforations (2 px up to 0.1 % of the image) cover
        ``density_range`` of it. Its evidence is the number of perforations that form a lattice
        of consistent holes (:func:`lattice_evidence`), provided they cover at least
        ``min_lattice_density`` of it and look like its surroundings (``max_surround``); the
        cluster with the most evidence in one component (at least ``min_auto_holes``) is the
        tape. Shading or blur can split the tape's colour in two clusters, so pairs of clusters
        closer than ``merge_distance`` (Lab, lightness weighted) compete as well.

        Returns (None, 0) when no cluster has enough evidence.
        """
        labels, centres, _ = palette_clusters(small, self.n_clusters, bits=5)
        label_img = labels[rgb_index(small, 5)]
        n_clusters = len(centres)
        fraction = np.bincount(label_img.ravel(), minlength=n_clusters) / label_img.size
        max_hole = 1e-3 * label_img.size
        close = np.linalg.norm(centres[:, None] - centres[None], axis=2) < self.merge_distance
        sets = [(k,) for k in range(n_clusters)] + [
            (i, j) for i in range(n_clusters) for j in range(i + 1, n_clusters) if close[i, j]]
        best: tuple[int, ...] | None = None
        best_score = self.min_auto_holes - 1
        for members in sets:
            if fraction[list(members)].sum() < self.min_area_frac:
                continue
            binary = np.isin(label_img, members).view(np.uint8) if len(members) > 1 else \
                (label_img == members[0]).view(np.uint8)
            x, y, w, h = cv2.boundingRect(binary)  # and 4 px around it: the surroundings (lattice_evidence)
            rows = slice(max(0, y - 4), min(label_img.shape[0], y + h + 4))
            cols = slice(max(0, x - 4), min(label_img.shape[1], x + w + 4))
            crop = u8(cv2.copyMakeBorder(binary[rows, cols], 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0))
            colours = u8(cv2.copyMakeBorder(small[rows, cols], 1, 1, 1, 1, cv2.BORDER_REPLICATE))
            holes, areas = hole_labels(crop, min_area_px=2, max_area_px=max_hole)
            if len(areas) <= best_score:  # cannot win: skip the contrast and the grouping
                continue
            perf = find_perforations(crop, colours, min_hole_px=2, max_hole_px=max_hole, contrast=self.hole_contrast,
                                     holes=(holes, areas))
            for index in np.flatnonzero(self._tape_like(perf, label_img.size) & (perf.count > best_score)):
                evidence = lattice_evidence(perf, int(index), colours, lattice_ratio=self.lattice_ratio,
                                            colour_tolerance=self.colour_tolerance)
                if evidence.holes > best_score and self._lattice_ok(evidence):
                    best, best_score = members, evidence.holes
        return (None, 0) if best is None else (np.isin(labels, best), best_score)

    def _lattice_like(self, perf: Perforations, small: Image) -> NDArray[np.bool_]:
        """Per component of ``perf``: whether its own perforations are a lattice (:meth:`auto_evidence`'s test)."""
        ok = np.zeros(len(perf.count), dtype=bool)
        for index in np.flatnonzero(perf.count >= self.min_auto_holes).tolist():
            evidence = lattice_evidence(perf, index, small, lattice_ratio=self.lattice_ratio,
                                        colour_tolerance=self.colour_tolerance)
            ok[index] = evidence.holes >= self.min_auto_holes and self._lattice_ok(evidence)
        return ok

    def _lattice_ok(self, evidence: LatticeEvidence) -> bool:
        """Lattice holes that cover enough of their component and look like its surroundings."""
        return evidence.density >= self.min_lattice_density and evidence.surround <= self.max_surround

    def _tape_like(self, perf: Perforations, n_pixels: int) -> NDArray[np.bool_]:
        area, density = perf.area, perf.density
        lo, hi = self.density_range
        ok = ((area >= max(self.min_area_frac * n_pixels, 4.0)) & (area <= self.max_tape_frac * n_pixels)
              & (density >= lo) & (density <= hi))
        ok[0] = False
        return ok

    # -- detection ------------------------------------------------------------------------------
    def detect(self, image: NDArray[np.uint8]) -> Mask:
        """``image (H, W, 3)`` RGB uint8 → tape mask ``(H, W)`` bool (holes included)."""
        return self.detect_with_evidence(image)[0]

    def detect_region(self, image: NDArray[np.uint8], box: tuple[int, int, int, int]
                      ) -> tuple[Mask, tuple[int, int, int, int]] | None:
        """The tape mask of the part ``box = (x0, y0, x1, y1)`` of ``image``, judged as in the whole
        image (the tracker's predicted tape region, docs/tracking.md#speed).

        The box is widened to the reduced image's pixel grid, the reduction factor is the whole
        image's and the area limits are the whole image's, so a tape that lies inside the box
        with some margin gets the mask :meth:`detect` gives it. Returns the mask of the crop and
        the crop's box, or None without a colour model (per-image clustering needs the whole
        image).
        """
        if self.colour is None:
            return None
        image = check_image(image)
        h, w = image.shape[:2]
        scale = self._scale_of(image)
        x0, y0 = max(0, box[0] - box[0] % scale), max(0, box[1] - box[1] % scale)
        x1 = x0 + (min(w, box[2]) - x0) // scale * scale
        y1 = y0 + (min(h, box[3]) - y0) // scale * scale
        if x1 - x0 < 8 * scale or y1 - y0 < 8 * scale:
            return None
        ratio = ((w // scale) * (h // scale)) / (((x1 - x0) // scale) * ((y1 - y0) // scale))
        options = {**self._options(), "scale": scale, "min_area_frac": self.min_area_frac * ratio,
                   "max_tape_frac": self.max_tape_frac * ratio}
        inner = ClassicalTapeDetector(colour=self.colour, **options)
        # smoothed as the whole image would be: by the whole image's noise (the crop's own differs)
        crop = smoothed(np.ascontiguousarray(image[y0:y1, x0:x1]), blur_for(noise_sigma(image)))
        return inner._detect_quiet(crop)[0], (x0, y0, x1, y1)

    def detect_with_evidence(self, image: NDArray[np.uint8]) -> tuple[Mask, int]:
        """The tape mask of ``image`` and, without a colour model, the evidence for its colour
        (:meth:`auto_evidence`; 0 when nothing was found, or with a colour model). A noisy image is
        smoothed first (:mod:`._noise`)."""
        return self._detect_quiet(denoised(check_image(image)))

    def _detect_quiet(self, image: Image) -> tuple[Mask, int]:
        """:meth:`detect_with_evidence` of an image already smoothed to the working noise level."""
        h, w = image.shape[:2]
        out = np.zeros((h, w), dtype=bool)
        scale = self._scale_of(image)
        small_w, small_h = max(1, w // scale), max(1, h // scale)
        small = u8(cv2.resize(image, (small_w, small_h), interpolation=cv2.INTER_LINEAR)) if scale > 1 else image
        evidence = 0
        if self.colour is not None:
            table, bits = self.colour.table, self.colour.bits
        else:
            auto, evidence = self.auto_evidence(small)
            if auto is None:
                return out, 0
            table, bits = auto, 5
        tape_small = table[rgb_index(small, bits)].view(np.uint8)
        n_pixels = tape_small.size
        closed = _close(tape_small, 3)
        min_holes = self.min_holes if self.min_holes is not None else (1 if self.colour is None else 0)
        if self.colour is None:  # judge the components by their perforations
            grouped = fill_holes(closed, max_area_px=0.01 * n_pixels)
            perf = find_perforations(tape_small, small, min_hole_px=2, max_hole_px=1e-3 * n_pixels,
                                     contrast=self.hole_contrast, group=grouped)
            components, stats = perf.components, perf.stats
            area = perf.area
            # tape-like at this resolution, or small enough to check at full resolution cheaply
            judged = self._tape_like(perf, n_pixels) | (area <= 0.01 * n_pixels) | (min_holes == 0)
            if self.lattice_pieces:  # only the pieces that are perforated tape themselves
                judged &= self._lattice_like(perf, small)
        else:  # a learned colour is evidence enough here; pieces are checked at full resolution
            _, comp, comp_stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
            components, stats = np.asarray(comp, np.int32), np.asarray(comp_stats, np.int32)
            area = stats[:, cv2.CC_STAT_AREA]
            judged = np.ones(len(area), dtype=bool)
        plausible = (area >= max(self.min_area_frac * n_pixels, 4.0)) & (area <= self.max_tape_frac * n_pixels)
        candidates = plausible & judged
        candidates[0] = False
        if not candidates.any():
            return out, 0
        candidates &= area >= self.rel_area * area[candidates].max()
        fx, fy = w / small_w, h / small_h
        pieces: list[tuple[slice, slice, NDArray[np.uint8], NDArray[np.uint8], float]] = []
        hole_areas: list[NDArray[np.int32]] = []
        for index in np.flatnonzero(candidates):
            x0, y0 = stats[index, cv2.CC_STAT_LEFT], stats[index, cv2.CC_STAT_TOP]
            x1, y1 = x0 + stats[index, cv2.CC_STAT_WIDTH], y0 + stats[index, cv2.CC_STAT_HEIGHT]
            sx0, sy0, sx1, sy1 = max(0, x0 - 4), max(0, y0 - 4), min(small_w, x1 + 4), min(small_h, y1 + 4)
            X0, Y0 = round(sx0 * fx), round(sy0 * fy)
            X1, Y1 = min(w, round(sx1 * fx)), min(h, round(sy1 * fy))
            near_small = (components[sy0:sy1, sx0:sx1] == index).view(np.uint8)
            near = cv2.resize(near_small, (X1 - X0, Y1 - Y0), interpolation=cv2.INTER_NEAREST)
            near = u8(cv2.dilate(near, disc(4 * scale + 1)))
            rows, cols = slice(Y0, Y1), slice(X0, X1)
            found = self._piece(image[rows, cols], table, bits, near, min_holes)
            if found is not None:
                tape, holes, counted, max_hole = found
                pieces.append((rows, cols, tape, holes, max_hole))
                hole_areas.append(counted)
        diameter = _hole_diameter(np.concatenate(hole_areas).astype(np.float64) if hole_areas else np.zeros(0),
                                  [tape | holes for _, _, tape, holes, _ in pieces])
        for rows, cols, tape, holes, max_hole in pieces:
            out[rows, cols] |= _finish(image[rows, cols], tape, holes, max_hole, diameter)
        return out, evidence if pieces else 0

    def _piece(self, roi: Image, table: NDArray[np.bool_], bits: int, near: NDArray[np.uint8],
               min_holes: int) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.int32], float] | None:
        """Full-resolution tape pixels, enclosed holes and perforation areas of one component's box,
        or None if it is not perforated tape (too few perforations; without a colour model, also
        a perforation density out of range)."""
        tape = _close(table[rgb_index(roi, bits)].view(np.uint8) & near, 3)
        max_hole = 0.5 * max(int(np.count_nonzero(tape)), 1)
        holes, areas = hole_labels(tape, min_area_px=self.min_hole_px, max_area_px=max_hole)
        good = ring_contrast(holes, len(areas), roi) >= self.hole_contrast if len(areas) else np.zeros(0, bool)
        counted = areas[good]
        solid = tape | (holes > 0).view(np.uint8)
        density = counted.sum() / max(int(np.count_nonzero(solid)), 1)
        lo, hi = self.density_range
        if len(counted) < min_holes or (self.colour is None and len(counted) and not lo <= density <= hi):
            return None
        all_holes, _ = enclosed_holes(tape, max_area_px=max_hole)
        return tape, all_holes, counted, max_hole


def local_contrast(image: Image, scale: int = 1, *, spread: float = LOCAL_SPREAD) -> Image:
    """``image`` band-passed and amplified: what tells a tape of nearly the skin's colour apart.

    The difference of a Gaussian of 1.5 and one of 20 reduced-image pixels (``scale`` full-image
    pixels each) removes the shading across the back and most of the pixel noise and keeps what
    changes over a tape's width; it is scaled so that its robust spread (the MAD of its liveliest
    channel) is ``spread`` units around 128. Beige tape on skin (ΔE ≈ 5) comes out as a colour of
    its own with the holes in the skin's: per-image clustering (:meth:`ClassicalTapeDetector.auto_evidence`)
    finds it there. Only for discovering the tape while learning: the colour model is then fitted
    on the images themselves (their colours do not depend on the surroundings).
    """
    f = image.astype(np.float32)
    band = cv2.GaussianBlur(f, (0, 0), 1.5 * scale) - cv2.GaussianBlur(f, (0, 0), 20.0 * scale)
    mad = np.median(np.abs(band[::2, ::2] - np.median(band[::2, ::2], axis=(0, 1))), axis=(0, 1))
    gain = spread / max(float(np.max(mad)), 1e-3)
    return u8(np.clip(128.0 + gain * band, 0, 255))


def _hole_diameter(areas: NDArray[np.float64], solids: Sequence[NDArray[np.uint8]]) -> float:
    """The perforation diameter of an image, px: from the larger half of its whole perforations
    (tiny gaps between occluders are holes too), or — with fewer than 3 — 0.2 × the widest
    piece's width (the short side of its rotated bounding box: a 50 mm tape has 10 mm holes)."""
    if len(areas) >= 3:
        upper = areas[areas >= np.median(areas)]
        return 2.0 * float(np.sqrt(np.median(upper) / np.pi))
    widths = [min(cv2.minAreaRect(cv2.findNonZero(solid))[1]) for solid in solids if solid.any()]
    return 0.2 * max(widths, default=0.0)


def _finish(roi: Image, tape: NDArray[np.uint8], holes: NDArray[np.uint8], max_hole: float,
            diameter: float) -> Mask:
    """The final mask of one piece: edge at half coverage, holes filled, notches closed.

    Holes up to 2.5 perforation areas are filled; a larger enclosed region only if it looks like
    tape (:func:`_tape_coloured_holes`) — otherwise it is an occluder lying on the tape (a ball),
    and it stays outside the mask so that the dot detector does not see a perforation and the
    skin-coloured ball next to it as one blob. Notches — perforations
    cut open by the tape's edge or merged with such an occluder — are closed by a disc of the
    image's perforation diameter (:func:`_hole_diameter`): the disc does not fit in them.
    """
    tape = _edge_at_half(roi, tape, holes)
    max_fill = min(max_hole, 2.5 * np.pi / 4 * diameter**2) if diameter > 0 else max_hole
    filled = fill_holes(tape, max_area_px=max_fill)
    filled = _close(filled, round(diameter) + 2)
    filled = fill_holes(filled, max_area_px=max_fill)
    filled |= _tape_coloured_holes(roi, tape, filled, max_hole)
    filled = u8(cv2.morphologyEx(filled, cv2.MORPH_OPEN, disc(3)))
    return filled.astype(bool)


def _tape_coloured_holes(roi: Image, tape: NDArray[np.uint8], filled: NDArray[np.uint8],
                         max_hole: float) -> NDArray[np.uint8]:
    """The enclosed regions of ``filled`` that look more like tape than like the perforations.

    A large enclosed region is either an occluder lying on the tape (skin-coloured: kept out) or
    tape the colour model missed (shadow, a colour cast: filled). Compared by the distance of its
    median colour to the median tape colour and to the median colour of the filled perforations.
    """
    labels, areas = hole_labels(filled, max_area_px=max_hole)
    perforated = (filled > 0) & (tape == 0)
    if not len(areas) or not perforated.any() or not tape.any():
        return np.zeros_like(filled)
    t_rgb = np.median(roi[tape > 0][::3], axis=0)
    s_rgb = np.median(roi[perforated][::3], axis=0)
    flat = labels.ravel()
    pick = flat > 0
    pixels = roi.reshape(-1, 3)[pick].astype(np.float64)
    count = np.maximum(np.bincount(flat[pick], minlength=len(areas) + 1)[1:], 1)
    means = np.stack([np.bincount(flat[pick], weights=pixels[:, i], minlength=len(areas) + 1)[1:]
                      for i in range(3)], axis=1) / count[:, None]  # (K, 3)
    tape_like = np.linalg.norm(means - t_rgb, axis=1) < np.linalg.norm(means - s_rgb, axis=1)
    keep = np.concatenate([[False], tape_like])
    return keep[labels].view(np.uint8)


def _close(binary: NDArray[np.uint8], diameter_px: int) -> NDArray[np.uint8]:
    """Morphological closing that treats everything outside the image as background."""
    return u8(cv2.morphologyEx(binary, cv2.MORPH_CLOSE, disc(diameter_px), borderType=cv2.BORDER_CONSTANT,
                               borderValue=0))


def _edge_at_half(roi: Image, tape: NDArray[np.uint8], holes: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Move the outer edge of ``tape`` to where a pixel is half tape, half surroundings.

    Colour classification puts the edge wherever the table's class boundary falls between the two
    colours; here each pixel within 2 px of the edge is projected on the line from the median
    surrounding colour ``S`` (a 3 px band outside) to the median tape colour ``T`` (2 px inside;
    medians of every third pixel):
    ``α = (x − S)·(T − S)/|T − S|²``, tape where ``α ≥ ½``.
    """
    inner = u8(cv2.erode(tape, disc(5), borderType=cv2.BORDER_CONSTANT, borderValue=0))
    solid = tape | holes
    outside = u8(cv2.dilate(solid, disc(7))) & (1 - solid)
    band = u8(cv2.dilate(solid, disc(5))) & (1 - inner) & (1 - holes)
    if not inner.any() or not outside.any():
        return tape
    t_rgb = np.median(roi[inner > 0][::3], axis=0).astype(np.float32)  # medians: occluders in the
    s_rgb = np.median(roi[outside > 0][::3], axis=0).astype(np.float32)  # bands must not pull them
    axis = t_rgb - s_rgb
    norm2 = float(axis @ axis)
    if norm2 < 1.0:
        return tape
    pixels = roi.astype(np.float32)
    at = band > 0
    alpha = (pixels[at] - s_rgb) @ axis / norm2
    out = tape.copy()
    out[at] = alpha >= 0.5
    return out
