"""OpenSim export: the generated spine model, IK accuracy on known spine motion, user models, files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spinemocap.errors import ExportError, UsageError
from spinemocap.export.opensim.export import OpenSimExport, OpenSimOptions, export_opensim
from spinemocap.export.opensim.ik import IkSettings, intervertebral_angles, run_ik, status_weights
from spinemocap.export.opensim.model import coordinate_names, coupling_ratios, generate_spine_model
from spinemocap.export.opensim.spine_geometry import SpineGeometry, generated_geometry
from spinemocap.export.opensim.spine_levels import default_levels
from spinemocap.export.opensim.util import frame_in_ground, import_opensim, quiet_opensim
from spinemocap.export.tape_geometry import tape_shape
from spinemocap.layout import kinesio_layout
from spinemocap.synth.spine_motion import (
    SyntheticSpineTrial,
    lordotic_tape,
    synthetic_spine_trial,
)
from spinemocap.types import DotStatus, Trajectories

osim = pytest.importorskip("opensim")
import_opensim()  # drops OpenSim's default opensim.log file sink in the working directory

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / ".." / "shared" / "data" / "opensim"
CHRISTOPHY = MODELS / "christophy2012_skeletonOnly.osim"
POSE2SIM = MODELS / "p2s_Model_Pose2Sim_muscles_flex.osim"
LAYOUT = kinesio_layout(9)


@pytest.fixture(scope="module")
def trial() -> SyntheticSpineTrial:
    """60 frames at 100 Hz: 0.2 s still, then known motion; 1 mm noise, 5 % missing, 10 % inferred."""
    return synthetic_spine_trial(LAYOUT, n_frames=60, noise_mm=1.0, missing_fraction=0.05, inferred_fraction=0.1,
                                 static_s=0.2, amplitude_deg=(8.0, 4.0, 1.5), seed=4)


@pytest.fixture(scope="module")
def exported(trial: SyntheticSpineTrial, tmp_path_factory: pytest.TempPathFactory) -> OpenSimExport:
    out = tmp_path_factory.mktemp("opensim")
    return export_opensim(trial.trajectories, out, LAYOUT, OpenSimOptions(reference=(0, 20)))


def geometry() -> SpineGeometry:
    points = lordotic_tape(LAYOUT)
    shape = tape_shape(points, LAYOUT)
    return generated_geometry(shape, points, LAYOUT, default_levels(shape.length_m * 1000))


def test_generated_model_default_pose_is_the_reference_and_coordinates_are_the_angles(tmp_path: Path) -> None:
    geo = geometry()
    with quiet_opensim():
        model = generate_spine_model(geo, LAYOUT.labels, spine_dof="free")
        model.printToXML(str(tmp_path / "m.osim"))
        model = osim.Model(str(tmp_path / "m.osim"))  # what users get loads back
        state = model.initSystem()
        markers = model.getMarkerSet()
        placed = np.array([markers.get(i).getLocationInGround(state).to_numpy() for i in range(markers.getSize())])
        np.testing.assert_allclose(placed, lordotic_tape(LAYOUT), atol=1e-12)
        coords = model.getCoordinateSet()
        rng = np.random.default_rng(0)
        truth = np.deg2rad(rng.uniform(-10, 10, (len(geo.joint_names), 3)))
        for joint, values in zip(geo.joint_names, truth, strict=True):
            for name, value in zip(coordinate_names(joint), values, strict=True):
                coords.get(name).setValue(state, float(value), False)
        model.realizePosition(state)
        joints = model.getJointSet()
        parent = np.stack([frame_in_ground(joints.get(f"{j}_IVDjnt").getParentFrame(), state)[0]
                           for j in geo.joint_names])
        child = np.stack([frame_in_ground(joints.get(f"{j}_IVDjnt").getChildFrame(), state)[0]
                          for j in geo.joint_names])
    np.testing.assert_allclose(intervertebral_angles(parent, child), np.degrees(truth), atol=1e-9)
    assert coords.get("L5_S1_FE").getRangeMax() == pytest.approx(np.deg2rad(1.5 * 17))


def test_coupled_model_ties_lateral_bending_and_rotation_to_the_lowest_level() -> None:
    geo = geometry()
    ratios = coupling_ratios(geo)
    with quiet_opensim():
        model = generate_spine_model(geo, LAYOUT.labels, spine_dof="coupled")
        state = model.initSystem()
        coords = model.getCoordinateSet()
        coords.get("L5_S1_LB").setValue(state, 0.02, False)
        coords.get("L5_S1_AR").setValue(state, 0.01, False)
        model.assemble(state)
        assert coords.get("L3_L4_LB").getValue(state) == pytest.approx(0.02 * ratios["L3_L4"][0], abs=1e-6)
        assert coords.get("L3_L4_AR").getValue(state) == pytest.approx(0.01 * ratios["L3_L4"][1], abs=1e-6)
    assert model.getConstraintSet().getSize() == 2 * (len(geo.joint_names) - 1)


def test_ik_accuracy_on_known_spine_motion(trial: SyntheticSpineTrial, exported: OpenSimExport) -> None:
    """The targets: IK marker RMS ≤ 2 mm, per-level FE ≤ 1° RMS (1 mm noise, 5 % missing, 10 % inferred)."""
    result = exported.ik
    assert result.solved.all()
    assert result.rms_error_mm() <= 2.0
    assert result.joint_labels == trial.joint_labels
    error = result.angles_deg - trial.truth_angles_deg
    rms = np.sqrt(np.mean(error ** 2, axis=0))  # (J, 3)
    assert np.all(rms[:, 0] <= 1.0), rms[:, 0]
    assert np.all(rms[:, 1] <= 4.0) and np.all(rms[:, 2] <= 3.0), rms  # weakly determined: see docs/benchmarks.md
    summary = exported.summary
    assert 0.7 < summary["marker_noise_mm"] < 1.4  # σ estimated from the fit residual


def test_missing_markers_are_missing_not_zero(trial: SyntheticSpineTrial, exported: OpenSimExport) -> None:
    traj = trial.trajectories
    errors = exported.ik.marker_errors_m
    missing = traj.status == DotStatus.MISSING
    assert missing.any()
    assert np.isnan(errors[missing]).all()
    assert np.isfinite(errors[~missing]).all()
    assert np.all(errors[~missing] > 0)


def test_output_files(trial: SyntheticSpineTrial, exported: OpenSimExport) -> None:
    files = {p.name: p for p in exported.files}
    assert set(files) == {"spine_model.osim", "markers.trc", "ik_setup.xml", "ik.mot", "intervertebral_angles.mot",
                          "marker_errors.sto", "angles.png", "marker_errors.png", "ik_summary.json"}
    motion = osim.TimeSeriesTable(str(files["ik.mot"]))
    assert motion.getNumRows() == 60 and "L4_L5_FE" in list(motion.getColumnLabels())
    np.testing.assert_allclose(motion.getDependentColumn("L4_L5_FE").to_numpy(),
                               exported.ik.angles_deg[:, 1, 0], atol=1e-5)
    angles = osim.TimeSeriesTable(str(files["intervertebral_angles.mot"]))
    assert list(angles.getColumnLabels())[:3] == ["L5_S1_FE", "L5_S1_LB", "L5_S1_AR"]
    errors = osim.TimeSeriesTable(str(files["marker_errors.sto"]))
    assert list(errors.getColumnLabels()) == list(LAYOUT.labels)
    missing = trial.trajectories.status == DotStatus.MISSING
    assert np.isnan(errors.getMatrix().to_numpy()[missing]).all()
    for png in ("angles.png", "marker_errors.png"):
        assert files[png].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads(files["ik_summary.json"].read_text(encoding="utf-8"))
    assert summary["model"] == "generated" and summary["levels"] == ["S1", "L5", "L4", "L3", "L2", "L1"]
    assert summary["reference_frames"] == [0, 20] and summary["solved_frames"] == 60
    assert summary["marker_bodies"]["R01L"] == "sacrum" and summary["marker_bodies"]["R09R"] == "lumbar1"
    assert set(summary["regularisation"]) == {f"{j}_{m}" for j in trial.joint_labels for m in ("LB", "AR")}


def test_setup_xml_reruns_in_opensim_with_the_same_result(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    trial = synthetic_spine_trial(LAYOUT, n_frames=20, noise_mm=0.5, seed=2)
    result = export_opensim(trial.trajectories, tmp_path, LAYOUT, OpenSimOptions(plots=False, accuracy=1e-7))
    monkeypatch.chdir(tmp_path)
    with quiet_opensim():
        tool = osim.InverseKinematicsTool("ik_setup.xml")
        assert tool.getStartTime() == 0.0 and tool.getEndTime() == pytest.approx(0.19)
        assert tool.run()
    theirs = osim.TimeSeriesTable("ik_opensim.mot")
    ours = osim.TimeSeriesTable("ik.mot")
    assert theirs.getNumRows() == ours.getNumRows() == 20
    for name in ("L5_S1_FE", "L3_L4_LB", "L1_L2_AR", "sacrum_rz"):
        np.testing.assert_allclose(theirs.getDependentColumn(name).to_numpy(),
                                   ours.getDependentColumn(name).to_numpy(), atol=0.02)
    assert result.summary["regularisation"]


def test_status_weights_downweight_inferred_dots() -> None:
    trial = synthetic_spine_trial(LAYOUT, n_frames=10, noise_mm=0.0, seed=5)
    traj = trial.trajectories
    from spinemocap.export.axes import to_opensim

    markers = to_opensim(traj.positions_m, "z")
    bad = markers.copy()
    bad[:, 12, 2] += 0.015  # a 15 mm lateral error on R06C
    geo = trial.geometry
    joints = [(j, f"{j}_IVDjnt") for j in geo.joint_names]
    with quiet_opensim():
        model = generate_spine_model(geo, LAYOUT.labels, spine_dof="free")
        settings = IkSettings(accuracy=1e-7)
        clean = run_ik(model, LAYOUT.labels, markers, status_weights(traj.status), traj.times_s, joints, settings)
        deviation = {}
        for status in (DotStatus.MEASURED, DotStatus.INFERRED_MODEL):
            codes = traj.status.copy()
            codes[:, 12] = status
            solved = run_ik(model, LAYOUT.labels, bad, status_weights(codes), traj.times_s, joints, settings)
            deviation[status] = float(np.max(np.abs(solved.angles_deg - clean.angles_deg)))
    np.testing.assert_allclose(clean.angles_deg, trial.truth_angles_deg, atol=0.2)  # noise-free: (nearly) exact
    assert deviation[DotStatus.INFERRED_MODEL] < 0.5 * deviation[DotStatus.MEASURED]


def test_bruno_style_user_model_matches_the_generated_one(trial: SyntheticSpineTrial, exported: OpenSimExport, tmp_path: Path) -> None:
    from spinemocap.export.axes import to_opensim
    from spinemocap.export.opensim.export import reference_points

    traj = trial.trajectories
    reference, _ = reference_points(traj, to_opensim(traj.positions_m, "z"), LAYOUT, (0, 20))
    shape = tape_shape(reference, LAYOUT)
    geo = generated_geometry(shape, reference, LAYOUT, default_levels(shape.length_m * 1000))
    with quiet_opensim():
        generate_spine_model(geo, LAYOUT.labels, markers=False).printToXML(str(tmp_path / "bruno.osim"))
    result = export_opensim(traj, tmp_path / "out", LAYOUT, OpenSimOptions(model_path=tmp_path / "bruno.osim",
                                                                           reference=(0, 20), plots=False))
    assert result.summary["style"] == "bruno" and result.summary["root_replaced"] is False
    assert result.summary["registration_rms_mm"] < 3.0  # chords of the curved joint line vs the tape
    assert result.ik.joint_labels == exported.ik.joint_labels
    # the same spine, but placed by registration instead of built under the tape: a few mm of
    # misplacement scale the angles slightly (docs/export.md)
    difference = result.ik.angles_deg - exported.ik.angles_deg
    rms = np.sqrt(np.mean(difference ** 2, axis=0))
    assert np.all(rms[:, 0] < 1.0) and np.all(rms[:, 1:] < 0.5), rms


def short(trial: SyntheticSpineTrial, n: int) -> Trajectories:
    from spinemocap.export.prepare import select_frames

    return select_frames(trial.trajectories, 0, n)


@pytest.mark.skipif(not CHRISTOPHY.is_file(), reason=f"the third-party model is not beside the checkout: {CHRISTOPHY}")
def test_christophy_model_with_coupled_coordinates(trial: SyntheticSpineTrial, tmp_path: Path) -> None:
    result = export_opensim(short(trial, 25), tmp_path, LAYOUT, OpenSimOptions(model_path=CHRISTOPHY, reference=(0, 20),
                                                                               plots=False))
    summary = result.summary
    assert summary["style"] == "christophy"
    assert summary["root_replaced"] is True  # its sacrum was welded to ground
    assert set(summary["marker_bodies"].values()) <= {"sacrum", "lumbar5", "lumbar4", "lumbar3", "lumbar2", "lumbar1"}
    assert summary["marker_bodies"]["R01L"] == "sacrum"
    assert summary["regularisation"] == {}  # the model's couplers already tie LB/AR
    assert result.ik.joint_labels == ("L5_S1", "L4_L5", "L3_L4", "L2_L3", "L1_L2")
    assert result.ik.solved.all() and result.ik.rms_error_mm() < 4.0
    with quiet_opensim():
        model = osim.Model(str(tmp_path / "spine_model.osim"))
        model.initSystem()
        assert model.getMarkerSet().getSize() == LAYOUT.n_dots
        assert model.getJointSet().get("ground_sacrum").getConcreteClassName() == "FreeJoint"
    # the independent coordinate is distributed by the model's own couplers: all levels flex together
    fe = result.ik.angles_deg[-1, :, 0]
    assert np.all(np.sign(fe) == np.sign(fe[0]))


@pytest.mark.skipif(not POSE2SIM.is_file(), reason=f"the third-party model is not beside the checkout: {POSE2SIM}")
def test_pose2sim_full_body_model(trial: SyntheticSpineTrial, tmp_path: Path) -> None:
    result = export_opensim(short(trial, 8), tmp_path, LAYOUT, OpenSimOptions(model_path=POSE2SIM, reference=(0, 8),
                                                                              plots=False))
    summary = result.summary
    assert summary["root_replaced"] is False and summary["root_joint"] == "ground_pelvis"
    assert "hip_flexion_r" in summary["locked_coordinates"] and "arm_flex_l" in summary["locked_coordinates"]
    assert "L5_S1_Flex_Ext" not in summary["locked_coordinates"]
    assert result.ik.joint_labels[-1] == "T12_L1"  # the lumbar1–torso joint
    assert result.ik.solved.all() and result.ik.rms_error_mm() < 4.0


def test_errors(trial: SyntheticSpineTrial, tmp_path: Path) -> None:
    traj = short(trial, 5)
    with pytest.raises(ExportError, match="labels"):
        export_opensim(traj, tmp_path, kinesio_layout(5))
    with pytest.raises(UsageError, match="coupled"):
        export_opensim(traj, tmp_path, LAYOUT, OpenSimOptions(model_path=CHRISTOPHY, spine_dof="coupled"))
    with pytest.raises(ExportError, match="not found"):
        export_opensim(traj, tmp_path / "out", LAYOUT, OpenSimOptions(model_path=tmp_path / "nope.osim"))
    with quiet_opensim():
        block = osim.Model()
        block.addBody(osim.Body("block", 1.0, osim.Vec3(0), osim.Inertia(1, 1, 1)))
        block.printToXML(str(tmp_path / "block.osim"))
    with pytest.raises(ExportError, match=r"no sacrum body.*--s1-body"):
        export_opensim(traj, tmp_path / "out", LAYOUT, OpenSimOptions(model_path=tmp_path / "block.osim"))
    with pytest.raises(UsageError, match="reference"):
        export_opensim(traj, tmp_path / "out", LAYOUT, OpenSimOptions(reference=(50, 60)))


def test_coupled_and_free_exports(trial: SyntheticSpineTrial, tmp_path: Path) -> None:
    traj = short(trial, 25)
    coupled = export_opensim(traj, tmp_path / "c", LAYOUT, OpenSimOptions(spine_dof="coupled", reference=(0, 20),
                                                                          plots=False))
    assert coupled.summary["regularisation"] == {} and coupled.ik.solved.all()
    lb = coupled.ik.angles_deg[:, :, 1]
    ratios = coupling_ratios(trial.geometry)
    np.testing.assert_allclose(lb[:, 2], lb[:, 0] * ratios["L3_L4"][0], atol=1e-3)  # LB follows the lowest level
    with quiet_opensim():
        model = osim.Model(str(tmp_path / "c" / "spine_model.osim"))
        assert model.getConstraintSet().getSize() == 8
    free = export_opensim(traj, tmp_path / "f", LAYOUT, OpenSimOptions(spine_dof="free", reference=(0, 20),
                                                                       plots=False))
    assert free.summary["regularisation"] == {} and free.summary["accuracy"] == 1e-7
    assert "marker_noise_mm" not in free.summary


def fused_sacrum_model(tmp_path: Path) -> Path:
    """The Pose2Sim model with its sacrum body renamed so no rule knows it (as a pelvis with the
    sacrum fused in): S1 must come from the parent of the lowest lumbar body."""
    text = POSE2SIM.read_text(encoding="utf-8")
    text = text.replace('<Body name="sacrum">', '<Body name="os_coxae">').replace("/bodyset/sacrum", "/bodyset/os_coxae")
    path = tmp_path / "fused.osim"
    path.write_text(text, encoding="utf-8")
    return path


def test_sacrumless_model_takes_the_parent_of_the_lowest_lumbar_body_as_s1(trial: SyntheticSpineTrial,
                                                                            tmp_path: Path) -> None:
    if not POSE2SIM.is_file():
        pytest.skip(f"third-party model absent: {POSE2SIM}")
    model = fused_sacrum_model(tmp_path)
    result = export_opensim(short(trial, 8), tmp_path / "a", LAYOUT, OpenSimOptions(model_path=model, reference=(0, 8),
                                                                                    plots=False))
    assert result.summary["s1_body"] == "os_coxae" and result.summary["marker_bodies"]["R01L"] == "os_coxae"
    assert result.ik.joint_labels[0] == "L5_S1"
    assert result.ik.solved.all() and result.ik.rms_error_mm() < 4.0
    named = export_opensim(short(trial, 4), tmp_path / "b", LAYOUT,
                           OpenSimOptions(model_path=model, reference=(0, 4), plots=False, s1_body="os_coxae"))
    assert named.summary["s1_body"] == "os_coxae" and named.ik.solved.all()
    with pytest.raises(ExportError, match="no body 'hip'"):
        export_opensim(short(trial, 4), tmp_path / "c", LAYOUT, OpenSimOptions(model_path=model, s1_body="hip"))


def test_levels_the_tape_does_not_span_are_nan_with_a_warning(trial: SyntheticSpineTrial, tmp_path: Path,
                                                              caplog: pytest.LogCaptureFixture) -> None:
    if not POSE2SIM.is_file():
        pytest.skip(f"third-party model absent: {POSE2SIM}")
    with caplog.at_level("WARNING", logger="spinemocap"):
        result = export_opensim(short(trial, 6), tmp_path, LAYOUT, OpenSimOptions(
            model_path=POSE2SIM, reference=(0, 6), levels=("S1", "L5", "L4", "L3"), plots=True))
    unmeasured = result.summary["unmeasured_levels"]
    assert unmeasured == ["L2_L3", "L1_L2", "T12_L1"], unmeasured
    assert any("L2_L3, L1_L2, T12_L1" in r.getMessage() and "NaN" in r.getMessage() for r in caplog.records)
    j = result.ik.joint_labels.index("L1_L2")
    assert np.isnan(result.ik.angles_deg[:, j]).all()
    assert np.isfinite(result.ik.angles_deg[:, result.ik.joint_labels.index("L5_S1")]).all()
    lines = (tmp_path / "intervertebral_angles.mot").read_text().splitlines()
    header = lines[lines.index("endheader") + 1].split("\t")
    first = lines[lines.index("endheader") + 2].split("\t")
    assert first[header.index("L1_L2_FE")].lower() == "nan" and first[header.index("L5_S1_FE")].lower() != "nan"
    assert json.loads((tmp_path / "ik_summary.json").read_text())["angle_range_deg"]["L1_L2"]["FE"] is None


def test_models_that_already_carry_the_tape_markers_or_a_marker_map(trial: SyntheticSpineTrial, exported: OpenSimExport,
                                                                     tmp_path: Path) -> None:
    model = exported.files[0].parent / "spine_model.osim"  # a model this tool wrote: it has the markers
    traj = short(trial, 10)
    with pytest.raises(ExportError, match="--model-markers"):
        export_opensim(traj, tmp_path / "x", LAYOUT, OpenSimOptions(model_path=model, plots=False))
    own = export_opensim(traj, tmp_path / "own", LAYOUT, OpenSimOptions(model_path=model, model_markers=True,
                                                                         plots=False))
    assert own.summary["model_markers"] is True and own.summary["registration_rms_mm"] is None
    assert own.ik.solved.all() and own.ik.rms_error_mm() < 4.0
    np.testing.assert_allclose(own.ik.angles_deg, exported.ik.angles_deg[:10], atol=0.5)
    # another naming: markers M0…, mapped back to the dots by a CSV
    with quiet_opensim():
        renamed = osim.Model(str(model))
        markers = renamed.updMarkerSet()
        for i in range(markers.getSize()):
            markers.get(i).setName(f"M{i}")
        renamed.finalizeConnections()
        renamed.printToXML(str(tmp_path / "renamed.osim"))
    rows = ["label,marker,body"] + [f"{label},M{i}," for i, label in enumerate(LAYOUT.labels)]
    (tmp_path / "map.csv").write_text("\n".join(rows) + "\n")
    mapped = export_opensim(traj, tmp_path / "mapped", LAYOUT, OpenSimOptions(
        model_path=tmp_path / "renamed.osim", marker_map=tmp_path / "map.csv", plots=False))
    np.testing.assert_allclose(mapped.ik.angles_deg, own.ik.angles_deg, atol=1e-6)
    (tmp_path / "bad.csv").write_text("R01L,NOPE\n")
    with pytest.raises(ExportError, match=r"no marker.*NOPE"):
        export_opensim(traj, tmp_path / "bad", LAYOUT, OpenSimOptions(model_path=tmp_path / "renamed.osim",
                                                                       marker_map=tmp_path / "bad.csv"))
