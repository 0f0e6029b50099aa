"""`spinemocap track` on rendered synthetic captures: accuracy, failures, resume, parallel, CLI."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from spinemocap.cli.main import run
from spinemocap.config import FrameRange, resolve_config
from spinemocap.errors import Interrupted
from spinemocap.evaluation.tracks import evaluate_track
from spinemocap.io.track import read_track
from spinemocap.synth import CaptureInfo
from spinemocap.tracking import Progress, run_track
from spinemocap.types import DotStatus

N_FRAMES = 6


@pytest.fixture(scope="module")
def capture(capture_small_seed3: CaptureInfo) -> Path:
    """Shared (tests/conftest.py): read-only; tests that change it copy it."""
    assert capture_small_seed3.n_frames == N_FRAMES
    return capture_small_seed3.session_dir


def config(**values: object):
    base: dict[str, object] = {"chunk_frames": 3}
    base.update(values)
    return resolve_config(base)


@pytest.mark.slow
def test_tracks_the_capture_accurately(capture: Path, tmp_path: Path) -> None:
    track = run_track(capture, tmp_path / "t.npz", config())
    assert len(track.frames) == N_FRAMES
    assert not track.failed_frames, [f.reason for f in track.failed_frames]
    ev = evaluate_track(track, capture)
    # The `small` preset (612×400) is for tests: holes are ~5 px, so the bound is loose.
    assert ev.completeness == 1.0
    assert ev.label_accuracy == 1.0
    assert ev.overall.mean_mm < 3.0
    back = read_track(tmp_path / "t.npz")
    np.testing.assert_array_equal(back.positions_m, track.positions_m)
    assert back.meta.config["chunk_frames"] == 3


def test_per_frame_mode_single_frame(capture: Path, tmp_path: Path) -> None:
    track = run_track(capture, tmp_path / "t.npz", config(temporal=False, frames=FrameRange(start=4, stop=5).model_dump()))
    assert list(track.frames) == [4]
    assert np.all(track.status != DotStatus.MISSING)


@pytest.mark.slow
def test_failed_frames_are_recorded_and_the_run_goes_on(capture: Path, tmp_path: Path) -> None:
    session = tmp_path / "session"
    shutil.copytree(capture, session)
    for cam_dir in (session / "images").iterdir():  # frame 2: no tape anywhere (a blank scene)
        path = cam_dir / "000002.png"
        cv2.imwrite(str(path), np.full_like(cv2.imread(str(path)), 20))
    (session / "images" / "cam3" / "000004.png").write_bytes(b"corrupt")  # frame 4: unreadable
    track = run_track(session, tmp_path / "t.npz", config())
    failed = {f.frame: f.reason for f in track.failed_frames}
    assert set(failed) == {2, 4}
    assert "no tape" in failed[2]
    assert "000004.png" in failed[4]
    assert np.all(track.status[[0, 1, 3, 5]] != DotStatus.MISSING)


@pytest.mark.slow
def test_resume_after_interruption_gives_the_same_track(capture: Path, tmp_path: Path) -> None:
    reference = run_track(capture, tmp_path / "ref.npz", config())
    out = tmp_path / "t.npz"

    def interrupt(p: Progress) -> None:
        if p.done >= 4:  # inside the second chunk: the first one is saved
            raise KeyboardInterrupt

    with pytest.raises(Interrupted, match="3 of 6 frames are saved"):
        run_track(capture, out, config(), progress=interrupt)
    assert not out.exists()
    assert len(list((tmp_path / "t.npz.partial").glob("chunk_*.npz"))) == 1
    seen: list[Progress] = []
    resumed = run_track(capture, out, config(), progress=seen.append)
    assert seen[0].resumed == 3
    np.testing.assert_array_equal(resumed.positions_m, reference.positions_m)
    np.testing.assert_array_equal(resumed.status, reference.status)
    assert not (tmp_path / "t.npz.partial").exists()


@pytest.mark.slow
def test_jobs_and_dask_equal_serial(capture: Path, tmp_path: Path) -> None:
    serial = run_track(capture, tmp_path / "serial.npz", config())
    parallel = run_track(capture, tmp_path / "jobs.npz", config(jobs=2))
    np.testing.assert_array_equal(parallel.positions_m, serial.positions_m)
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        dask = run_track(capture, tmp_path / "dask.npz", config(executor="dask", scheduler=cluster.scheduler_address))
    np.testing.assert_array_equal(dask.positions_m, serial.positions_m)


def test_cli_track_and_bad_sessions(capture: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli.npz"
    assert run(["track", str(capture), "-o", str(out), "--frames", "0:2", "-q"]) == 0
    assert "frames: 2 tracked, 0 failed" in capsys.readouterr().out
    missing = tmp_path / "nothing"
    missing.mkdir()
    assert run(["track", str(missing)]) == 7
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing calibration.toml" in err
    broken = tmp_path / "broken"
    shutil.copytree(capture, broken)
    (broken / "images" / "cam2" / "000005.png").unlink()
    assert run(["track", str(broken)]) == 7
    assert "different frame counts" in capsys.readouterr().err


@pytest.mark.slow
def test_inspect_writes_overlays_plots_and_report(capture: Path, tmp_path: Path) -> None:
    track_path = tmp_path / "t.npz"
    run_track(capture, track_path, config(frames=FrameRange(start=0, stop=2).model_dump()))
    out = tmp_path / "inspect"
    assert run(["inspect", str(track_path), "-o", str(out), "--overlays", "2"]) == 0
    overlays = sorted((out / "overlays").glob("*.jpg"))
    assert len(overlays) == 2 * 6
    assert {p.name for p in out.glob("*.png")} == {"trajectories.png", "residuals.png", "status.png"}
    report = (out / "report.html").read_text()
    assert "overlays/000001_cam3.jpg" in report and "trajectories.png" in report
    # A measured dot is drawn where it projects: the overlay differs from the raw image there.
    raw = cv2.imread(str(capture / "images" / "cam3" / "000000.png"))
    drawn = cv2.imread(str(out / "overlays" / "000000_cam3.jpg"))
    # (the small frame gets a labelled zoom panel on its right: tests/test_inspect_report.py)
    assert raw.shape[0] == drawn.shape[0] and drawn.shape[1] > raw.shape[1]
    drawn = drawn[:, : raw.shape[1]]
    assert np.abs(raw.astype(int) - drawn.astype(int)).max() > 100


def test_image_session_without_a_rate_tracks_and_export_asks_for_fps(capture: Path, tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    import re

    session = tmp_path / "norate"
    shutil.copytree(capture, session)
    calibration = session / "calibration.toml"
    text = re.sub(r"(?m)^(fps|rate_hz|framerate)\s*=.*\n", "", calibration.read_text())
    calibration.write_text(text)
    out = tmp_path / "t.npz"
    assert run(["track", str(session), "-o", str(out), "--frames", "0:2", "-q", "--json"]) == 0, \
        capsys.readouterr().err
    import json

    captured = capsys.readouterr()
    summary = json.loads(captured.out)  # --json: stdout is the summary alone, the lines go to stderr
    assert summary["command"] == "track" and summary["frames"] == 2 and summary["rate_hz"] is None
    assert "frames: 2 tracked" in captured.err
    track = read_track(out)
    assert track.meta.rate_hz is None and track.meta.version == 2
    assert run(["export", str(out), "--trc", str(tmp_path / "t.trc")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no frame rate" in err and "--fps" in err
    assert not (tmp_path / "t.trc").exists()
    assert run(["export", str(out), "--fps", "50", "--trc", str(tmp_path / "t.trc")]) == 0
    assert "DataRate" in (tmp_path / "t.trc").read_text() and "\t50\t" in (tmp_path / "t.trc").read_text()
    # a temporal filter needs the rate: asked for before any work
    config_file = tmp_path / "filter.toml"
    config_file.write_text("[filter]\ncutoff_hz = 6\n")
    assert run(["track", str(session), "-o", str(tmp_path / "f.npz"), "--config", str(config_file), "-q"]) == 6
    err = capsys.readouterr().err
    assert "needs the frame rate" in err and "--fps" in err
    assert run(["inspect", str(out), "-o", str(tmp_path / "inspect"), "--overlays", "0"]) == 0  # plots over frames
