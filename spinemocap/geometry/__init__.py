"""Cameras, rigs, distortion and triangulation (metres, one world frame)."""

from spinemocap.geometry.camera import Camera, Rig
from spinemocap.geometry.surface import tangent_basis
from spinemocap.geometry.triangulate import reprojection_error_px, triangulate_dlt

__all__ = ["Camera", "Rig", "reprojection_error_px", "tangent_basis", "triangulate_dlt"]
