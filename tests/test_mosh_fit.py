"""The MoSh-style fit with real body models: a tiny SMPL-format model the test writes, and anny on a
rendered capture (docs/comparisons.md#mosh-style-fit-with-a-body-model)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from spinemocap.cli.main import run
from spinemocap.compare.markers import (
    MARKER_NAMES,
    MarkerTrajectories,
    place_markers,
    read_marker_csv,
)
from spinemocap.errors import InputError, PluginError, UsageError

torch_missing = pytest.mark.skipif(importlib.util.find_spec("torch") is None, reason="torch is not installed")
smplx_missing = pytest.mark.skipif(importlib.util.find_spec("smplx") is None,
                                   reason="smplx is not installed (pip install 'spinemocap[smplx]')")
anny_missing = pytest.mark.skipif(importlib.util.find_spec("anny") is None,
                                  reason="the anny body model is not installed (pip install 'spinemocap[body]')")

SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
# SMPL's 24 joints inside a blob (x left, y up, z front): hips, spine, neck, collars, shoulders, elbows, …
SMPL_JOINTS = np.array([
    [0.0, -0.28, 0.0], [0.09, -0.30, 0.0], [-0.09, -0.30, 0.0], [0.0, -0.18, 0.0], [0.06, -0.38, 0.0],
    [-0.06, -0.38, 0.0], [0.0, -0.05, 0.0], [0.05, -0.41, 0.0], [-0.05, -0.41, 0.0], [0.0, 0.08, 0.0],
    [0.05, -0.43, 0.0], [-0.05, -0.43, 0.0], [0.0, 0.25, 0.0], [0.06, 0.22, 0.0], [-0.06, 0.22, 0.0],
    [0.0, 0.36, 0.0], [0.15, 0.20, 0.0], [-0.15, 0.20, 0.0], [0.21, 0.10, 0.0], [-0.21, 0.10, 0.0],
    [0.24, 0.0, 0.0], [-0.24, 0.0, 0.0], [0.25, -0.02, 0.0], [-0.25, -0.02, 0.0]])


def _blob(n_lat: int = 28, n_lon: int = 36) -> tuple[np.ndarray, np.ndarray]:
    """A closed ellipsoid (semi-axes 0.30, 0.45, 0.13 m): vertices (V, 3), faces (F, 3)."""
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    la, lo = np.meshgrid(lat, lon, indexing="ij")
    ring = np.stack([0.30 * np.sin(la) * np.cos(lo), 0.45 * np.cos(la), 0.13 * np.sin(la) * np.sin(lo)], -1)
    v = np.concatenate([[[0.0, 0.45, 0.0]], ring.reshape(-1, 3), [[0.0, -0.45, 0.0]]])
    idx = 1 + np.arange(len(lat) * n_lon).reshape(len(lat), n_lon)
    nxt = np.roll(idx, -1, axis=1)
    faces = [np.stack([np.zeros(n_lon, int), nxt[0], idx[0]], 1)]
    for i in range(len(lat) - 1):
        faces += [np.stack([idx[i], nxt[i], idx[i + 1]], 1), np.stack([nxt[i], nxt[i + 1], idx[i + 1]], 1)]
    faces.append(np.stack([np.full(n_lon, len(v) - 1), idx[-1], nxt[-1]], 1))
    return v, np.concatenate(faces)


def write_tiny_smpl(folder: Path) -> Path:
    """A SMPL-format model file (the .npz keys of SMPL) with a blob body: nothing licensed."""
    rng = np.random.default_rng(7)
    v, f = _blob()
    n = len(v)
    # J_regressor: each joint a convex mix of the two vertices nearest to it left and right, so J @ v = joint
    regressor = np.zeros((24, n))
    for j, p in enumerate(SMPL_JOINTS):
        d = np.linalg.norm(v - p, axis=1)
        near = np.argsort(d)[:8]
        w, *_ = np.linalg.lstsq(np.vstack([v[near].T, np.ones(8)]), np.append(p, 1.0), rcond=None)
        regressor[j, near] = w
    dist2 = ((v[:, None] - SMPL_JOINTS[None]) ** 2).sum(-1)
    weights = np.exp(-dist2 / (2 * 0.06**2))
    weights /= weights.sum(1, keepdims=True)
    shapedirs = np.zeros((n, 3, 10))
    shapedirs[:, 1, 0] = 0.05 * v[:, 1]            # taller
    shapedirs[:, 0, 1] = 0.05 * v[:, 0]            # wider
    shapedirs[:, 2, 2] = 0.05 * v[:, 2]            # deeper
    shapedirs[:, :, 3:] = 0.003 * rng.normal(size=(n, 3, 7))
    posedirs = 0.0005 * rng.normal(size=(n, 3, 207))
    kintree = np.stack([np.array(SMPL_PARENTS) % 2**32, np.arange(24)]).astype(np.int64)
    path = folder / "SMPL_NEUTRAL.npz"
    np.savez(path, v_template=v, shapedirs=shapedirs, posedirs=posedirs, J_regressor=regressor, weights=weights,
             kintree_table=kintree, f=f.astype(np.int64))
    return path


@torch_missing
@smplx_missing
def test_smplx_body_model_fits_markers_and_carries_the_tape(tmp_path: Path) -> None:
    import torch

    from spinemocap.compare.body_model import load_body_model
    from spinemocap.compare.mosh_fit import format_mosh, mosh_experiment
    from spinemocap.synth.body import rotvec_to_matrix

    write_tiny_smpl(tmp_path)
    with pytest.raises(UsageError, match="model-path"):
        load_body_model("smplx")
    model = load_body_model("smplx", model_path=tmp_path)
    assert model.pose_names[0] == "spine1" and len(model.shape_names) == 10
    placement = place_markers(model)
    assert placement.names == MARKER_NAMES
    # the subject: a shape and three poses of the same model, moved in the world; the tape on its back
    betas = torch.tensor([0.8, -0.6, 0.5, 0, 0, 0, 0, 0, 0, 0], dtype=torch.float64)
    pose = torch.zeros((3, len(model.pose_names), 3), dtype=torch.float64)
    pose[1, 0, 0], pose[2, 0, 0], pose[2, 1, 0] = 0.15, 0.25, 0.2        # flexion of spine1/spine2
    pose[:, 6, 2], pose[:, 7, 2] = -0.5, 0.5                              # shoulders: arms down a little
    with torch.no_grad():
        truth_v = model.vertices(betas, pose).numpy()
    turn = rotvec_to_matrix(np.array([0.0, 0.4, 0.0]))
    truth_v = truth_v @ turn.T + np.array([0.5, 1.1, -0.2])
    centroids = truth_v[0][model.faces].mean(axis=1) - truth_v[0].mean(axis=0)
    back = np.flatnonzero(centroids @ (turn @ np.array([0.0, 0.0, -1.0])) > 0.1)  # SMPL's back is −z
    faces = np.asarray(model.faces)[back[:: max(1, len(back) // 20)][:20]]
    dots = truth_v[:, faces].mean(axis=2)  # (T, 20, 3) face centroids on the back
    rng = np.random.default_rng(0)
    observed = placement.positions(truth_v) + rng.normal(0, 0.0005, (3, len(MARKER_NAMES), 3))
    markers = MarkerTrajectories(np.arange(3), MARKER_NAMES, observed, "the test's subject + 0.5 mm noise")
    result = mosh_experiment(model, markers, dots, adam_iterations=150, lbfgs_iterations=40)
    assert np.all(np.isfinite(result.errors_mm))
    assert np.mean(result.fit.marker_rms_mm) < 2.0, result.fit.marker_rms_mm
    assert result.overall.mean_mm < 6.0, result.overall
    lines = format_mosh(result)
    assert "marker RMS" in lines[1] and "median" in lines[2]
    d = result.to_dict()
    assert d["body_model"] == "smplx" and len(d["markers"]) == 21 and np.isfinite(d["p95_mm"])


@smplx_missing
def test_smplx_model_file_errors(tmp_path: Path) -> None:
    from spinemocap.compare.body_model import load_body_model

    with pytest.raises(InputError, match="no SMPL-family model file"):
        load_body_model("smplx", model_path=tmp_path)
    np.savez(tmp_path / "SMPL_NEUTRAL.npz", v_template=np.zeros((3, 3)))
    with pytest.raises(InputError, match="missing shapedirs"):
        load_body_model("smplx", model_path=tmp_path)
    with pytest.raises(PluginError, match="unknown body model 'smpl'; choose one of: anny, smplx"):
        load_body_model("smpl")


def test_marker_csv(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    lines = ["frame,marker,x,y,z", "# a comment"]
    lines += [f"{f},{n},{i},{2 * i},{f}" for f in (3, 5) for i, n in enumerate(MARKER_NAMES[:7])]
    path.write_text("\n".join(lines[:-1]) + "\n")  # frame 5 lacks the 7th marker
    m = read_marker_csv(path, unit="mm")
    assert m.names == MARKER_NAMES[:7] and list(m.frames) == [3, 5]
    assert m.positions_m[0, 2].tolist() == pytest.approx([0.002, 0.004, 0.003])
    assert np.isnan(m.positions_m[1, 6]).all()
    path.write_text("0,C7,1,2,3\n0,XYZ,1,2,3\n")
    with pytest.raises(InputError, match="unknown markers XYZ"):
        read_marker_csv(path)
    path.write_text("0,C7,1,2\n")
    with pytest.raises(InputError, match="expected frame,marker,x,y,z"):
        read_marker_csv(path)


def test_compare_mosh_usage_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["compare", "mosh"]) == 2
    assert "give --truth SESSION" in capsys.readouterr().err
    assert run(["compare", "mosh", "--truth", str(tmp_path), "--body-model", "smplx"]) == 2
    assert "--model-path" in capsys.readouterr().err


@pytest.mark.render
@pytest.mark.slow
@anny_missing
def test_compare_mosh_with_anny_on_a_rendered_capture(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from spinemocap.synth import make_capture

    make_capture(tmp_path / "cap", n_frames=2, rate_hz=2, n_cams=2, seed=0, noise=False, body="anny",
                 motion="forward-bend")
    out = tmp_path / "mosh.json"
    assert run(["compare", "mosh", "--truth", str(tmp_path / "cap"), "--frames", "2", "--adam-iterations", "40",
                "--lbfgs-iterations", "15", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "body model anny, 21 markers" in text and "marker RMS" in text
    d = json.loads(out.read_text())
    assert d["marker_rms_mm"] < 5.0, d["marker_rms_per_frame_mm"]
    assert np.isfinite(d["mean_mm"]) and np.isfinite(d["p95_mm"]) and d["mean_mm"] < 10.0
    assert d["frames"] == [0, 1] and d["compared_with"] == "true dots"


@pytest.mark.render
@pytest.mark.slow
@anny_missing
def test_benchmark_paper_realistic_section(tmp_path: Path) -> None:
    """The realistic-body part of ``benchmark paper``: planes and the anny MoSh fit on an anny capture
    (2 cameras, reused by the benchmark as one with the same preset, seed, motion, frames and rate)."""
    from spinemocap.compare.paper_realistic import (
        BEGIN,
        END,
        SECTION,
        markdown_realistic,
        run_realistic,
    )
    from spinemocap.compare.tables import write_docs_section
    from spinemocap.synth import make_capture

    make_capture(tmp_path / "anny-forward-bend", n_frames=2, rate_hz=2, n_cams=2, seed=0, noise=False, body="anny",
                 occluders="none", motion="forward-bend")
    runs = run_realistic(tmp_path, n_frames=2, rate_hz=2, motions=("forward-bend",), track=False, mosh_frames=2,
                         adam_iterations=20, lbfgs_iterations=5)
    (real,) = runs
    assert real.timings_s["render"] == 0.0  # reused
    assert len(real.mosh) == 2 and len(real.planes) == 6 and real.ours is None
    assert all(np.isfinite(m.overall.mean_mm) and np.isfinite(m.fit.marker_rms_mm).all() for m in real.mosh)
    assert all(np.isfinite(p.hausdorff_mm).all() for p in real.planes)
    assert "soft-tissue" in real.mosh[1].markers_source
    docs = tmp_path / "benchmarks.md"
    docs.write_text("# Benchmarks\n\nkeep me\n")
    body = markdown_realistic(runs)
    write_docs_section(docs, body, begin=BEGIN, end=END, heading=SECTION)
    text = docs.read_text()
    assert "keep me" in text and SECTION in text
    section = text[text.index(BEGIN) + len(BEGIN): text.index(END)]
    assert "| 24.75 studio |" in section and "| 37.67 |" in section and "tracking skipped" in section
    assert json.dumps(real.to_dict(), allow_nan=True)


def test_benchmark_paper_realistic_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["benchmark", "paper", "--realistic-motions", "moonwalk"]) == 2
    assert "unknown motions moonwalk" in capsys.readouterr().err
