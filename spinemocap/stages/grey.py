"""Grey images converted only where they are read (docs/tracking.md#speed).

The fit reads the grey image of each camera in one crop around the projected tape
(:func:`spinemocap.stages.fit.image_cost.build_image_cost`); converting the whole image costs
~2.5 ms per 1224×800 camera, the crop a tenth of that. :class:`GreyOnDemand` stands for the grey
image ``(H, W)`` float32 in [0, 1] and converts the rows and columns a slice asks for; the
values are those of :func:`grey_image` pixel for pixel (the conversion is per pixel).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

_SCALE = np.float32(1.0 / 255.0)


def grey_image(image: NDArray[np.uint8]) -> NDArray[np.float32]:
    """RGB uint8 ``(H, W, 3)`` → grey float32 ``(H, W)`` in [0, 1] (ITU-R 601 weights, as OpenCV)."""
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) * _SCALE


class GreyOnDemand:
    """The grey image of an RGB image, converted per slice when indexed (``grey[v0:v1, u0:u1]``).

    Has ``shape``, ``ndim`` and ``dtype`` like the array it stands for; ``np.asarray`` converts
    the whole image. Slicing with anything else than two basic slices converts the whole image
    first (correct, not faster).
    """

    __slots__ = ("_rgb", "shape")

    def __init__(self, image: NDArray[np.uint8]) -> None:
        rgb = np.asarray(image)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
        self._rgb = rgb
        self.shape: tuple[int, int] = (int(rgb.shape[0]), int(rgb.shape[1]))

    ndim = 2
    dtype = np.dtype(np.float32)

    def __getitem__(self, key: Any) -> NDArray[np.float32]:
        if isinstance(key, tuple) and len(key) == 2 and all(isinstance(k, slice) for k in key):
            rows, cols = key
            if (rows.step in (None, 1)) and (cols.step in (None, 1)):
                crop = np.ascontiguousarray(self._rgb[rows, cols])
                if crop.size == 0:
                    return np.zeros(crop.shape[:2], np.float32)
                return grey_image(crop)
        return grey_image(self._rgb)[key]

    def __array__(self, dtype: Any = None, copy: Any = None) -> NDArray[Any]:
        grey = grey_image(self._rgb)
        return grey if dtype is None else grey.astype(dtype)
