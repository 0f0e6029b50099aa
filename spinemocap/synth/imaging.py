"""From a pinhole render to a camera image: lens distortion, sensor noise, quantisation.

The scene is rendered with an ideal pinhole camera of the same focal lengths on a canvas padded
so that every distorted pixel's undistorted ray falls inside it. For each output (distorted)
pixel ``p`` the map holds the canvas position ``K_r · undistort(K⁻¹ p)``; ``cv2.remap`` samples
the colour bilinearly there and the id image by nearest neighbour. The undistortion is solved by
fixed-point iteration to < 10⁻¹² (normalised units) on the full pixel grid once per camera.
A fisheye camera (``cv2.fisheye`` model) is rendered the same way: the pinhole canvas covers its
wider field of view, and the map inverts ``θd(θ)`` by Newton's method.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.geometry import Camera
from spinemocap.synth.render import RenderCamera

FloatArray = NDArray[np.float64]


def _undistort_normalised(xd: FloatArray, yd: FloatArray, dist: FloatArray,
                          iterations: int = 50) -> tuple[FloatArray, FloatArray]:
    k1, k2, p1, p2, k3 = (float(v) for v in dist)
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        nx, ny = (xd - dx) / radial, (yd - dy) / radial
        change = max(float(np.max(np.abs(nx - x))), float(np.max(np.abs(ny - y))))
        x, y = nx, ny
        if change < 1e-13:
            break
    return x, y


@dataclass(frozen=True, slots=True, eq=False)
class DistortionMap:
    """Per-camera resampling from the padded pinhole canvas to the distorted image.

    ``map_x, map_y (H, W) float32``: canvas coordinates of each image pixel; ``index (H, W)
    int64``: flat canvas index of the nearest canvas pixel (for id images); ``render_camera``:
    the pinhole canvas camera.
    """

    map_x: NDArray[np.float32]
    map_y: NDArray[np.float32]
    index: NDArray[np.int64]
    render_camera: RenderCamera

    @classmethod
    def for_camera(cls, camera: Camera) -> DistortionMap:
        w, h = camera.size_px
        k = camera.matrix
        u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        yd = (v - k[1, 2]) / k[1, 1]
        xd = (u - k[0, 2] - k[0, 1] * yd) / k[0, 0]
        if camera.fisheye:  # cv2.fisheye model: the canvas is a pinhole of the same focal length, wider
            from spinemocap.geometry.distortion import fisheye_undistort

            xy = fisheye_undistort(np.stack([xd, yd], axis=-1), camera.distortion)
            if not np.all(np.isfinite(xy)) or np.max(np.abs(xy)) > 3.0:
                raise ValueError(f"camera {camera.name}: the fisheye field of view is too wide to render "
                                 "through a pinhole canvas (at most ±71° from the axis)")
            x, y = xy[..., 0], xy[..., 1]
        else:
            x, y = _undistort_normalised(xd, yd, camera.distortion)
        ui = k[0, 0] * x + k[0, 1] * y + k[0, 2]
        vi = k[1, 1] * y + k[1, 2]
        pad_l = int(np.ceil(max(0.0, -ui.min()))) + 2
        pad_t = int(np.ceil(max(0.0, -vi.min()))) + 2
        pad_r = int(np.ceil(max(0.0, ui.max() - (w - 1)))) + 2
        pad_b = int(np.ceil(max(0.0, vi.max() - (h - 1)))) + 2
        cw, ch = w + pad_l + pad_r, h + pad_t + pad_b
        mx, my = ui + pad_l, vi + pad_t
        index = np.clip(np.rint(my), 0, ch - 1).astype(np.int64) * cw + np.clip(np.rint(mx), 0, cw - 1).astype(np.int64)
        if abs(k[0, 1]) > 1e-9:
            raise ValueError("skewed intrinsics are not supported by the renderer")
        rc = RenderCamera(rotation=camera.rotation, translation_m=camera.translation_m,
                          intrinsics=(float(k[0, 0]), float(k[1, 1]), float(k[0, 2] + pad_l), float(k[1, 2] + pad_t)),
                          size_px=(cw, ch))
        return cls(map_x=mx.astype(np.float32), map_y=my.astype(np.float32), index=index, render_camera=rc)

    def colour(self, canvas: NDArray[np.float32]) -> NDArray[np.float32]:
        return np.asarray(cv2.remap(canvas, self.map_x, self.map_y, cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_REPLICATE))

    def ids(self, canvas_ids: NDArray[np.uint32]) -> NDArray[np.uint32]:
        return canvas_ids.reshape(-1)[self.index]

    def canvas_pixels(self, points_m: FloatArray) -> FloatArray:
        """Ideal (undistorted) canvas pixel positions of world points ``(..., 3)`` → ``(..., 2)``."""
        rc = self.render_camera
        pc = np.asarray(points_m, dtype=float) @ rc.rotation.T + rc.translation_m
        fx, fy, cx, cy = rc.intrinsics
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.stack([fx * pc[..., 0] / pc[..., 2] + cx, fy * pc[..., 1] / pc[..., 2] + cy], axis=-1)


def to_sensor(colour: NDArray[np.float32], *, rng: np.random.Generator, noise_dn: float,
              shot_noise_gain: float, full_scale_dn: float = 255.0) -> NDArray[np.uint8]:
    """Scale linear colour to digital numbers, add read and shot noise, quantise to uint8 RGB."""
    dn = colour.astype(np.float32) * np.float32(full_scale_dn)
    if noise_dn > 0 or shot_noise_gain > 0:
        sigma = np.sqrt(np.float32(noise_dn) ** 2 + np.float32(shot_noise_gain) * np.maximum(dn, 0))
        dn = dn + sigma * rng.standard_normal(dn.shape, dtype=np.float32)
    return np.clip(np.rint(dn), 0, 255).astype(np.uint8)
