"""Measuring results against ground truth: tracks (3D), detections (2D), selected edges; reports and plots."""
