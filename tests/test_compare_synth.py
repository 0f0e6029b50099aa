"""Comparisons on the synthetic generator's own meshes and ground truth, and the CLI commands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spinemocap.cli.main import run
from spinemocap.compare.mesh_compare import compare_with_mesh
from spinemocap.compare.mesh_file import MeshSequence, mesh_from_ground_truth, read_mesh_sequence
from spinemocap.compare.tables import BEGIN, END, write_docs_section
from spinemocap.io.calibration import read_calibration
from spinemocap.io.ground_truth import load_ground_truth
from spinemocap.io.layout_file import resolve_layout
from spinemocap.io.track import FrameRecord, Track, make_meta, write_track
from spinemocap.layout import kinesio_layout
from spinemocap.synth.body import BackSurface, BodyShape, TorsoMesh
from spinemocap.synth.motion import motion_poses
from spinemocap.synth.tape import TapeModel
from spinemocap.types import DotStatus

N_FRAMES = 8
SHIFT_M = np.array([0.002, 0.0, 0.0])


def test_generator_surface_carries_its_dots_without_rendering() -> None:
    """The torso mesh of the `small` preset (100 × 120) and a fast serve: the mesh-implied dots
    stay within 0.1 mm of the generator's hole centres over 40 frames, from any reference frame."""
    shape = BodyShape.from_seed(4)
    mesh = TorsoMesh.build(100, 120)
    tape = TapeModel.build(shape, kinesio_layout(), start_m=0.17, step_mm=6.0)
    poses = motion_poses("serve", np.arange(0, 40, 2) / 100.0, shape, seed=4)
    surfaces = [BackSurface(shape, p) for p in poses]
    verts = np.stack([mesh.evaluate(s)[0] for s in surfaces])
    dots = np.stack([tape.holes(s)[0] for s in surfaces])
    seq = MeshSequence(verts, mesh.faces.astype(np.int64), np.arange(len(poses)))
    for ref in (0, 11):
        c = compare_with_mesh(seq, seq.frames, dots, tuple(kinesio_layout().labels), reference_frame=ref)
        assert c.distances_mm.max() <= 0.1
        assert c.registration.height_m == pytest.approx(np.full(22, 0.5e-3), abs=0.1e-3)  # tape thickness


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from spinemocap.synth import make_capture

    root = tmp_path_factory.mktemp("compare") / "none"
    make_capture(root, preset="small", n_frames=N_FRAMES, occluders="none", motion="hip-circles", seed=0)
    return root


def fake_track(session: Path, path: Path, shift_from: int = 4) -> Path:
    """A track equal to the ground truth, shifted by SHIFT_M on frames ≥ shift_from."""
    gt = load_ground_truth(session)
    layout = resolve_layout(str(gt.directory / gt.meta.layout_file))
    positions = np.array(gt.dots_m, dtype=float)
    positions[shift_from:] += SHIFT_M
    t, d = positions.shape[:2]
    meta = make_meta(session=session, rate_hz=gt.rate_hz, up_axis="z", layout=layout,
                     rig=read_calibration(session / "calibration.toml"), config={},
                     frames=[FrameRecord(frame=i, state="ok") for i in range(t)])
    track = Track(meta=meta, frames=np.arange(t), positions_m=positions,
                  status=np.full((t, d), DotStatus.MEASURED, np.int8), n_cams=np.full((t, d), 4, np.int16),
                  residual_px=np.zeros((t, d)), residual_mm=np.zeros((t, d)))
    return write_track(path, track)


@pytest.mark.render
def test_generator_mesh_agrees_with_its_ground_truth(capture: Path) -> None:
    gt = load_ground_truth(capture)
    mesh = read_mesh_sequence(capture)
    for ref in (0, N_FRAMES - 1):
        c = compare_with_mesh(mesh, np.arange(gt.n_frames), gt.dots_m, gt.labels, reference_frame=ref)
        assert c.distances_mm.max() <= 0.1


@pytest.mark.render
def test_cli_compare_recovers_a_known_offset(capture: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                             ) -> None:
    track = fake_track(capture, tmp_path / "track.npz")
    out_json, out_npz = tmp_path / "c.json", tmp_path / "c.npz"
    code = run(["compare", str(track), "--mesh", str(capture), "--truth", str(capture), "--register-from", "truth",
                "--reference-frame", "0", "--planes", "1", "--planes", "3", "--json", str(out_json),
                "--out", str(out_npz)])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "tracked ↔ mesh-implied dots" in text and "plane baselines" in text
    report = json.loads(out_json.read_text())
    shift_mm = SHIFT_M * 1000
    assert report["mesh"]["overall"]["max_mm"] == pytest.approx(np.linalg.norm(shift_mm), abs=0.1)
    assert report["mesh"]["overall"]["mean_mm"] == pytest.approx(np.linalg.norm(shift_mm) / 2, abs=0.05)
    np.testing.assert_allclose(report["mesh"]["mean_difference_mm"], shift_mm / 2, atol=0.05)
    assert report["track_vs_truth"]["overall"]["mean_mm"] == pytest.approx(np.linalg.norm(shift_mm) / 2, abs=1e-6)
    assert [p["planes"] for p in report["planes"]] == [1, 3]
    assert report["judged_dots"] == "ground truth"
    with np.load(out_npz) as data:
        dist = data["distances_mm"]
    assert dist[:4].max() < 0.1 and dist[4:] == pytest.approx(np.full((4, 22), 2.0), abs=0.1)

    # The same meshes as a user's .npz in millimetres with explicit frame numbers: same answer.
    gt = load_ground_truth(capture)
    npz = tmp_path / "meshes.npz"
    np.savez(npz, vertices=np.asarray(gt.mesh_vertices_m, dtype=float) * 1000, faces=gt.mesh_faces,
             units=np.array("mm"), frames=np.arange(N_FRAMES))
    code = run(["compare", str(track), "--mesh", str(npz), "--truth", str(capture), "--register-from", "truth",
                "--reference-frame", "0", "--json", str(out_json)])
    assert code == 0
    again = json.loads(out_json.read_text())
    assert again["mesh"]["overall"]["mean_mm"] == pytest.approx(report["mesh"]["overall"]["mean_mm"], abs=1e-3)

    # Registered from the track itself on frame 5 (shifted): frames before 4 now differ by −shift.
    code = run(["compare", str(track), "--mesh", str(capture), "--reference-frame", "5", "--json", str(out_json)])
    assert code == 0
    own = json.loads(out_json.read_text())["mesh"]
    assert own["excluding_reference_frames"]["max_mm"] == pytest.approx(2.0, abs=0.1)
    np.testing.assert_allclose(own["mean_difference_mm"], -shift_mm / 2, atol=0.05)


@pytest.mark.render
def test_cli_compare_annotated_points_and_errors(capture: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    track = fake_track(capture, tmp_path / "track.npz", shift_from=N_FRAMES)  # no shift
    gt = load_ground_truth(capture)
    csv = tmp_path / "points.csv"
    csv.write_text("label,x,y,z\n" + "".join(f"{lab},{x:.6f},{y:.6f},{z:.6f}\n" for lab, (x, y, z)
                                            in zip(gt.labels, gt.dots_m[2] * 1000, strict=True)))
    code = run(["compare", str(track), "--mesh", str(capture), "--register-from", str(csv), "--points-unit", "mm",
                "--reference-frame", "2", "--planes", "2", "--keypoints", "dots"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "annotated points, frame 2" in text
    bad = tmp_path / "bad.npz"
    np.savez(bad, vertices=np.zeros((2, 3, 3)))
    assert run(["compare", str(track), "--mesh", str(bad)]) == 3
    assert "missing array 'faces'" in capsys.readouterr().err
    assert run(["compare", str(track)]) == 2
    assert run(["compare", str(track), "--planes", "4"]) == 2
    csv.write_text("R01L,1,2\n")
    assert run(["compare", str(track), "--mesh", str(capture), "--register-from", str(csv),
                "--reference-frame", "0"]) == 3
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, vertices=np.array([object()], dtype=object), faces=np.zeros((1, 3), int))
    assert run(["compare", str(track), "--mesh", str(pickled)]) == 3
    smpl = tmp_path / "smpl.npz"
    np.savez(smpl, poses=np.zeros((2, 72)), trans=np.zeros((2, 3)))
    assert run(["compare", str(track), "--mesh", str(smpl)]) == 3
    assert "--body-model" in capsys.readouterr().err


@pytest.mark.render
def test_benchmark_paper_without_tracking_writes_tables_and_plots(capture: Path, tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]) -> None:
    docs = tmp_path / "docs" / "benchmarks.md"
    docs.parent.mkdir()
    docs.write_text("# Benchmarks\n\n## other\n\nkeep me\n")
    work = capture.parent  # the fixture capture is reused: same preset, seed, motion, frames
    code = run(["benchmark", "paper", "--work", str(work), "--frames", str(N_FRAMES), "--occlusion", "none",
                "--no-track", "--no-realistic", "--docs", str(docs)])
    printed = capsys.readouterr().out
    assert code == 0, printed
    text = docs.read_text()
    assert "keep me" in text and BEGIN in text and END in text
    section = text[text.index(BEGIN) + len(BEGIN): text.index(END)].strip()
    assert section in printed  # the docs hold exactly what the command printed
    assert "| 37.67 |" in section and "n/a" in section and "tracking skipped" in section
    assert (docs.parent / "img" / "paper_error_over_time.png").stat().st_size > 1000
    assert (docs.parent / "img" / "paper_error_by_visibility.png").stat().st_size > 1000
    results = json.loads((work / "paper_results.json").read_text())
    assert results["mesh_self_check_max_mm"] <= 0.1
    assert results["occlusion"][0]["render_s"] == 0.0  # reused
    assert [(p["planes"], p["bounded"]) for p in results["planes"]] == [(1, True), (2, True), (3, True), (1, False),
                                                                        (2, False), (3, False)]
    write_docs_section(docs, "second body\n")
    again = docs.read_text()
    assert again.count(BEGIN) == 1 and "second body" in again and "keep me" in again


def test_mesh_sequence_validation(tmp_path: Path) -> None:
    from spinemocap.errors import InputError

    with pytest.raises(ValueError, match="face indices"):
        MeshSequence(np.zeros((1, 3, 3)), np.array([[0, 1, 3]]), np.array([0]))
    path = tmp_path / "m.npz"
    np.savez(path, vertices=np.zeros((2, 3, 3)), faces=np.array([[0, 1, 2]]), frames=np.array([3, 1]))
    with pytest.raises(InputError, match="strictly increasing"):
        read_mesh_sequence(path)
    np.savez(path, vertices=np.zeros((2, 3, 3)), faces=np.array([[0, 1, 2]]), units=np.array("inch"))
    with pytest.raises(InputError, match="units"):
        read_mesh_sequence(path)
    np.savez(path, vertices=np.full((2, 3, 3), np.nan), faces=np.array([[0, 1, 2]]))
    with pytest.raises(InputError, match="NaN"):
        read_mesh_sequence(path)
    seq = MeshSequence(np.zeros((3, 3, 3)), np.array([[0, 1, 2]]), np.array([2, 4, 6]))
    assert list(seq.rows_of(np.array([1, 2, 4, 5, 6, 7]))) == [-1, 0, 1, -1, 2, -1]
    with pytest.raises(InputError, match="no mesh for frame 5"):
        seq.row(5)


@pytest.mark.render
@pytest.mark.slow
def test_benchmark_with_tracking_reports_ours_or_why_not(capture: Path) -> None:
    """With the pipeline available 'ours' is an evaluation; without, a reason (never a made-up number)."""
    from spinemocap.compare.paper import run_paper_benchmark

    results = run_paper_benchmark(capture.parent, n_frames=N_FRAMES, occlusion=("none",), track=True)
    run_ = results.occlusion[0]
    assert (run_.ours is None) == bool(run_.ours_unavailable)
    if run_.ours is not None:
        assert run_.ours.overall.n > 0
    mesh = mesh_from_ground_truth(capture)
    assert mesh.n_frames == N_FRAMES
