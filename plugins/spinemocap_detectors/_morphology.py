"""Binary-mask helpers shared by the detectors (uint8 0/1 images, OpenCV)."""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

U8 = NDArray[np.uint8]


def u8(array: object) -> U8:
    """An OpenCV result as a uint8 array (no copy when it already is one)."""
    return np.asarray(array, dtype=np.uint8)


def disc(diameter_px: int) -> U8:
    """An elliptical structuring element of odd size ≥ 1."""
    size = max(1, int(diameter_px) | 1)
    return u8(cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))


def hole_labels(binary: U8, *, min_area_px: float = 0.0,
                max_area_px: float = np.inf) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """Label the holes of ``binary``: background regions (4-connected) that touch no image border.

    Returns
    -------
    labels : (H, W) int32, 1..K on the pixels of holes with area in [min_area_px, max_area_px], else 0
    areas : (K,) pixel areas of those holes
    """
    background = (binary == 0).astype(np.uint8)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(background, connectivity=4)
    h, w = binary.shape
    left, top = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    right = left + stats[:, cv2.CC_STAT_WIDTH]
    bottom = top + stats[:, cv2.CC_STAT_HEIGHT]
    area = stats[:, cv2.CC_STAT_AREA]
    inner = (left > 0) & (top > 0) & (right < w) & (bottom < h) & (area <= max_area_px) & (area >= min_area_px)
    inner[0] = False  # label 0 is the foreground
    relabel = np.zeros(len(inner), dtype=np.int32)
    relabel[inner] = np.arange(1, np.count_nonzero(inner) + 1, dtype=np.int32)
    return relabel[labels], area[inner].astype(np.int32)


def enclosed_holes(binary: U8, *, max_area_px: float = np.inf) -> tuple[U8, NDArray[np.int32]]:
    """The holes of ``binary`` with area ≤ ``max_area_px``: a 0/1 image and their areas (K,)."""
    labels, areas = hole_labels(binary, max_area_px=max_area_px)
    return (labels > 0).astype(np.uint8), areas


def fill_holes(binary: U8, *, max_area_px: float = np.inf) -> U8:
    """``binary`` with its enclosed holes of area ≤ ``max_area_px`` filled."""
    holes, _ = enclosed_holes(binary, max_area_px=max_area_px)
    return binary | holes
