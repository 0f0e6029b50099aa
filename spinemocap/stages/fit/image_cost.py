"""MRF2's image unary ``I_c``: inverted image inside the tape mask, distance transform outside (docs/model_fitting.md#mrf2-image-refinement).

Built once per frame in a region of interest around the projected template in every camera:

* inside the (hole-filled) tape mask: ``I = clip((hi − G_σ * img) / (hi − lo), 0, 1)`` — 0 on the
  bright holes, 1 on the dark tape — with ``G_σ`` a Gaussian of a third of the expected hole
  diameter in pixels (so each hole becomes a smooth bowl with its minimum at the hole's centre) and
  ``hi``/``lo`` the blurred image's median at the template's dots and at its edge midpoints;
* outside the mask: ``I = 1 + min(DT / d_px, 1)`` with ``DT`` the distance (px) to the mask and
  ``d_px`` the hole diameter: it grows away from the tape, bounded so an occluder (which also
  removes the mask) costs a camera at most 2;
* no image: 0.5 inside the mask; no mask: the inverted image everywhere; neither: no term.

Sampling is bilinear (sub-pixel) and vectorised over cameras and points; the gradient and Hessian
are central differences of the map, precomputed per pixel and interpolated the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.geometry.projector import Projector, focal_px
from spinemocap.stages.fit.problem import FitProblem

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class ImageCost:
    """Per camera a cost map and its derivatives in a region of interest.

    maps : (C, 6, H, W) float32, padded: ``I, I_u, I_v, I_uu, I_uv, I_vv`` (central differences)
    origin_px : (C, 2) ``(u0, v0)`` of each map's pixel (0, 0); shape : (C, 2) valid ``(h, w)``
    usable : (C,) cameras with a map
    """

    maps: NDArray[np.float32]
    origin_px: FloatArray
    shape: NDArray[np.int64]
    usable: NDArray[np.bool_]

    def sample(self, px: FloatArray, *, derivatives: int = 0) -> tuple[FloatArray, ...]:
        """Bilinear samples at ``px (C, ..., 2)``: values ``(C, ...)`` and validity ``(C, ...)``.

        ``derivatives=1`` adds the gradient ``(C, ..., 2)``; ``2`` also the Hessian ``(C, ..., 2, 2)``.
        Invalid samples (outside the map, NaN, unusable camera) have value 0 and zero derivatives.
        """
        n_c = len(self.maps)
        shape = px.shape[1:-1]
        flat = px.reshape(n_c, -1, 2)
        channels = 1 if derivatives == 0 else 3 if derivatives == 1 else 6
        values, valid = self._bilinear(flat, channels)
        out: list[FloatArray] = [values[..., 0].reshape((n_c, *shape)), valid.reshape((n_c, *shape))]
        if derivatives >= 1:
            out.append(values[..., 1:3].reshape((n_c, *shape, 2)))
        if derivatives >= 2:
            hxx, hxy, hyy = values[..., 3], values[..., 4], values[..., 5]
            hess = np.stack([np.stack([hxx, hxy], -1), np.stack([hxy, hyy], -1)], -2)
            out.append(hess.reshape((n_c, *shape, 2, 2)))
        return tuple(out)

    def _bilinear(self, flat: FloatArray, channels: int) -> tuple[FloatArray, NDArray[np.bool_]]:
        n_c = flat.shape[0]
        local = flat - self.origin_px[:, None, :]
        x, y = local[..., 0], local[..., 1]
        h = self.shape[:, 0:1].astype(float)
        w = self.shape[:, 1:2].astype(float)
        with np.errstate(invalid="ignore"):
            valid = (x >= 0) & (y >= 0) & (x <= w - 1.001) & (y <= h - 1.001) & self.usable[:, None]
        x = np.where(valid, x, 0.0)
        y = np.where(valid, y, 0.0)
        x0 = x.astype(np.int64)
        y0 = y.astype(np.int64)
        fx, fy = (x - x0)[..., None], (y - y0)[..., None]
        cam = np.arange(n_c)[:, None]
        if channels == 1:  # values only: gather from the contiguous first channel, flat indices
            flat_map = self.maps.reshape(-1)
            hmax, wmax = self.maps.shape[2:]
            base = (cam * 6 * hmax + y0) * wmax + x0
            v00, v01 = flat_map[base], flat_map[base + 1]
            v10, v11 = flat_map[base + wmax], flat_map[base + wmax + 1]
            fx1, fy1 = fx[..., 0], fy[..., 0]
            top = v00 + fx1 * (v01 - v00)
            value1 = top + fy1 * (v10 + fx1 * (v11 - v10) - top)
            return np.where(valid, value1, 0.0)[..., None], valid
        m = self.maps[:, :channels]
        v00 = m[cam, :, y0, x0]  # (C, P, channels)
        v01 = m[cam, :, y0, x0 + 1]
        v10 = m[cam, :, y0 + 1, x0]
        v11 = m[cam, :, y0 + 1, x0 + 1]
        top = v00 + fx * (v01 - v00)
        value = top + fy * (v10 + fx * (v11 - v10) - top)
        return np.where(valid[..., None], value, 0.0), valid


def values_at(image: ImageCost, cam: NDArray[np.int64], px: FloatArray) -> FloatArray:
    """Bilinear values at ``px (..., 2)`` in cameras ``cam (...)`` (−1 or outside: 0), shape ``(...)``."""
    c = np.maximum(cam, 0)
    local = px - image.origin_px[c].astype(px.dtype)
    x, y = local[..., 0], local[..., 1]
    h = image.shape[c, 0].astype(px.dtype)
    w = image.shape[c, 1].astype(px.dtype)
    with np.errstate(invalid="ignore"):
        valid = (cam >= 0) & (x >= 0) & (y >= 0) & (x <= w - 1.001) & (y <= h - 1.001) & image.usable[c]
    x = np.where(valid, x, 0.0)
    y = np.where(valid, y, 0.0)
    x0 = x.astype(np.int64)
    y0 = y.astype(np.int64)
    fx, fy = x - x0, y - y0
    hmax, wmax = image.maps.shape[2:]
    flat = image.maps.reshape(-1)
    base = (c * 6 * hmax + y0) * wmax + x0
    v00, v01 = flat[base], flat[base + 1]
    v10, v11 = flat[base + wmax], flat[base + wmax + 1]
    top = v00 + fx * (v01 - v00)
    return np.where(valid, top + fy * (v10 + fx * (v11 - v10) - top), 0.0)


def _derivatives(cost: NDArray[np.float32], out: NDArray[np.float32]) -> None:
    """Write the map and its central-difference first and second derivatives into ``out (6, h, w)``."""
    out[0] = cost
    gu = cv2.Sobel(cost, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
    out[1] = gu
    out[2] = cv2.Sobel(cost, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
    out[3] = cv2.Sobel(cost, cv2.CV_32F, 2, 0, ksize=1)
    out[4] = cv2.Sobel(gu, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
    out[5] = cv2.Sobel(cost, cv2.CV_32F, 0, 2, ksize=1)


def build_image_cost(problem: FitProblem, projector: Projector, positions_mm: FloatArray, visible: NDArray[np.bool_],
                     *, margin_fraction: float = 0.6, blur_fraction: float = 1.0 / 3.0,
                     max_roi_px: int = 1500) -> ImageCost:
    """Cost maps around the projected dots ``positions (D, 3)`` seen per camera ``visible (C, D)``."""
    layout = problem.layout
    n_c = projector.n_cams
    px = projector.project(positions_mm)  # (C, D, 2)
    depth = projector.depth_mm(positions_mm)
    f = focal_px(projector)
    e = layout.edges[layout.edge_kinds != 2]
    mids = 0.5 * (positions_mm[e[:, 0]] + positions_mm[e[:, 1]])
    mid_px = projector.project(mids)
    mid_vis = visible[:, e[:, 0]] & visible[:, e[:, 1]]
    spacing = float(layout.edge_lengths_mm.max())
    crops: list[NDArray[np.float32] | None] = []
    origins = np.zeros((n_c, 2))
    for c in range(n_c):
        image = problem.images_gray[c] if problem.images_gray is not None else None
        mask = problem.masks[c] if problem.masks is not None else None
        vis = visible[c] & np.all(np.isfinite(px[c]), axis=1)
        if (image is None and mask is None) or vis.sum() < 1:
            crops.append(None)
            continue
        mean_depth = float(np.mean(depth[c, vis]))
        dot_px = float(f[c] * layout.dot_diameter_mm / mean_depth)
        margin = margin_fraction * spacing * f[c] / mean_depth
        w, h = projector.size_px[c].astype(int)
        lo_uv = np.floor(px[c, vis].min(axis=0) - margin).astype(int)
        hi_uv = np.ceil(px[c, vis].max(axis=0) + margin).astype(int)
        u0, v0 = max(lo_uv[0], 0), max(lo_uv[1], 0)
        u1, v1 = min(hi_uv[0], w - 1), min(hi_uv[1], h - 1)
        if u1 - u0 < 4 or v1 - v0 < 4 or u1 - u0 > max_roi_px or v1 - v0 > max_roi_px:
            crops.append(None)
            continue
        origins[c] = (u0, v0)
        inside = None
        if mask is not None:
            m = np.ascontiguousarray(mask[v0:v1 + 1, u0:u1 + 1]).astype(np.uint8)
            k = max(3, round(1.2 * dot_px) | 1)
            kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
            inside = np.asarray(cv2.morphologyEx(m, cv2.MORPH_CLOSE, kernel)).astype(bool)
        if image is not None:
            roi = np.ascontiguousarray(image[v0:v1 + 1, u0:u1 + 1], dtype=np.float32)
            blurred = np.asarray(cv2.GaussianBlur(roi, (0, 0), max(blur_fraction * dot_px, 0.5)), dtype=np.float32)
            local = px[c, vis] - np.array([u0, v0])
            hi = _median_at(blurred, local)
            mvis = mid_vis[c] & np.all(np.isfinite(mid_px[c]), axis=1)
            lo = _median_at(blurred, mid_px[c, mvis] - np.array([u0, v0])) if mvis.any() else np.nan
            if np.isfinite(hi) and np.isfinite(lo) and hi - lo > 1e-3:
                cost = np.clip((hi - blurred) / (hi - lo), 0.0, 1.0).astype(np.float32)
            else:
                cost = np.full(roi.shape, 0.5, np.float32)
        else:
            cost = np.full((v1 - v0 + 1, u1 - u0 + 1), 0.5, np.float32)
        if inside is not None:
            dist = cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, 3)
            outside = 1.0 + np.minimum(dist / max(dot_px, 1.0), 1.0)
            cost = np.where(inside, cost, outside).astype(np.float32)
        crops.append(cost)
    usable = np.array([c is not None for c in crops])
    hmax = max([c.shape[0] for c in crops if c is not None], default=2)
    wmax = max([c.shape[1] for c in crops if c is not None], default=2)
    maps = np.zeros((n_c, 6, hmax, wmax), np.float32)
    shape = np.zeros((n_c, 2), np.int64)
    for c, crop in enumerate(crops):
        if crop is not None:
            _derivatives(crop, maps[c, :, : crop.shape[0], : crop.shape[1]])
            shape[c] = crop.shape
    return ImageCost(maps, origins, shape, usable)


def _median_at(image: NDArray[np.float32], uv: FloatArray) -> float:
    if len(uv) == 0:
        return float("nan")
    h, w = image.shape
    iu = np.clip(np.round(uv[:, 0]).astype(int), 0, w - 1)
    iv = np.clip(np.round(uv[:, 1]).astype(int), 0, h - 1)
    v = np.sort(image[iv, iu])
    n = len(v)
    return float(v[n // 2]) if n % 2 else float(0.5 * (v[n // 2 - 1] + v[n // 2]))
