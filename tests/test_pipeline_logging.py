"""Logging through the pipeline: `-v` and `--log-file` show what a run did, failed frames with their
reasons, stage summaries (debug) and warnings about the session and its calibration."""

from __future__ import annotations

import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from spinemocap.cli.main import run
from spinemocap.io.calibration import write_calibration
from spinemocap.synth.observe import arc_rig

N_FRAMES = 3


def grey_session(root: Path, *, stated_error_px: float = 0.3) -> Path:
    """Plain grey images of three cameras (every frame fails: no tape), plus a folder of a camera the
    calibration does not have."""
    rig = arc_rig(3, size_px=(320, 240), focal_px=300.0)
    write_calibration(rig, root / "calibration.toml", metadata={"fps": 50.0, "error": stated_error_px})
    for name in (*rig.names, "cam9"):
        folder = root / "images" / name
        folder.mkdir(parents=True)
        for i in range(N_FRAMES):
            cv2.imwrite(str(folder / f"{i:06d}.png"), np.full((240, 320, 3), 90, np.uint8))
    return root


def test_track_verbose_and_log_file_show_the_pipeline(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    session = grey_session(tmp_path / "session", stated_error_px=2.5)
    log = tmp_path / "run.log"
    assert run(["-v", "--log-file", str(log), "track", str(session), "-o", str(tmp_path / "t.npz"), "-q"]) == 0
    text = log.read_text()
    lines = text.splitlines()

    def logged(level: str, logger: str, fragment: str) -> bool:
        return any(f" {level} {logger}: " in line and fragment in line for line in lines)

    assert logged("INFO", "spinemocap.tracking", f"tracking {session}: {N_FRAMES} frames")
    for frame in range(N_FRAMES):  # every failed frame, with its reason
        assert logged("INFO", "spinemocap.tracking", f"frame {frame} failed: no tape: fewer than two cameras")
    assert logged("DEBUG", "spinemocap.tracking", f"frames 0–{N_FRAMES - 1}: 0 tracked, {N_FRAMES} failed; "
                                                  "ms per frame: detect")
    assert logged("DEBUG", "spinemocap.tracking", "tracking configuration:")
    assert logged("DEBUG", "spinemocap.io.session", "images of cameras cam1, cam2, cam3")
    assert logged("WARNING", "spinemocap.io.session", "images/cam9 has no camera in the calibration")
    assert logged("WARNING", "spinemocap.io.session", "mean reprojection error of 2.5 px")
    assert logged("WARNING", "spinemocap.tracking", "tape detector classical: not learned")
    assert logged("INFO", "spinemocap.tracking", f"tracked 0 of {N_FRAMES} frames ({N_FRAMES} failed)")
    assert logged("INFO", "spinemocap.tracking", f"wrote {tmp_path / 't.npz'}")
    assert text.count("images/cam9 has no camera") == 1  # once per run, though the session is opened often
    err = capsys.readouterr().err
    assert "INFO: frame 0 failed: no tape" in err and "DEBUG" not in err  # -v: info on stderr, not debug

    # without -v: only the warnings, as "warning: …"
    assert run(["track", str(session), "-o", str(tmp_path / "t2.npz"), "-q"]) == 0
    err = capsys.readouterr().err
    assert "warning: session" in err and "images/cam9 has no camera" in err
    assert "warning: calibration" in err and "2.5 px" in err
    assert "INFO" not in err and "frame 0 failed" not in err


def test_a_good_calibration_and_a_complete_session_give_no_warning(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    session = grey_session(tmp_path / "session")
    for image in (session / "images" / "cam9").iterdir():
        image.unlink()
    (session / "images" / "cam9").rmdir()
    assert tomllib.loads((session / "calibration.toml").read_text())["metadata"]["error"] == 0.3  # under 1 px
    assert run(["detect", str(session), "-o", str(tmp_path / "d.npz"), "-q", "--learn-colour", "0"]) == 0
    err = capsys.readouterr().err
    assert "warning" not in err.lower()
    log = tmp_path / "d.log"
    assert run(["--log-file", str(log), "detect", str(session), "-o", str(tmp_path / "d2.npz"), "-q",
                "--learn-colour", "0"]) == 0
    assert "DEBUG spinemocap.cli.detect_cmd: frame 0: holes per camera [0, 0, 0]" in log.read_text()


def test_debug_on_stderr_with_vv_and_detect_json_as_documented(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """docs/cli.md: ``-vv`` puts debug messages on stderr; ``detect --json`` prints its one object."""
    import json

    from spinemocap import __version__

    session = grey_session(tmp_path / "session")
    assert run(["-vv", "detect", str(session), "-o", str(tmp_path / "d.npz"), "-q", "--learn-colour", "0",
                "--json"]) == 0
    captured = capsys.readouterr()
    assert "DEBUG: frame 0: holes per camera [0, 0, 0]" in captured.err
    summary = json.loads(captured.out)  # stdout: the object alone
    assert summary["command"] == "detect" and summary["spinemocap_version"] == __version__
    assert {"frames", "detected", "unreadable", "unreadable_frames", "cameras", "ms_per_image", "notes",
            "output"} <= set(summary)
    assert summary["frames"] == summary["detected"] == N_FRAMES and summary["unreadable"] == 0
    assert summary["cameras"]["cam1"] == {"dots_mean": 0.0, "dots_min": 0, "dots_max": 0}
    assert summary["output"] == str(tmp_path / "d.npz")
