"""Bodies of synthetic captures: relief measured on the surface, mesh sequences and the anny
body model, with ground-truth centres checked against the rendered holes."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from spinemocap.cli.main import app
from spinemocap.errors import UsageError
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.synth import make_capture
from spinemocap.synth.body import BackSurface, BodyShape, SpinePose, TorsoMesh
from spinemocap.synth.relief import BackRelief
from spinemocap.synth.tape import rest_pose
from spinemocap.synth.verify import hole_offsets_px

ROOT = Path(__file__).resolve().parents[1]
# anny's model build (~0.8 GB, minutes the first time) and warp's kernels stay in the work tree
os.environ.setdefault("ANNY_CACHE_DIR", str(ROOT / ".cache" / "anny"))
os.environ.setdefault("WARP_CACHE_PATH", str(ROOT / ".cache" / "warp"))
# anny imports torch's triton, whose LLVM segfaults when loaded after Mesa's (llvmpipe) in one
# process: import it at collection, before any test creates an OpenGL context
if importlib.util.find_spec("anny") is not None:
    import anny  # noqa: F401

render = pytest.mark.render


def _straight_edge_depth_mm(surface: BackSurface, s: float) -> float:
    """Furrow depth on the cross-section at level ``s``: a ruler across the two most posterior
    points within 8–80 mm either side, minus the midline (measured on the surface points)."""
    a = np.linspace(-0.8, 0.8, 4001)
    pts = surface.points(np.full_like(a, s), a)
    frame = surface.frames(np.array([s]))[0]
    rel = (pts - surface.axis(np.array([s]))[0]) @ frame
    x, back = rel[:, 0], -rel[:, 1]
    left = np.flatnonzero((x < -0.008) & (x > -0.08))
    right = np.flatnonzero((x > 0.008) & (x < 0.08))
    il, ir = left[np.argmax(back[left])], right[np.argmax(back[right])]
    ruler = back[il] + (back[ir] - back[il]) * (0 - x[il]) / (x[ir] - x[il])
    return 1000.0 * float(ruler - np.interp(0.0, x, back))


@pytest.mark.parametrize("furrow_mm", [3.0, 7.0, 12.0])
def test_furrow_depth_on_the_surface_is_the_option(furrow_mm: float) -> None:
    shape = BodyShape.from_seed(2, relief=BackRelief.typical(furrow_mm))
    rest = BackSurface(shape, rest_pose(shape))
    levels = np.linspace(0.05, 0.95, 19)
    depths = np.array([_straight_edge_depth_mm(rest, s) for s in levels])
    assert depths.max() == pytest.approx(furrow_mm, abs=0.3)
    thorax, lumbar = depths[(levels > 0.6) & (levels < 0.85)], depths[(levels > 0.15) & (levels < 0.35)]
    assert thorax.mean() > lumbar.mean() + 0.1 * furrow_mm
    extended = BackSurface(shape, SpinePose((0, 0, shape.base_height_m), (0, 0, 0), -0.3, 0.0, 0.0))
    assert _straight_edge_depth_mm(extended, 0.75) > _straight_edge_depth_mm(rest, 0.75) + 0.1 * furrow_mm


def test_smooth_torso_has_no_furrow_and_builds_order_widths() -> None:
    smooth = BodyShape.from_seed(2)
    assert abs(_straight_edge_depth_mm(BackSurface(smooth, rest_pose(smooth)), 0.7)) < 0.3
    widths = [BodyShape.from_seed(2, build=b).half_width(np.array([0.5]))[0] for b in ("slim", "average", "obese")]
    assert widths[0] < widths[1] < widths[2]


def test_scapulae_move_with_the_arms_and_folds_appear_in_lateral_bend() -> None:
    shape = BodyShape.from_seed(1, relief=BackRelief.typical())
    still = BackSurface(shape, rest_pose(shape))
    raised = BackSurface(shape, SpinePose((0, 0, shape.base_height_m), (0, 0, 0), 0, 0, 0, arm_raise_rad=1.2))
    s, a = np.full(50, 0.82), np.linspace(0.3, 0.9, 50)
    assert np.abs(still.points(s, a) - raised.points(s, a)).max() > 0.002
    bent = BackSurface(shape, SpinePose((0, 0, shape.base_height_m), (0, 0, 0), 0, np.deg2rad(15), 0))
    flat = BodyShape.from_seed(1, relief=BackRelief(furrow_mm=7.0))
    bent_flat = BackSurface(flat, SpinePose((0, 0, shape.base_height_m), (0, 0, 0), 0, np.deg2rad(15), 0))
    s, a = np.linspace(0.2, 0.4, 400), np.full(400, 0.75)  # the subject's right flank (concave)
    ripple = np.linalg.norm(bent.points(s, a) - bent_flat.points(s, a), axis=1)
    assert np.ptp(ripple) > 0.001


def _cylinder_sequence(n_frames: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A 1.7 m standing 'body' from the procedural torso (so its back chart spans 0.6 m)."""
    base = BodyShape.from_seed(0)
    tall = BodyShape(length_m=1.7, base_height_m=0.0, half_width_m=base.half_width_m,
                     half_depth_m=base.half_depth_m, boxiness=base.boxiness, lordosis_rad=0.2)
    mesh = TorsoMesh.build(120, 90)
    frames = []
    for f in range(n_frames):
        pose = SpinePose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.04 * f, 0.03 * f, 0.0)
        frames.append(mesh.evaluate(BackSurface(tall, pose))[0])
    return np.stack(frames), mesh.faces


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


@render
def test_mesh_sequence_round_trip(tmp_path: Path) -> None:
    vertices, faces = _cylinder_sequence(2)
    npz = tmp_path / "seq.npz"
    np.savez(npz, vertices=vertices, faces=faces)
    objs = tmp_path / "objs"
    objs.mkdir()
    for f in range(2):
        _write_obj(objs / f"frame_{f:03d}.obj", vertices[f], faces)
    a = make_capture(tmp_path / "a", n_frames=2, seed=1, noise=False, mesh_sequence=npz)
    b = make_capture(tmp_path / "b", n_frames=2, seed=1, noise=False, mesh_sequence=objs)
    gt_a, gt_b = load_ground_truth(a.session_dir), load_ground_truth(b.session_dir)
    np.testing.assert_allclose(gt_a.dots_m, gt_b.dots_m, atol=1e-6)  # OBJ text keeps 1 µm
    assert gt_a.meta.capture["body"] == "mesh-sequence"
    # the dots move with the mesh and lie on it (Loop refinement moves the surface < 1 mm here)
    assert np.linalg.norm(gt_a.dots_m[1] - gt_a.dots_m[0], axis=1).min() > 0.003
    for f in range(2):
        nearest = np.argmin(np.linalg.norm(vertices[f][None] - gt_a.dots_m[f][:, None], axis=2), axis=1)
        assert np.linalg.norm(gt_a.dots_m[f] - vertices[f][nearest], axis=1).max() < 0.02
    offsets = hole_offsets_px(a.session_dir)
    assert len(offsets) >= 2 * 22 * 3
    assert np.median(offsets) < 0.15


def test_mesh_sequence_errors(tmp_path: Path) -> None:
    vertices, faces = _cylinder_sequence(1)
    np.savez(tmp_path / "bad.npz", verts=vertices, faces=faces)
    with pytest.raises(UsageError, match="'vertices'"):
        make_capture(tmp_path / "x", n_frames=1, mesh_sequence=tmp_path / "bad.npz")
    np.savez(tmp_path / "short.npz", vertices=vertices, faces=faces)
    with pytest.raises(UsageError, match="1 mesh frames, 3 requested"):
        make_capture(tmp_path / "y", n_frames=3, mesh_sequence=tmp_path / "short.npz")
    with pytest.raises(UsageError, match="furrow"):
        make_capture(tmp_path / "z", n_frames=1, body="anny", furrow_mm=5.0)


@render
def test_relief_body_holes_land_and_cli_options(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["synth", str(tmp_path / "s"), "--frames", "2", "--furrow-mm", "9",
                                      "--body-build", "slim", "--quiet", "--no-noise"])
    assert result.exit_code == 0, result.output
    gt = load_ground_truth(tmp_path / "s")
    assert gt.meta.capture["furrow_mm"] == 9.0 and gt.meta.capture["body_build"] == "slim"
    assert np.median(hole_offsets_px(tmp_path / "s")) < 0.1
    bad = CliRunner().invoke(app, ["synth", str(tmp_path / "t"), "--body", "smplx", "--quiet"])
    assert bad.exit_code != 0 and "choose one of: procedural, anny" in str(bad.exception)


anny_missing = pytest.mark.skipif(
    importlib.util.find_spec("anny") is None,
    reason="the anny body model is not installed (pip install 'spinemocap[body]')")


@render
@pytest.mark.slow
@anny_missing
def test_anny_back_holes_land_and_furrow_is_real(tmp_path: Path) -> None:
    from spinemocap.synth.anny_body import AnnyBody

    info = make_capture(tmp_path / "anny", n_frames=2, seed=0, noise=False, body="anny", motion="hip-circles")
    gt = load_ground_truth(info.session_dir)
    assert gt.meta.capture["body"] == "anny"
    offsets = hole_offsets_px(info.session_dir)
    assert len(offsets) >= 2 * 22 * 3
    assert np.median(offsets) < 0.15
    # the model's own furrow, measured on the refined rest mesh: 3–12 mm on real backs
    body = AnnyBody.create(seed=0)
    rest = body.rest_surface()
    axis = body._mesh.axis
    depths = []
    for s in np.linspace(0.5, 0.8, 7):  # the thorax
        a = np.linspace(-0.9, 0.9, 1801)
        p = rest.points(np.full_like(a, s), a)
        x, back = p[:, 0] - axis.x0_m, -(p[:, 1] - axis.y0_m)
        left = np.flatnonzero((x < -0.008) & (x > -0.05))  # crests within the paraspinals
        right = np.flatnonzero((x > 0.008) & (x < 0.05))
        il, ir = left[np.argmax(back[left])], right[np.argmax(back[right])]
        ruler = back[il] + (back[ir] - back[il]) * (0 - x[il]) / (x[ir] - x[il])
        depths.append(1000 * (ruler - np.interp(0.0, x, back)))
    print("anny thoracic furrow depth (mm) at s = 0.5..0.8:", np.round(depths, 1))
    assert 3.0 <= np.median(depths) and max(depths) <= 12.5, depths
