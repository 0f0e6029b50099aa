"""Image noise: its level, and smoothing to a target level before colour classification.

Both detectors classify single pixels (tape or not; hole coverage), so their decisions degrade
when the sensor's noise approaches the colour differences they separate. A Gaussian blur of
``σ_b`` pixels divides white noise by ``2 √π σ_b`` and — being symmetric — leaves the centroid of
an isolated hole where it was, so the image is smoothed just enough to bring its noise down to
``target`` (docs/detection.md, "Noise").

The level is Immerkær's estimate made robust: the response of the 3×3 kernel
``[[1, −2, 1], [−2, 4, −2], [1, −2, 1]]`` (zero on any locally linear image) has a standard
deviation of 6 σ on white noise of σ; σ is taken from the median absolute response (× 1.4826),
over unclipped pixels (all of a 3×3 neighbourhood within 3…252) of 32 bands of rows spread over
the image (all bands in one vectorised pass: ~1 ms at 612×400, ~3 ms at 1224×800), and edges (a
minority) do not bias it.
"""

from __future__ import annotations

import math
import weakref

import cv2
import numpy as np
from numpy.typing import NDArray

KERNEL = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
TARGET_NOISE = 2.5
"""Noise (8-bit units, per channel) the detectors work at; images noisier than this are smoothed."""
MIN_BLUR_PX = 0.5
"""Smaller blurs are not applied (they change nothing a detector sees)."""
MAX_BLUR_PX = 2.0
"""The blur never exceeds this: beyond it the holes themselves would be washed out."""


_last: tuple[weakref.ref[np.ndarray], int, float] | None = None
"""The last image measured (a weak reference), its band count and its noise: the tape and the dot
detector both ask for the same frame's level, and the answer is the same."""


def noise_sigma(image: NDArray[np.uint8], *, bands: int = 32) -> float:
    """Standard deviation of the pixel noise of ``image (H, W[, 3])`` uint8, 8-bit units (all channels).

    Asked again for the same (unchanged, read-only) array, the last answer is returned."""
    global _last
    if _last is not None and _last[0]() is image and _last[1] == bands:
        return _last[2]
    sigma = _noise_sigma(np.asarray(image), bands)
    if isinstance(image, np.ndarray) and not image.flags.writeable:
        _last = (weakref.ref(image), bands, sigma)
    return sigma


def _noise_sigma(array: NDArray[np.uint8], bands: int) -> float:
    h, w = array.shape[:2]
    if h < 3 or w < 3:
        return 0.0
    tops = np.unique(np.linspace(0, h - 3, min(bands, h - 2)).round().astype(np.int64))
    # every band at once: its three rows, (B, W[, C]) each; per row the centre pixels' horizontal
    # second difference and their 3-pixel minimum and maximum, then combined across the three rows
    rows = [array[tops + k] for k in range(3)]
    second = [row[:, :-2].astype(np.int16) - 2 * row[:, 1:-1].astype(np.int16) + row[:, 2:] for row in rows]
    response = second[0] - 2 * second[1] + second[2]  # the kernel's response, (B, W − 2[, C])
    low = np.minimum.reduce([np.minimum(np.minimum(row[:, :-2], row[:, 1:-1]), row[:, 2:]) for row in rows])
    high = np.maximum.reduce([np.maximum(np.maximum(row[:, :-2], row[:, 1:-1]), row[:, 2:]) for row in rows])
    values = np.abs(response[(low >= 3) & (high <= 252)]).astype(np.float32)
    return float(1.4826 * np.median(values) / 6.0) if len(values) else 0.0


def blur_for(sigma_noise: float, *, target: float = TARGET_NOISE) -> float:
    """The Gaussian blur, px, that brings white noise of ``sigma_noise`` down to ``target`` (0: none needed)."""
    blur = sigma_noise / (2.0 * math.sqrt(math.pi) * target) if target > 0 else 0.0
    return 0.0 if blur < MIN_BLUR_PX else min(blur, MAX_BLUR_PX)


def smoothed(image: NDArray[np.uint8], blur_px: float) -> NDArray[np.uint8]:
    """``image`` blurred by a Gaussian of ``blur_px`` (itself when 0)."""
    if blur_px <= 0:
        return image
    return np.ascontiguousarray(cv2.GaussianBlur(image, (0, 0), blur_px, borderType=cv2.BORDER_REFLECT))


def denoised(image: NDArray[np.uint8], *, target: float = TARGET_NOISE) -> NDArray[np.uint8]:
    """``image`` smoothed just enough for its noise to reach ``target`` (itself when already quieter)."""
    return smoothed(image, blur_for(noise_sigma(image), target=target))
