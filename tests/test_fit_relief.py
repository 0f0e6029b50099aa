"""Measurement-first fitting on a back with relief (issue 15; docs/model_fitting.md#measured-dots).

A rendered back with a 9 mm spinal furrow: the flat-tape shape priors of MRF2 pushed the furrow's
centre dots outward and the side dots inward by 1.3–2.5 mm (per-dot mean over frames, dots seen
by ≥ 4 cameras). With the measured dots' relief as the priors' target the mean signed error
along the surface normal must stay within 0.1 mm and no dot keep a systematic offset of the old
size, with every label right.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spinemocap.config import resolve_config
from spinemocap.evaluation.tracks import evaluate_track
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.synth import make_capture
from spinemocap.tracking import run_track


def _signed_normal_errors(tmp_path: Path, mrf: str, n_frames: int) -> tuple[np.ndarray, np.ndarray, float]:
    session = tmp_path / "furrow"
    if not (session / "ground_truth").is_dir():
        make_capture(session, n_frames=n_frames, seed=5, furrow_mm=9.0)
    config = resolve_config({"frames": {"start": 0, "stop": n_frames}, "mrf": mrf})
    track = run_track(session, tmp_path / f"{mrf}.npz", config)
    gt = load_ground_truth(session)
    f = track.frames
    err_mm = (track.positions_m - gt.dots_m[f]) * 1000.0  # (F, D, 3)
    signed = np.sum(err_mm * gt.normals[f], axis=-1)  # (F, D)
    many = (gt.visible[f].sum(axis=-1) >= 4) & np.isfinite(signed)
    return signed, many, evaluate_track(track, session).label_accuracy


@pytest.mark.slow
def test_relief_dots_seen_by_four_cameras_sit_on_the_skin(tmp_path: Path) -> None:
    signed, many, labels = _signed_normal_errors(tmp_path, "fast", 6)
    assert many.sum() >= 60
    assert abs(float(signed[many].mean())) <= 0.1
    # per dot (over frames): the flat prior left 1.3–2.5 mm on the furrow's dots; measured 0.27 mm mean
    per_dot = np.array([signed[many[:, d], d].mean() for d in range(signed.shape[1]) if many[:, d].any()])
    assert float(np.mean(np.abs(per_dot))) <= 0.5
    assert float(np.max(np.abs(per_dot))) <= 1.0
    assert labels == 1.0
