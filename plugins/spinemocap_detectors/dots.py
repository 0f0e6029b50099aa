"""The centroid dot detector: bright holes inside the tape mask, sub-pixel by coverage-weighted centroids.

Inside the mask's bounding box (full resolution):

1. **Two colours.** ``T`` = median colour of the mask (the tape; holes cover far less than half of
   it); Otsu's threshold on the distance to ``T`` splits off the hole pixels, ``S`` = their median
   colour (skin seen through the holes). Every pixel gets a *coverage*
   ``α = (x − T)·(S − T)/|S − T|²`` — 0 on tape, 1 on skin, the skin fraction on edge pixels
   (linear in the mixture, so blur and anti-aliasing keep the centroid). A patterned tape (what
   splits off is as far from the skin around the tape as the tape is: its stripes) takes the
   holes as the pixels near that skin and several tape colours (k-means); each pixel's coverage
   is then on the segment from its nearest tape colour to ``S`` (docs/detection.md).
2. **Blobs.** 4-connected components of ``α > threshold`` inside the mask eroded by 1 px.
3. **Local colours.** Each blob gets a window (the blob dilated by ``window_px``, inside the mask):
   ``T_b`` = mean colour of its ring (window minus the blob dilated by 1 px), ``S_b`` = mean colour
   of its core (``α > 0.8``) or, for a blob too thin to have one, ``S · T_b / T`` (shading is
   multiplicative); the blob's coverage ``α_b`` is recomputed with these.
4. **Centre.** ``c = Σ w x / Σ w`` over the window with ``w = clip(α_b, 0, 1)``; the second moments
   give the ellipse, ``diameter_px = 2 √(Σ w / π)``.
5. **Whole or not.** The edge of a blob is the set of sub-pixel points where ``α_b`` crosses ½
   between two 4-neighbours of its window (linear interpolation). A blob is *whole* if edge
   points fall in at least 14 of 16 angular sectors around its centroid and ≥ 70 % of its ring
   is tape (``α_b < 0.3``, inside the mask) — or ≥ 95 % of the ring is tape (tiny holes).
6. **Score of a whole hole** in [0, 1]: the product of
   ``ring`` — ``(share − 0.5)/0.4`` clipped: a hole touched by an occluder is less certain;
   ``size`` — area against the median of its 4 nearest whole (or fitted) blobs: ``min(r, 1/r)``
   mapped so 0.45…0.8 scores 0…1 (fragments and merged neighbours); the same for the area of the
   disc on the blob's long axis (``π (2a)²/4``, ``a`` the second moments' semi-major axis: the
   hole's diameter, whatever the foreshortening), and for a whole blob whose edge an ellipse fits
   (RMS ≤ 0.25 px; a fragment cut along a chord does not) and one of whose nearest whole
   neighbours is squeezed the same way (a back tilts smoothly) the better of the two counts — a
   hole seen obliquely beside less oblique ones (the far wall of a spinal furrow) is no fragment;
   ``colour`` — how close the core colour lies to the line T–S (specular spots are white, not skin),
   times *flatness*: the spread (standard deviation) of ``α_b`` over the blob's pixels 1 px inside
   its edge is ≤ ``L = max(0.12, 2.5 × the image's median spread)`` for 1, falling to 0 at
   ``L + 0.06`` — a hole shows flat skin, a skin-coloured ball lying on the tape is shaded;
   ``solidity`` — blob area over its convex hull's (notched fragments).
7. **Partly hidden holes** (``arcs``, the default). A hole that an occluder cuts is a bay of
   skin-coloured pixels running into the occluder (often not even inside the tape mask, and
   merged with the occluder in one component), so the whole holes accepted in steps 1–6 become
   references instead: their ellipses (second moments scaled to their ½-crossings) and colours.
   The ½-crossings of ``α`` that border tape, outside those holes' windows, vote for the centre of
   a reference-shaped ellipse (:mod:`._dot_arcs`: Hough votes, Gauss–Newton on the centre with the
   shape fixed). A fit is a hole if its edge is sharp (≥ 0.8 of the whole holes' edge slope: a
   falling ball's outline is motion-blurred), hole-sized (a free-scale fit within ±12 %), close
   (RMS ≤ 0.35 px), tape-free inside, and either ≥ 9 of 16 sectors of its outline border tape
   (more than half: the centre is seen) with ≥ 40 % of its interior hole-coloured, or — a
   shorter arc (≥ 5 sectors), where a skin-bright occluder borders the rest — a very clean one
   (RMS ≤ 0.25 px, ≥ 90 % of the interior hole-coloured and flat, ≥ 0.9 sharpness, enough
   points). With ``keep_hidden=False`` its centre must also show the skin seen just inside the arc
   (colour step ≤ 0.12 of |S − T|, ≤ 0.08 for the short arcs): an occluder lying over the centre
   is rejected, although the fit finds that centre all the same. It scores
   ``0.65 + 0.25 · clip((arc − 0.3)/0.5) · (1 − RMS/0.5)`` (0.65…0.9: less certain than a whole
   hole). Regions the mask encloses (≤ ``fill_px``) are added to it first: whole holes that the
   tape mask left out. The previous treatment — a free ellipse fit to a non-whole blob's own
   edge, scored ``0.5 + 0.4 · size · colour · fit`` — runs with ``arcs=False`` (or
   ``keep_fitted=True``); its centres are biased when the blob merges with an occluder.

Blobs scoring below ``min_score`` are dropped.

**Faint holes** (skin-like tape on skin: step 1 finds less than ``min_contrast``): ``S`` is the
skin around the mask, the region is smoothed just enough for the coverage's noise to reach
``faint_noise``, blobs are split at the peaks of the coverage smoothed at the hole scale, and the
solidity and size tests, which the noise makes ragged, only reject far from a disc
(docs/detection.md#faint-tape-beige-on-skin).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from spinemocap.api import Dots2D
from spinemocap_detectors._dot_arcs import ArcHoles, find_arc_holes, reference_shapes
from spinemocap_detectors._morphology import disc
from spinemocap_detectors._noise import blur_for, noise_sigma, smoothed
from spinemocap_detectors.classical import check_image

FloatArray = NDArray[np.float64]
REFERENCE_SCORE = 0.65  # whole holes scoring this much are the references of the arc fits
FAINT_SOLIDITY = 0.3
"""Solidity below which a faint hole's blob scores 0 (0.7 for the others)."""
FAINT_SIZE_RATIO = 0.2
"""Area ratio to its neighbours below which a faint hole's blob scores 0 (0.45 for the others)."""


def _sums(labels: NDArray[np.int64], weights: NDArray[np.float64] | None, n: int) -> FloatArray:
    return np.bincount(labels, weights=weights, minlength=n)[:n].astype(np.float64)


class CentroidDotDetector:
    """Holes as coverage-weighted centroids inside the tape mask (the default dot detector).

    Parameters
    ----------
    threshold : coverage above which a pixel seeds a blob
    min_area_px, max_area_px : blob area range (seed pixels)
    window_px : margin around each blob for the centroid and its ring
    min_score : blobs scoring lower are dropped
    min_contrast : smallest |S − T| (RGB units) for the mask to contain holes at all
    min_arc : (only with ``arcs=False`` or ``keep_fitted``) a blob not surrounded by tape is
        fitted with a free ellipse if at least this share of its outline borders tape
    split : split blobs larger than 1.5 typical holes at their necks (a hole merged with its
        neighbour at an oblique view, or with a skin-coloured occluder lying on the tape)
    arcs : find partly hidden holes by reference-shaped ellipse fits to their tape-bordered arcs
    keep_fitted : also keep the free-ellipse fits of non-whole blobs (the detector before ``arcs``)
    keep_hidden : keep arc fits whose centre an occluder covers (default: the reference-shaped fit
        puts them at the hole's true centre, within 0.25 px on the benchmark captures, and their
        score is below a whole hole's; the benchmark's strict precision counts them as false
        positives). ``False`` also rejects some fits whose centre pixel is seen but touches the
        occluder: recall drops (97.1 → 94.2 % on ``heavy+blur+jpeg``)
    arc_min : share of the outline's 16 sectors bordering tape for a fit to count as centre-seen
    fill_px : regions up to this area that the mask encloses are added to it
    faint_contrast, faint_noise : the faint-hole path, taken when step 1 finds less than
        ``min_contrast`` (skin-like tape on skin; docs/detection.md#faint-tape-beige-on-skin): the
        tape must still differ from the skin around it by ``faint_contrast`` RGB units, and the
        region is smoothed until the coverage's noise is ``faint_noise``
    foreshortened : a whole, elliptical blob may pass the size test by its long axis (step 6;
        default True; False: by its area alone, the detector before it)
    """

    def __init__(self, *, threshold: float = 0.5, min_area_px: float = 3.0, max_area_px: float = 5000.0,
                 window_px: int = 2, min_score: float = 0.65, min_contrast: float = 12.0,
                 min_arc: float = 0.6, split: bool = True, arcs: bool = True, keep_fitted: bool = False,
                 keep_hidden: bool = True, arc_min: float = 0.56, fill_px: float = 600.0,
                 faint_contrast: float = 3.0, faint_noise: float = 0.2, foreshortened: bool = True) -> None:
        self.threshold = float(threshold)
        self.min_area_px = float(min_area_px)
        self.max_area_px = float(max_area_px)
        self.window_px = int(window_px)
        self.min_score = float(min_score)
        self.min_contrast = float(min_contrast)
        self.min_arc = float(min_arc)
        self.split = bool(split)
        self.arcs = bool(arcs)
        self.keep_fitted = bool(keep_fitted)
        self.keep_hidden = bool(keep_hidden)
        self.arc_min = float(arc_min)
        self.fill_px = float(fill_px)
        self.faint_contrast = float(faint_contrast)
        self.faint_noise = float(faint_noise)
        self.foreshortened = bool(foreshortened)
        self.arc_margin_px = 16  # ROI margin: centres of holes cut off by the mask's edge

    def detect(self, image: NDArray[np.uint8], mask: NDArray[np.bool_]) -> Dots2D:
        """Holes inside ``mask (H, W)`` of ``image (H, W, 3)`` RGB uint8 → :class:`Dots2D`."""
        image = check_image(image)
        mask_u8 = np.asarray(mask, dtype=bool).view(np.uint8)
        if mask_u8.shape != image.shape[:2]:
            raise ValueError(f"mask shape {mask_u8.shape} differs from image shape {image.shape[:2]}")
        x, y, w, h = cv2.boundingRect(mask_u8)
        if w == 0 or h == 0:
            return Dots2D.empty()
        pad = self.window_px + 2 + (self.arc_margin_px if self.arcs else 0)
        x0, y0 = max(0, x - pad), max(0, y - pad)
        x1, y1 = min(image.shape[1], x + w + pad), min(image.shape[0], y + h + pad)
        roi = smoothed(np.ascontiguousarray(image[y0:y1, x0:x1]), blur_for(noise_sigma(image)))
        dots = self._detect_roi(roi, np.ascontiguousarray(mask_u8[y0:y1, x0:x1]))
        if len(dots) == 0:
            return dots
        return Dots2D(dots.centres_px + np.array([x0, y0], float), dots.diameter_px, dots.score)

    def _detect_roi(self, roi_u8: NDArray[np.uint8], mask: NDArray[np.uint8]) -> Dots2D:
        roi = roi_u8.astype(np.float32)  # (h, w, 3)
        if self.fill_px > 0:
            mask = _fill_enclosed(mask, self.fill_px)
        inside = mask > 0
        found = self._colours(roi, mask, inside)
        faint = found is None
        if found is None:  # holes too faint for step 1 (skin-like tape): the faint-hole path
            smoothed_colours = self._faint_colours(roi, mask, inside)
            if smoothed_colours is None:
                return Dots2D.empty()
            roi, t0, s0 = smoothed_colours
            tapes = t0[None, :]
        else:
            t0, s0, tapes = found
        alpha = _coverage(roi.reshape(-1, 3), tapes, s0[None, :]).reshape(roi.shape[:2]).astype(np.float32)
        seeds_mask = cv2.erode(mask, disc(3), borderType=cv2.BORDER_CONSTANT, borderValue=0)
        seeds = ((alpha > self.threshold) & (seeds_mask > 0)).astype(np.uint8)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(seeds, connectivity=4)
        if faint:  # noise bridges faint neighbours above the threshold: one blob per peak
            n, labels, stats = _peak_blobs(alpha, seeds > 0, n, np.asarray(labels, np.int32),
                                           np.asarray(stats, np.int32), self.min_area_px)
        elif self.split:
            n, labels, stats = _split_necks(n, np.asarray(labels, np.int32), np.asarray(stats, np.int32),
                                            self.min_area_px)
        area = stats[:, cv2.CC_STAT_AREA]
        keep = (area >= self.min_area_px) & (area <= self.max_area_px)
        keep[0] = False
        if not keep.any():
            return Dots2D.empty()
        relabel = np.zeros(n, dtype=np.int32)
        relabel[keep] = np.arange(1, np.count_nonzero(keep) + 1)
        blob = relabel[labels]  # (h, w) 0 = none, 1..B
        n_blobs = int(np.count_nonzero(keep)) + 1
        label_u16 = blob.astype(np.uint16)
        window = cv2.dilate(label_u16, disc(2 * self.window_px + 1))
        grown = cv2.dilate(label_u16, disc(3))
        in_window = (window > 0) & ((blob == 0) | (blob == window)) & inside
        wl = window[in_window].astype(np.int64)  # label of each window pixel
        colours = roi[in_window].astype(np.float64)  # (P, 3)
        ring = (grown[in_window] == 0) | (grown[in_window] != wl)
        ring &= blob[in_window] == 0
        a_global = alpha[in_window].astype(np.float64)
        # local tape colour (ring) and hole colour (core)
        ring_n = _sums(wl[ring], None, n_blobs)
        ring_sum = np.stack([_sums(wl[ring], colours[ring, c], n_blobs) for c in range(3)], axis=1)
        t_b = np.where(ring_n[:, None] >= 3, ring_sum / np.maximum(ring_n, 1)[:, None], t0)  # (B, 3)
        core = a_global > 0.8
        core_n = _sums(wl[core], None, n_blobs)
        core_sum = np.stack([_sums(wl[core], colours[core, c], n_blobs) for c in range(3)], axis=1)
        s_scaled = s0 * t_b / np.maximum(t0, 1.0)
        s_b = np.where(core_n[:, None] >= 3, core_sum / np.maximum(core_n, 1)[:, None], s_scaled)
        axis_b = s_b - t_b  # (B, 3)
        norm2_b = np.maximum(np.sum(axis_b**2, axis=1), 1.0)
        if len(tapes) == 1:
            a_local = np.sum((colours - t_b[wl]) * axis_b[wl], axis=1) / norm2_b[wl]
        else:  # a patterned ring is no one tape colour: each pixel takes its own, as in step 1
            a_local = _coverage(colours, tapes, s_b[wl])
        weight = np.clip(a_local, 0.0, 1.0)
        yy, xx = np.nonzero(in_window)
        m0 = _sums(wl, weight, n_blobs)
        ok = m0 > 0
        m0s = np.where(ok, m0, 1.0)
        cx = _sums(wl, weight * xx, n_blobs) / m0s
        cy = _sums(wl, weight * yy, n_blobs) / m0s
        dx, dy = xx - cx[wl], yy - cy[wl]
        cxx = _sums(wl, weight * dx * dx, n_blobs) / m0s
        cyy = _sums(wl, weight * dy * dy, n_blobs) / m0s
        cxy = _sums(wl, weight * dx * dy, n_blobs) / m0s
        interior = cv2.erode(blob.astype(np.uint16), disc(3))  # seed pixels 1 px inside their blob
        inner_px = interior[in_window] == wl
        n_in = _sums(wl[inner_px], None, n_blobs)
        s1 = _sums(wl[inner_px], a_local[inner_px], n_blobs)
        s2 = _sums(wl[inner_px], a_local[inner_px] ** 2, n_blobs)
        spread = np.sqrt(np.maximum(s2 / np.maximum(n_in, 1) - (s1 / np.maximum(n_in, 1)) ** 2, 0.0))[1:]
        limit = max(0.12, 2.5 * float(np.median(spread[n_in[1:] >= 3]))) if np.any(n_in[1:] >= 3) else 0.12
        flat_score = np.where(n_in[1:] >= 3, np.clip((limit + 0.06 - spread) / 0.06, 0.0, 1.0), 1.0)
        # score terms shared by whole and partial holes
        tape_ring = _sums(wl[ring], (a_local[ring] < 0.3).astype(np.float64), n_blobs)
        ring_all = cv2.dilate(label_u16, disc(2 * self.window_px + 1)) > 0  # includes outside the mask
        ring_total = _sums(window[ring_all & (grown == 0)].astype(np.int64), None, n_blobs)
        ring_score = (tape_ring / np.maximum(ring_total, 1))[1:]
        line_dist = _line_distance(core_sum / np.maximum(core_n, 1)[:, None], t_b, s_b)
        colour_score = np.where(core_n >= 3, np.clip(1.5 - 2.0 * line_dist, 0.0, 1.0), 1.0)[1:]
        solidity = _solidity(stats[keep], labels, np.flatnonzero(keep))
        # a faint hole's outline is as ragged as the noise makes it: only a shape far from a disc fails
        solidity_score = np.clip((solidity - (FAINT_SOLIDITY if faint else 0.7)) / 0.2, 0.0, 1.0)
        centres = np.stack([cx, cy], axis=1)[1:]
        area_px = m0[1:].copy()
        # edges: where the local coverage crosses ½ between two window pixels of one blob
        coverage = np.zeros(alpha.shape, dtype=np.float64)
        coverage[in_window] = a_local
        owner = np.zeros(alpha.shape, dtype=np.int64)
        owner[in_window] = wl
        edge_xy, edge_label = _half_crossings(coverage, owner)
        arc = _arc_coverage(edge_xy, edge_label, centres, n_blobs - 1)
        whole = ok[1:] & (((arc >= 0.875) & (ring_score >= 0.7)) | (ring_score >= 0.95))
        partial = ok[1:] & ~whole & (arc >= self.min_arc)
        fitted = _fit_partial(edge_xy, edge_label, np.flatnonzero(partial) + 1, centres)
        # the hole's size by its area or by the disc of its long axis, whichever fits its neighbours
        # better: a round hole seen obliquely is an ellipse whose long axis keeps the hole's
        # diameter, so a foreshortened hole beside less oblique ones (a back's relief) is no fragment
        major_var, minor_var, long_axis = _moment_axes(cxx[1:], cyy[1:], cxy[1:])
        disc_px = 4.0 * np.pi * major_var  # π (2a)² / 4 with a = 2 √λ_max the semi-major axis
        fit_ok = np.zeros(len(centres), dtype=bool)
        for b, (centre, ellipse_area, fit_score, major_px) in fitted.items():
            centres[b - 1] = centre
            area_px[b - 1] = ellipse_area
            disc_px[b - 1] = 0.25 * np.pi * major_px**2
            fit_ok[b - 1] = fit_score > 0
            solidity_score[b - 1] = fit_score  # notches are expected on a cut hole; the fit judges it
        references = whole if np.count_nonzero(whole) >= 3 else whole | fit_ok
        lowest = FAINT_SIZE_RATIO if faint else 0.45
        size_score = _size_score(centres, area_px, references, lowest=lowest)
        by_axis = _size_score(centres, disc_px, references, lowest=lowest)
        oblique = np.flatnonzero(whole & (by_axis > size_score)) if self.foreshortened else np.zeros(0, int)
        if len(oblique):  # only a whole ellipse may plead foreshortening: not a fragment cut along a chord
            shape = _fit_partial(edge_xy, edge_label, oblique + 1, centres)
            ellipse_q = np.array([shape[b + 1][2] if b + 1 in shape else 0.0 for b in oblique.tolist()])
            ratio = np.sqrt(minor_var / np.maximum(major_var, 1e-12))
            aligned = _squeezed_alike(centres, ratio, long_axis, oblique, references)
            plead = (ellipse_q >= 0.5) & (aligned | faint)  # a faint hole's moments are too noisy to say
            size_score[oblique] = np.where(plead, by_axis[oblique], size_score[oblique])
        colour_score = colour_score * flat_score
        partial_q = size_score * colour_score * solidity_score  # solidity_score holds the fit quality here
        partial_ok = fit_ok & (size_score >= 0.25) & (solidity_score >= 0.25)
        score = np.where(
            whole,
            np.clip((ring_score - 0.5) / 0.4, 0.0, 1.0) * size_score * colour_score * solidity_score,
            np.where(partial_ok, 0.5 + 0.4 * partial_q, 0.0),
        )
        good = score >= self.min_score
        if not self.arcs:
            return Dots2D(centres[good], 2.0 * np.sqrt(area_px[good] / np.pi), score[good])
        if not self.keep_fitted:
            good = good & whole
        # references: whole holes scoring ≥ 0.65 whatever min_score is (so that min_score only
        # filters, and a lower one does not change which fits are found)
        ids = np.flatnonzero(whole & (score >= REFERENCE_SCORE))  # 0-based blob index of each
        if len(ids) < 1:
            return Dots2D(centres[good], 2.0 * np.sqrt(area_px[good] / np.pi), score[good])
        ref_of_label = np.full(n_blobs, -1, dtype=np.int64)
        ref_of_label[ids + 1] = np.arange(len(ids))
        ref_centres = centres[ids]
        moments = np.stack([cxx, cyy, cxy], axis=1)[1:][ids]
        edge_ref = ref_of_label[edge_label]
        shapes = reference_shapes(ref_centres, moments, edge_xy, edge_ref)
        edge_count = float(np.median(np.bincount(edge_ref[edge_ref >= 0], minlength=len(ids))))
        exclude = (ref_of_label[window] >= 0) & (window > 0)
        tape_zone = cv2.dilate(mask, np.ones((3, 3), np.uint8)) > 0
        arcs = find_arc_holes(alpha.astype(np.float32), roi, tape_zone, exclude, ref_centres, shapes,
                              s_b[1:][ids], edge_count, t0.astype(np.float64))
        arc_score = self._score_arcs(arcs, edge_count)
        new = arc_score >= self.min_score
        kept = np.flatnonzero(good)
        if new.any() and len(kept):  # one detection per hole: the higher score of a blob and a fit
            radius = np.sqrt(arcs.area_px / np.pi)
            close = (np.sum((arcs.centres_px[:, None] - centres[kept][None]) ** 2, axis=2)
                     <= ((0.8 * radius) ** 2)[:, None]) & new[:, None]  # (Q, K)
            fit_wins = arc_score[:, None] > score[kept][None]
            new &= ~np.any(close & ~fit_wins, axis=1)
            good[kept[np.any(close & fit_wins & new[:, None], axis=0)]] = False
        return Dots2D(np.concatenate([centres[good], arcs.centres_px[new]]),
                      np.concatenate([2.0 * np.sqrt(area_px[good] / np.pi), 2.0 * np.sqrt(arcs.area_px[new] / np.pi)]),
                      np.concatenate([score[good], arc_score[new]]))

    def _colours(self, roi: NDArray[np.float32], mask: NDArray[np.uint8], inside: NDArray[np.bool_]
                 ) -> tuple[FloatArray, FloatArray, FloatArray] | None:
        """Step 1's colours: tape ``T``, hole ``S`` and the tape's colours ``(K, 3)`` (K > 1 on a
        patterned tape), or None when the holes differ from the tape by less than ``min_contrast``."""
        tape_pixels = roi[inside]
        t0 = np.median(tape_pixels[::2], axis=0)
        dist = np.linalg.norm(tape_pixels - t0, axis=1)
        top = float(dist.max())
        if top < self.min_contrast:
            return None
        scaled = np.clip(dist * (255.0 / top), 0, 255).astype(np.uint8).reshape(-1, 1)
        otsu, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
        hole_pixels = tape_pixels[dist > otsu * top / 255.0]
        if len(hole_pixels) < self.min_area_px:
            return None
        s0 = np.median(hole_pixels, axis=0)
        tapes = t0[None, :]
        around = _surround_colour(roi, mask, 2 * self.window_px + 4)
        if around is not None and np.linalg.norm(s0 - around) > 0.75 * np.linalg.norm(around - t0):
            # What split off is as far from the skin around the tape as the tape is: a patterned
            # tape (stripes of several colours). The holes show the skin around the tape; the rest
            # is tape of several colours, each pixel on the line from its own tape colour to the
            # skin (kept only if the tape's colours are distinct, not one colour's shading).
            pattern = _pattern_colours(tape_pixels, around)
            if pattern is not None:
                s0, tapes = pattern
                t0 = tapes[0]
        axis = s0 - t0
        if float(axis @ axis) < self.min_contrast**2:
            return None
        return t0, s0, tapes

    def _faint_colours(self, roi: NDArray[np.float32], mask: NDArray[np.uint8], inside: NDArray[np.bool_]
                       ) -> tuple[NDArray[np.float32], FloatArray, FloatArray] | None:
        """Colours of holes fainter than ``min_contrast`` (skin-like tape on skin), or None.

        Too faint for Otsu's split of single pixels, such holes still show the skin around the
        tape, so that is ``S``. The coverage's noise is measured on the tape itself, away from the
        holes: ``σ_α`` = 1.4826 × the MAD of ``α`` minus its 7×7 mean (the shading across the tape
        does not count; JPEG's blotchy chroma noise escapes the image-wide estimate of
        :mod:`._noise`), and the region is smoothed (Gaussian, symmetric: centroids stay) by the
        least blur that brings ``σ_α`` to ``faint_noise``. Returns the smoothed region, ``T`` and
        ``S``; None if there is no skin around the mask, the contrast is under ``faint_contrast``
        or no blur up to 2 px brings the noise down to ``1.5 × faint_noise``.
        """
        around = _surround_colour(roi, mask, 2 * self.window_px + 4)
        if around is None:
            return None
        best: tuple[float, NDArray[np.float32], FloatArray] | None = None
        for blur_px in (0.0, 0.7, 1.0, 1.4, 2.0):
            region = roi if blur_px == 0 else cv2.GaussianBlur(roi, (0, 0), blur_px, borderType=cv2.BORDER_REFLECT)
            t0 = np.median(region[inside][::2], axis=0).astype(np.float64)
            axis = around - t0
            norm2 = float(axis @ axis)
            if norm2 < self.faint_contrast**2:
                return None
            coverage = (region - t0.astype(np.float32)) @ (axis / norm2).astype(np.float32)  # (h, w)
            local = cv2.blur(coverage, (7, 7), borderType=cv2.BORDER_REFLECT)
            tape = inside & (local < 0.25)  # away from the holes
            if np.count_nonzero(tape) < 50:
                return None
            detail = (coverage - local)[tape]
            noise = 1.4826 * float(np.median(np.abs(detail - np.median(detail))))
            if best is None or noise < best[0]:
                best = (noise, np.asarray(region, np.float32), t0)
            if noise <= self.faint_noise:
                break
        assert best is not None
        noise, region, t0 = best
        if noise > 1.5 * self.faint_noise:
            return None
        return region, t0, around

    def _score_arcs(self, arcs: ArcHoles, edge_count: float) -> FloatArray:
        """Score of each arc-fitted hole, 0 for those that fail a test."""
        # most of the outline borders tape: the centre is seen (a convex occluder hides more than
        # half of the outline before it reaches the centre)
        most = ((arcs.arc >= self.arc_min) & (arcs.residual_px <= 0.35) & (arcs.tape_inside <= 0.1)
                & (arcs.centre_alpha >= 0.5) & (arcs.skin_inside >= 0.4) & (arcs.sharpness >= 0.8)
                & (np.abs(arcs.scale - 1.0) <= 0.12))
        # a shorter arc (an occluder as bright as skin borders the rest of the hole): only a clean,
        # sharp, hole-sized arc around flat hole-coloured skin
        part = ((arcs.arc >= 0.3) & (arcs.residual_px <= 0.25) & (arcs.tape_inside <= 0.05)
                & (arcs.skin_inside >= 0.9) & (arcs.spread <= 0.12) & (arcs.sharpness >= 0.9)
                & (arcs.scale >= 0.9) & (arcs.scale <= 1.17) & (arcs.n_inliers >= max(10.0, 0.25 * edge_count)))
        # the centre shows the same skin as the seen part of the hole, not an occluder lying over it
        # (unless hits on hidden centres are wanted: the fit finds their true centre all the same)
        same = self.keep_hidden | (arcs.centre_step <= np.where(most, 0.12, 0.08))
        fit = np.clip(1.0 - arcs.residual_px / 0.5, 0.0, 1.0)
        score = np.where((most | part) & same, 0.65 + 0.25 * np.clip((arcs.arc - 0.3) / 0.5, 0.0, 1.0) * fit, 0.0)
        order = np.argsort(-score, kind="stable")  # one fit per hole: the best of fits closer than a radius
        radius2 = arcs.area_px / np.pi
        for i, a in enumerate(order.tolist()):
            if score[a] == 0:
                break
            for b in order[i + 1:].tolist():
                if np.sum((arcs.centres_px[a] - arcs.centres_px[b]) ** 2) < radius2[a]:
                    score[b] = 0.0
        return score


def _surround_colour(roi: FloatArray, mask: NDArray[np.uint8], width_px: int) -> FloatArray | None:
    """Median colour of a band ``width_px`` wide just outside the mask (the skin around the tape), or None."""
    band = (cv2.dilate(mask, disc(2 * width_px + 1)) > 0) & (cv2.dilate(mask, disc(3)) == 0)
    if np.count_nonzero(band) < 20:
        return None
    return np.asarray(np.median(roi[band], axis=0), dtype=np.float64)


def _pattern_colours(tape_pixels: FloatArray, skin: FloatArray, k: int = 2) -> tuple[FloatArray, FloatArray] | None:
    """Hole colour and ``k`` tape colours of a patterned tape, given the colour of the skin around it.

    Hole pixels are those Otsu's threshold on the distance to ``skin`` puts near it (the hole
    colour is their median); the others are clustered (k-means) into the tape's colours, largest
    cluster first. None when too few pixels fall on either side.
    """
    dist = np.linalg.norm(tape_pixels - skin, axis=1)
    top = float(dist.max())
    if top <= 0:
        return None
    scaled = np.clip(dist * (255.0 / top), 0, 255).astype(np.uint8).reshape(-1, 1)
    otsu, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    near = dist <= otsu * top / 255.0
    far = tape_pixels[~near][::2].astype(np.float32)
    if np.count_nonzero(near) < 3 or len(far) < 10 * k:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    cv2.setRNGSeed(0)
    _, labels, centres = cv2.kmeans(far, k, None, criteria, 3, cv2.KMEANS_PP_CENTERS)
    order = np.argsort(-np.bincount(labels.ravel(), minlength=k))
    hole, tapes = np.median(tape_pixels[near], axis=0), centres[order].astype(np.float64)
    spread = np.linalg.norm(tapes[1:] - tapes[0], axis=1)
    if np.any(spread < 0.5 * np.linalg.norm(skin - tapes[0])):
        return None
    return hole, tapes


def _coverage(colours: FloatArray, tapes: FloatArray, skin: FloatArray) -> FloatArray:
    """Skin coverage of each colour ``(P, 3)`` on the segment from its nearest tape colour to the skin.

    ``tapes (K, 3)``; ``skin (P, 3)`` or ``(1, 3)``. With one tape colour this is the linear
    mixture coordinate ``(x − T)·(S − T)/|S − T|²``; with several (a patterned tape) each pixel
    uses the segment ``T_k → S`` it lies closest to.
    """
    best = np.zeros(len(colours))
    best_d = np.full(len(colours), np.inf)
    for t in tapes:
        axis = skin - t
        a = np.sum((colours - t) * axis, axis=1) / np.maximum(np.sum(axis * axis, axis=1), 1.0)
        if len(tapes) == 1:  # one tape colour: no segment to choose (the detector's hot path)
            return a
        d = np.linalg.norm(colours - t - np.clip(a, 0.0, 1.0)[:, None] * axis, axis=1)
        pick = d < best_d
        best[pick], best_d[pick] = a[pick], d[pick]
    return best


def _fill_enclosed(mask: NDArray[np.uint8], max_area_px: float) -> NDArray[np.uint8]:
    """``mask`` with the regions it encloses (4-connected, not touching the border) of at most
    ``max_area_px`` pixels filled: whole holes that the tape mask left out."""
    _, labels, stats, _ = cv2.connectedComponentsWithStats((mask == 0).view(np.uint8), connectivity=4)
    h, w = mask.shape
    x, y, bw, bh, area = (stats[:, i] for i in range(5))
    enclosed = (area <= max_area_px) & (x > 0) & (y > 0) & (x + bw < w) & (y + bh < h)
    enclosed[0] = False  # label 0 is the mask itself
    if not enclosed.any():
        return mask
    return np.where(enclosed[labels], np.uint8(1), mask).astype(np.uint8)


def _peak_blobs(alpha: NDArray[np.float32], above: NDArray[np.bool_], n: int, labels: NDArray[np.int32],
                stats: NDArray[np.int32], min_area_px: float) -> tuple[int, NDArray[np.int32], NDArray[np.int32]]:
    """Faint holes' blobs: one per peak of the coverage smoothed at the hole scale.

    Noise bridges faint neighbouring holes above the threshold, so each pixel of ``above`` goes
    to its nearest peak (within a hole diameter ``d``, the typical blob's) of the coverage
    smoothed by ``σ = d / 2√2`` (the scale at which a disc of diameter ``d`` responds most).
    """
    area = stats[1:, cv2.CC_STAT_AREA]
    big_enough = area >= min_area_px
    if np.count_nonzero(big_enough) < 3:
        return n, labels, stats
    d = 2.0 * math.sqrt(float(np.median(area[big_enough])) / math.pi)
    smooth = cv2.GaussianBlur(alpha, (0, 0), d / (2.0 * math.sqrt(2.0)))
    k = max(3, 2 * int(d / 2) + 1)
    peaks = (smooth >= cv2.dilate(smooth, np.ones((k, k), np.uint8))) & above & (smooth > 0.35)
    count, marks = cv2.connectedComponents(peaks.view(np.uint8), connectivity=8)
    if count < 2:
        return n, labels, stats
    dist, nearest = cv2.distanceTransformWithLabels((marks == 0).view(np.uint8), cv2.DIST_L2, 5,
                                                    labelType=cv2.DIST_LABEL_CCOMP)
    # nearest holds the label of the nearest zero pixel's component (numbered by OpenCV): map it back
    lookup = np.zeros(int(nearest.max()) + 1, dtype=np.int32)
    lookup[nearest[marks > 0]] = marks[marks > 0]
    out = np.where(above & (dist <= d), lookup[nearest], 0).astype(np.int32)
    new_stats = np.zeros((count, 5), dtype=np.int32)
    for index, box in enumerate(ndimage.find_objects(out), start=1):  # bounding boxes, as OpenCV's stats
        if box is not None:
            rows, cols = box
            new_stats[index, :4] = cols.start, rows.start, cols.stop - cols.start, rows.stop - rows.start
    new_stats[:, cv2.CC_STAT_AREA] = np.bincount(out.ravel(), minlength=count)[:count]
    return count, out, new_stats


def _split_necks(n: int, labels: NDArray[np.int32], stats: NDArray[np.int32],
                 min_area_px: float) -> tuple[int, NDArray[np.int32], NDArray[np.int32]]:
    """Split blobs of more than 1.5 typical areas where they narrow.

    The typical area ``A`` is the median blob area (most blobs are single holes). In a larger
    blob, the cores are the pixels farther than ``0.5 √(A/π)`` from its edge; with two or more
    separate cores each blob pixel goes to the nearest core (``cv2.distanceTransformWithLabels``).
    """
    area = stats[1:, cv2.CC_STAT_AREA]
    big_enough = area >= min_area_px
    if np.count_nonzero(big_enough) < 3:
        return n, labels, stats
    typical = float(np.median(area[big_enough]))
    radius = np.sqrt(typical / np.pi)
    next_label = n
    changed = False
    for index in (np.flatnonzero(area > 1.5 * typical) + 1).tolist():
        x, y, w, h = (int(v) for v in stats[index, :4])
        patch = (labels[y:y + h, x:x + w] == index).astype(np.uint8)
        padded = cv2.copyMakeBorder(patch, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
        depth = cv2.distanceTransform(padded, cv2.DIST_L2, 3)[1:-1, 1:-1]
        cores = (depth > 0.5 * radius).astype(np.uint8)
        n_cores, _ = cv2.connectedComponents(cores, connectivity=8)
        if n_cores <= 2:  # one core (label 0 is the background)
            continue
        _, nearest = cv2.distanceTransformWithLabels(1 - cores, cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_CCOMP)
        parts = np.unique(nearest[patch > 0])
        view = labels[y:y + h, x:x + w]
        for k, part in enumerate(parts.tolist()):
            if k == 0:
                continue  # the first part keeps the blob's label
            view[(patch > 0) & (nearest == part)] = next_label
            next_label += 1
        changed = True
    if not changed:
        return n, labels, stats
    counts = np.bincount(labels.ravel(), minlength=next_label)
    new_stats = np.zeros((next_label, 5), dtype=np.int32)
    new_stats[:, cv2.CC_STAT_AREA] = counts
    ys, xs = np.nonzero(labels)
    lab = labels[ys, xs]
    for col, values, fn in ((cv2.CC_STAT_LEFT, xs, np.minimum), (cv2.CC_STAT_TOP, ys, np.minimum)):
        start = np.full(next_label, np.iinfo(np.int32).max, dtype=np.int64)
        fn.at(start, lab, values)
        new_stats[:, col] = np.where(counts > 0, start, 0)
    for col, values, origin in ((cv2.CC_STAT_WIDTH, xs, cv2.CC_STAT_LEFT), (cv2.CC_STAT_HEIGHT, ys, cv2.CC_STAT_TOP)):
        stop = np.full(next_label, -1, dtype=np.int64)
        np.maximum.at(stop, lab, values)
        new_stats[:, col] = np.where(counts > 0, stop - new_stats[:, origin] + 1, 0)
    return next_label, labels, new_stats


def _half_crossings(coverage: FloatArray, owner: NDArray[np.int64]) -> tuple[FloatArray, NDArray[np.int64]]:
    """Sub-pixel points where ``coverage`` crosses ½ between 4-neighbours of one blob (``owner`` > 0).

    Returns the points (P, 2) ``(x, y)`` and the owning blob of each (P,).
    """
    points, labels = [], []
    for axis in (1, 0):
        a = coverage[:, :-1] if axis == 1 else coverage[:-1, :]
        b = coverage[:, 1:] if axis == 1 else coverage[1:, :]
        la = owner[:, :-1] if axis == 1 else owner[:-1, :]
        lb = owner[:, 1:] if axis == 1 else owner[1:, :]
        hit = (la > 0) & (la == lb) & ((a - 0.5) * (b - 0.5) < 0)
        ys, xs = np.nonzero(hit)
        va, vb = a[ys, xs], b[ys, xs]
        t = (va - 0.5) / (va - vb)
        px = xs + t if axis == 1 else xs.astype(np.float64)
        py = ys.astype(np.float64) if axis == 1 else ys + t
        points.append(np.stack([px, py], axis=1))
        labels.append(la[ys, xs])
    return np.concatenate(points), np.concatenate(labels)


ARC_BINS = 16


def _arc_coverage(points: FloatArray, labels: NDArray[np.int64], centres: FloatArray, n: int) -> FloatArray:
    """Share of ``ARC_BINS`` angular sectors around each blob's centroid that hold an edge point, (n,)."""
    if len(points) == 0:
        return np.zeros(n)
    d = points - centres[labels - 1]
    sector = ((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * ARC_BINS).astype(np.int64) % ARC_BINS
    hit = np.unique((labels - 1) * ARC_BINS + sector)
    return np.bincount(hit // ARC_BINS, minlength=n)[:n] / ARC_BINS


def _fit_partial(points: FloatArray, labels: NDArray[np.int64], blobs: NDArray[np.int64],
                 centres: FloatArray) -> dict[int, tuple[FloatArray, float, float, float]]:
    """Ellipse fits to the tape-bordered edge of partly hidden holes: blob → (centre, area, quality,
    major axis px).

    Quality is 1 − RMS radial residual / 0.5 px (clipped to [0, 1]); fits with fewer than 8
    points, a centre off the blob's box, or a residual above 0.5 px score 0.
    """
    out: dict[int, tuple[FloatArray, float, float, float]] = {}
    if not len(blobs):
        return out
    order = np.argsort(labels, kind="stable")
    sorted_labels = labels[order]
    starts = np.searchsorted(sorted_labels, blobs, side="left")
    stops = np.searchsorted(sorted_labels, blobs, side="right")
    for b, i0, i1 in zip(blobs.tolist(), starts.tolist(), stops.tolist(), strict=True):
        pts = points[order[i0:i1]]
        if len(pts) < 8:
            continue
        (ex, ey), (w, h), angle = cv2.fitEllipseDirect(pts.astype(np.float32))
        if not (np.isfinite(ex) and np.isfinite(ey) and w > 0 and h > 0):
            continue
        lo, hi = pts.min(axis=0) - 0.5 * max(w, h), pts.max(axis=0) + 0.5 * max(w, h)
        if not (lo[0] <= ex <= hi[0] and lo[1] <= ey <= hi[1]):
            continue
        theta = np.deg2rad(angle)
        rot = np.array([[np.cos(theta), np.sin(theta)], [-np.sin(theta), np.cos(theta)]])
        local = (pts - [ex, ey]) @ rot.T  # (P, 2) in the ellipse's axes
        radius = np.hypot(local[:, 0] / (w / 2), local[:, 1] / (h / 2))
        residual = float(np.sqrt(np.mean((radius - 1.0) ** 2))) * 0.25 * (w + h)
        quality = float(np.clip(1.0 - residual / 0.5, 0.0, 1.0))
        out[b] = (np.array([ex, ey]), float(np.pi * w * h / 4), quality, float(max(w, h)))
    return out


def _line_distance(colour: FloatArray, t: FloatArray, s: FloatArray) -> FloatArray:
    """Distance of ``colour`` (B, 3) from the segment line t–s, relative to |s − t|."""
    axis = s - t
    norm = np.maximum(np.linalg.norm(axis, axis=1), 1e-9)
    rel = colour - t
    along = np.sum(rel * axis, axis=1) / norm
    perp = np.sqrt(np.maximum(np.sum(rel**2, axis=1) - along**2, 0.0))
    return perp / norm


def _moment_axes(cxx: FloatArray, cyy: FloatArray, cxy: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Second moments → the variance along the long axis, along the short one, and the long axis's
    direction (radians), each ``(B,)``."""
    half = 0.5 * (cxx + cyy)
    rad = np.sqrt(np.maximum((0.5 * (cxx - cyy)) ** 2 + cxy**2, 0.0))
    return half + rad, np.maximum(half - rad, 0.0), 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)


def _squeezed_alike(centres: FloatArray, ratio: FloatArray, angle: FloatArray, blobs: NDArray[np.int64],
                    reference: NDArray[np.bool_], k: int = 4, max_turn_deg: float = 20.0,
                    min_squeeze: float = 0.15) -> NDArray[np.bool_]:
    """Per blob of ``blobs``: one of its ``k`` nearest ``reference`` blobs is squeezed (axis
    ``ratio`` ≤ 1 − ``min_squeeze``) along the same image direction (long axes, ``angle``, within
    ``max_turn_deg``).

    A back tilts smoothly, so a hole seen obliquely has neighbours foreshortened the same way; the
    remnant of a hole that a ball cuts, or a stray blob, has its long axis anywhere."""
    ref_idx = np.flatnonzero(reference)
    out = np.zeros(len(blobs), dtype=bool)
    if len(ref_idx) < 2:
        return out
    for i, b in enumerate(blobs.tolist()):
        others = ref_idx[ref_idx != b]
        near = others[np.argsort(np.sum((centres[others] - centres[b]) ** 2, axis=1))[:k]]
        turn = np.abs((angle[near] - angle[b] + 0.5 * np.pi) % np.pi - 0.5 * np.pi)
        out[i] = bool(np.any((ratio[near] <= 1.0 - min_squeeze) & (turn <= np.deg2rad(max_turn_deg))))
    return out


def _size_score(centres: FloatArray, area: FloatArray, reference: NDArray[np.bool_], k: int = 4,
                lowest: float = 0.45) -> FloatArray:
    """``min(r, 1/r)`` of each area against the median of its ``k`` nearest ``reference`` blobs,
    ``lowest``…``lowest + 0.35`` → 0…1."""
    n = len(centres)
    ref_idx = np.flatnonzero(reference)
    if len(ref_idx) < 3:
        return np.ones(n)
    d2 = np.sum((centres[:, None] - centres[ref_idx][None]) ** 2, axis=2)  # (n, R)
    d2[ref_idx, np.arange(len(ref_idx))] = np.inf  # not itself
    k = min(k, len(ref_idx) - 1)
    nearest = np.argpartition(d2, k - 1, axis=1)[:, :k]
    ref = np.median(area[ref_idx][nearest], axis=1)
    ratio = area / np.maximum(ref, 1e-9)
    return np.clip((np.minimum(ratio, 1.0 / np.maximum(ratio, 1e-9)) - lowest) / 0.35, 0.0, 1.0)


def _solidity(stats: NDArray[np.int32], labels: NDArray[np.int32], ids: NDArray[np.int64]) -> FloatArray:
    """Area over convex-hull area of each seed blob (1 for blobs too small to tell)."""
    out = np.ones(len(ids))
    for i, (label, st) in enumerate(zip(ids, stats, strict=True)):
        x, y, w, h, area = (int(v) for v in st[:5])
        if area < 12:
            continue
        patch = (labels[y:y + h, x:x + w] == label).astype(np.uint8)
        contours, _ = cv2.findContours(patch, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        hull = cv2.convexHull(np.concatenate(contours))
        hull_area = cv2.contourArea(hull) + 0.5 * cv2.arcLength(hull, True) + np.pi / 4
        out[i] = min(1.0, area / hull_area)
    return out
