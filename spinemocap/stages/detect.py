"""Stage 1 (docs/detection.md): per camera image, the tape mask and the holes inside it.

Also the *centroid bias* of a hole: the dot detector measures the centroid of the hole's image,
which is not the projection of the hole's centre when the view is oblique (perspective) and the
skin is curved. :func:`hole_centroid_offset_px` predicts that offset from a 3D model of the hole
(centre, normal, curvature, radius), so a later stage that has such a model (MRF2) can compare
like with like: ``blob centre − offset ≈ projected centre``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from spinemocap.geometry import Camera, tangent_basis
from spinemocap.plugin.protocols import DotDetector, TapeDetector
from spinemocap.types import Dots2D, FrameDetections

Image = NDArray[np.uint8]


def detect_image(image: Image, tape_detector: TapeDetector,
                 dot_detector: DotDetector) -> tuple[NDArray[np.bool_], Dots2D]:
    """Mask and dots of one ``(H, W, 3)`` RGB uint8 image."""
    array = np.asarray(image)
    if array.ndim != 3 or array.shape[2] != 3 or array.dtype != np.uint8:
        raise ValueError(f"image must be (H, W, 3) uint8 RGB, got {array.shape} {array.dtype}")
    mask = np.asarray(tape_detector.detect(array), dtype=bool)
    if mask.shape != array.shape[:2]:
        raise ValueError(f"tape detector returned a {mask.shape} mask for a {array.shape[:2]} image")
    dots = dot_detector.detect(array, mask) if mask.any() else Dots2D.empty()
    return mask, dots


def detect_frame(images: Sequence[Image], tape_detector: TapeDetector, dot_detector: DotDetector, *,
                 keep_masks: bool = False) -> FrameDetections:
    """Run the tape detector, then the dot detector inside its mask, on every camera's image.

    Parameters
    ----------
    images : C images ``(H, W, 3)`` uint8 RGB, in rig order
    tape_detector, dot_detector : implementations of the two protocols
    keep_masks : keep each camera's ``(H, W)`` bool mask in the result (else None)

    Returns
    -------
    FrameDetections : dots (distorted pixels) and masks per camera
    """
    dots: list[Dots2D] = []
    masks: list[NDArray[np.bool_] | None] = []
    for image in images:
        mask, found = detect_image(image, tape_detector, dot_detector)
        dots.append(found)
        masks.append(mask if keep_masks else None)
    return FrameDetections(tuple(dots), tuple(masks))


def hole_centroid_offset_px(camera: Camera, centres_m: NDArray[np.float64], normals: NDArray[np.float64],
                            radius_m: float, *, shape_per_m: NDArray[np.float64] | None = None,
                            basis: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
                            n_rings: int = 8, n_angles: int = 32) -> NDArray[np.float64]:
    """Centroid of the image of a round hole minus the projection of its centre, in pixels.

    The hole is a disc of ``radius_m`` on the surface ``X(u, v) = c + u e1 + v e2 −
    ½ [u v] S [u v]ᵀ n`` (outward normal ``n``; ``S`` positive for a convex back), sampled at
    ``n_rings × n_angles`` points of equal area; each sample's image area is ``|det J|`` of the
    projection (central differences), and the centroid is the area-weighted mean of the projected
    samples — what a coverage-weighted centroid measures.

    Parameters
    ----------
    camera : the camera (distortion included)
    centres_m, normals : (N, 3) hole centres and outward unit normals
    radius_m : hole radius
    shape_per_m : (N, 2, 2) shape operators in the basis ``(e1, e2)``; None: flat (perspective only)
    basis : the tangents ``(e1, e2)``, each (N, 3); default: any orthonormal pair

    Returns
    -------
    (N, 2) offsets, NaN where the hole is behind the camera
    """
    centres = np.asarray(centres_m, dtype=float).reshape(-1, 3)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    e1, e2 = basis if basis is not None else tangent_basis(n)
    shape = np.zeros((len(centres), 2, 2)) if shape_per_m is None else np.asarray(shape_per_m, float)
    rho = radius_m * np.sqrt((np.arange(n_rings) + 0.5) / n_rings)
    phi = 2 * np.pi * (np.arange(n_angles) + 0.5) / n_angles
    u = (rho[:, None] * np.cos(phi)[None]).ravel()  # (K,)
    v = (rho[:, None] * np.sin(phi)[None]).ravel()
    eps = 1e-2 * radius_m

    def surface(du: float, dv: float) -> NDArray[np.float64]:
        uu, vv = u + du, v + dv  # (K,)
        height = -0.5 * (shape[:, 0, 0, None] * uu**2 + 2 * shape[:, 0, 1, None] * uu * vv
                         + shape[:, 1, 1, None] * vv**2)  # (N, K)
        return (centres[:, None] + uu[None, :, None] * e1[:, None] + vv[None, :, None] * e2[:, None]
                + height[..., None] * n[:, None])  # (N, K, 3)

    x = camera.project(surface(0.0, 0.0))  # (N, K, 2)
    ju = (camera.project(surface(eps, 0.0)) - camera.project(surface(-eps, 0.0))) / (2 * eps)
    jv = (camera.project(surface(0.0, eps)) - camera.project(surface(0.0, -eps))) / (2 * eps)
    weight = np.abs(ju[..., 0] * jv[..., 1] - ju[..., 1] * jv[..., 0])  # (N, K)
    centroid = np.sum(weight[..., None] * x, axis=1) / np.sum(weight, axis=1)[:, None]
    return centroid - camera.project(centres)
