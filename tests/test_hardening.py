"""Issue 18: bad inputs and faults give one line and a documented exit code, never a traceback.

``CASES`` is the table of bad inputs (command line, files, output paths) with the exit code and a
piece of the message each must give; the tests after it cover faults that need more than one
command: unreadable images mid-run, resume after a power loss and after a configuration change,
a lock held by another run, Ctrl-C, workers outliving a killed parent, large layouts.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import tomllib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from spinemocap.cli.main import run
from spinemocap.config import resolve_config
from spinemocap.errors import EXIT_CODES, Interrupted, OutputError
from spinemocap.io.atomic import atomic_dir, atomic_path
from spinemocap.io.lock import output_lock
from spinemocap.layout import TapeLayout, kinesio_layout
from spinemocap.synth import make_capture
from spinemocap.tracking import Progress, run_track

N_FRAMES = 4
ROOT = os.geteuid() == 0 if hasattr(os, "geteuid") else False


@pytest.fixture(scope="module")
def capture(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("hardening") / "session"
    make_capture(root, preset="small", n_frames=N_FRAMES, seed=3)
    return root


@pytest.fixture(scope="module")
def track_file(capture: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("track") / "t.npz"
    run_track(capture, out, resolve_config({"frames": {"start": 0, "stop": 2}, "chunk_frames": 1}))
    return out


def _session_copy(capture: Path, tmp: Path) -> Path:
    session = tmp / "session"
    shutil.copytree(capture, session)
    return session


def _calibration(capture: Path, tmp: Path, edit: Callable[[dict], None]) -> Path:
    session = _session_copy(capture, tmp)
    doc = tomllib.loads((session / "calibration.toml").read_text())
    edit(doc)
    (session / "calibration.toml").write_text(tomli_w.dumps(doc))
    return session


def _config(tmp: Path, text: str) -> str:
    path = tmp / "config.toml"
    path.write_text(textwrap.dedent(text))
    return str(path)


def _layout(tmp: Path, label: str) -> str:
    doc = {"name": "t", "units": "mm", "dot_diameter": 5, "tape_width": 50,
           "dots": [{"label": label, "x": -7.5, "y": 0}, {"label": "B", "x": 7.5, "y": 0},
                    {"label": "C", "x": -7.5, "y": 22}, {"label": "D", "x": 7.5, "y": 22}]}
    path = tmp / "layout.json"
    path.write_text(json.dumps(doc))
    return str(path)


def _track_variant(track: Path, tmp: Path, **replace: object) -> str:
    """A copy of ``track`` with arrays (or ``meta`` edits: ``meta=callable``) replaced."""
    with np.load(track) as data:
        entries = {k: data[k] for k in data.files}
    edit = replace.pop("meta", None)
    if edit is not None:
        meta = json.loads(entries["meta"].tobytes())
        edit(meta)
        entries["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    entries.update(replace)  # type: ignore[arg-type]
    out = tmp / "bad.npz"
    np.savez_compressed(out, **entries)
    return str(out)


def _file(tmp: Path) -> Path:
    path = tmp / "plain-file"
    path.write_text("x")
    return path


def _folder(tmp: Path) -> Path:
    path = tmp / "a-folder"
    path.mkdir()
    return path


def _readonly(tmp: Path) -> Path:
    path = tmp / "readonly"
    path.mkdir()
    path.chmod(0o555)
    return path


def _symlinked_partial(capture: Path, tmp: Path) -> list[str]:
    target = _folder(tmp)
    (tmp / "t.npz.partial").symlink_to(target)
    return ["track", str(capture), "-o", str(tmp / "t.npz"), "-q"]


def _set(table: str, key: str, value: object) -> Callable[[dict], None]:
    def edit(doc: dict) -> None:
        if table == "metadata":
            doc["metadata"][key] = value
        else:
            doc["cam_0"]["matrix"][0][0] = value

    return edit


# (id, argv(capture, track_file, tmp), exit code, message part, needs a non-root user)
Case = tuple[str, Callable[[Path, Path, Path], list[str]], int, str, bool]
CASES: list[Case] = [
    # 1. output paths, checked before any work
    ("track -o a folder", lambda c, t, d: ["track", str(c), "-o", str(_folder(d)), "-q"], 13, "is a folder", False),
    ("track -o under a file", lambda c, t, d: ["track", str(c), "-o", str(_file(d) / "t.npz")], 13, "is a file", False),
    ("track -o read-only folder", lambda c, t, d: ["track", str(c), "-o", str(_readonly(d) / "t.npz")], 13,
     "not writable", True),
    ("track partial is a symlink", lambda c, t, d: _symlinked_partial(c, d), 13, "symbolic link", False),
    ("export --c3d a folder", lambda c, t, d: ["export", str(t), "--c3d", str(_folder(d))], 13, "is a folder", False),
    ("export --trc under a file", lambda c, t, d: ["export", str(t), "--trc", str(_file(d) / "x.trc")], 13,
     "is a file", False),
    ("export --c3d read-only", lambda c, t, d: ["export", str(t), "--c3d", str(_readonly(d) / "x.c3d")], 13,
     "not writable", True),
    ("export --opensim a file", lambda c, t, d: ["export", str(t), "--opensim", str(_file(d))], 13, "is a file",
     False),
    ("export --opensim a foreign folder", lambda c, t, d: ["export", str(t), "--opensim", str(c)], 13,
     "not an earlier output", False),
    ("export --c3d where no file can be made",  # /proc refuses new files whatever the permissions say
     lambda c, t, d: ["export", str(t), "--c3d", "/proc/x.c3d"], 13, "/proc/x.c3d: cannot write here", False),
    ("export --c3d X --trc X", lambda c, t, d: ["export", str(t), "--c3d", str(d / "x"), "--trc", str(d / "x")], 13,
     "same path", False),
    ("export --exporter inside --opensim",
     lambda c, t, d: ["export", str(t), "--opensim", str(d / "o"), "--exporter", f"csv={d / 'o' / 'x.csv'}"], 13,
     "inside the --opensim folder", False),
    ("inspect -o a file", lambda c, t, d: ["inspect", str(t), "-o", str(_file(d))], 13, "is a file", False),
    ("demo into a file", lambda c, t, d: ["demo", str(_file(d)), "--frames", "1", "-q"], 13, "is a file", False),
    ("detect -o a folder", lambda c, t, d: ["detect", str(c), "-o", str(_folder(d)), "-q"], 13, "is a folder", False),
    ("synth into a file", lambda c, t, d: ["synth", str(_file(d)), "--frames", "1", "-q"], 13, "is a file", False),
    # 4. option and config values, validated up front with the option named
    ("--fps inf", lambda c, t, d: ["track", str(c), "-o", str(d / "t.npz"), "--fps", "inf"], 6, "fps", False),
    ("--fps nan", lambda c, t, d: ["track", str(c), "-o", str(d / "t.npz"), "--fps", "nan"], 6, "fps", False),
    ("--fps -5", lambda c, t, d: ["track", str(c), "-o", str(d / "t.npz"), "--fps", "-5"], 6, "fps", False),
    ("fps = inf in config", lambda c, t, d: ["track", str(c), "--config", _config(d, "fps = inf")], 6, "fps", False),
    ("fps = -5 in config", lambda c, t, d: ["track", str(c), "--config", _config(d, "fps = -5")], 6, "fps", False),
    ("filter cutoff >= Nyquist",
     lambda c, t, d: ["track", str(c), "-o", str(d / "t.npz"), "--config", _config(d, "[filter]\ncutoff_hz = 60")],
     6, "filter.cutoff_hz", False),
    ("filter cutoff = inf", lambda c, t, d: ["track", str(c), "--config", _config(d, "[filter]\ncutoff_hz = inf")],
     6, "cutoff_hz", False),
    ("filter order = 3",
     lambda c, t, d: ["track", str(c), "--config", _config(d, "[filter]\ncutoff_hz = 6\norder = 3")], 6, "order",
     False),
    ("--cameras cam1,cam1", lambda c, t, d: ["track", str(c), "--cameras", "cam1,cam1"], 6, "named twice", False),
    ("min_score = 'x'",
     lambda c, t, d: ["track", str(c), "-o", str(d / "t.npz"),
                      "--config", _config(d, '[dot_detector_options]\nmin_score = "x"')], 6, "min_score", False),
    ("chunk_frames = 0", lambda c, t, d: ["track", str(c), "--config", _config(d, "chunk_frames = 0")], 6,
     "chunk_frames", False),
    ("--calibration missing.toml",
     lambda c, t, d: ["track", str(c), "-o", str(d / "t.npz"), "--calibration", str(d / "missing.toml")], 7,
     "missing.toml: calibration file not found", False),
    ("fx = 1e-300", lambda c, t, d: ["track", str(_calibration(c, d, _set("cam", "fx", 1e-300)))], 4, "fx", False),
    ("fx = 1e300", lambda c, t, d: ["track", str(_calibration(c, d, _set("cam", "fx", 1e300)))], 4, "fx", False),
    ("fx = -1000", lambda c, t, d: ["track", str(_calibration(c, d, _set("cam", "fx", -1000.0)))], 4, "fx", False),
    ("metadata fps = -5",
     lambda c, t, d: ["track", str(_calibration(c, d, _set("metadata", "fps", -5)))], 4, "metadata.fps", False),
    ("metadata fps = 'fast'",
     lambda c, t, d: ["track", str(_calibration(c, d, _set("metadata", "fps", "fast")))], 4, "metadata.fps", False),
    # 5. labels every exporter can carry
    *[(f"layout label {label!r}", (lambda lab: lambda c, t, d: ["layouts", _layout(d, lab)])(label), 5, "label", False)
      for label in ("a b", "a/b", "a\tb", "a,b", 'a"b', "ä", "x" * 33)],
    # 6. track files with bad values
    ("track status 7", lambda c, t, d: ["export", _track_variant(t, d, status=np.full((2, 22), 7, np.int8)),
                                        "--c3d", str(d / "x.c3d")], 11, "status", False),
    ("track frames are strings", lambda c, t, d: ["export", _track_variant(t, d, frames=np.array(["a", "b"])),
                                                  "--c3d", str(d / "x.c3d")], 11, "frames", False),
    ("track frames decreasing", lambda c, t, d: ["export", _track_variant(t, d, frames=np.array([1, 0])),
                                                 "--c3d", str(d / "x.c3d")], 11, "frames", False),
    ("track frames negative", lambda c, t, d: ["export", _track_variant(t, d, frames=np.array([-5, 0])),
                                               "--c3d", str(d / "x.c3d")], 11, "frames", False),
    ("track rate_hz Infinity",
     lambda c, t, d: ["export", _track_variant(t, d, meta=lambda m: m.update(rate_hz=float("inf"))),
                      "--c3d", str(d / "x.c3d")], 11, "rate_hz", False),
    ("track n_cams negative", lambda c, t, d: ["export", _track_variant(t, d, n_cams=np.full((2, 22), -1, np.int16)),
                                               "--c3d", str(d / "x.c3d")], 11, "n_cams", False),
    ("track inf positions",
     lambda c, t, d: ["export", _track_variant(t, d, positions_m=np.full((2, 22, 3), np.inf)),
                      "--c3d", str(d / "x.c3d")], 11, "infinite", False),
    ("track object array",
     lambda c, t, d: ["export", _track_variant(t, d, status=np.array([[None] * 22] * 2, dtype=object)),
                      "--c3d", str(d / "x.c3d")], 11, "status", False),
    ("track labels not the layout's",
     lambda c, t, d: ["export", _track_variant(t, d, meta=lambda m: m.update(labels=[f"X{k}" for k in range(22)])),
                      "--c3d", str(d / "x.c3d")], 11, "labels", False),
]


@pytest.mark.parametrize(("argv", "code", "message", "needs_user"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_gives_one_line_and_its_exit_code(
        capture: Path, track_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        argv: Callable[[Path, Path, Path], list[str]], code: int, message: str, needs_user: bool) -> None:
    if needs_user and ROOT:
        pytest.skip("root can write into read-only folders")
    args = argv(capture, track_file, tmp_path)
    assert run(args) == code
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert message in err, err
    assert "Traceback" not in err


def test_the_table_covers_every_exit_code_of_its_classes() -> None:
    codes = {c[2] for c in CASES}
    assert {EXIT_CODES[n] for n in ("CalibrationError", "LayoutError", "ConfigError", "TrackFileError",
                                    "OutputError")} <= codes


def test_output_checks_come_before_the_work(capture: Path, tmp_path: Path) -> None:
    folder = _folder(tmp_path)
    calls: list[Progress] = []
    with pytest.raises(OutputError):
        run_track(capture, folder, resolve_config({}), progress=calls.append)
    assert not calls  # not a single frame was tracked


# --- 2. an image that cannot be read fails only its frame ---------------------------------------------------------
def test_an_oserror_reading_one_image_fails_that_frame_only(capture: Path, tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    import spinemocap.io.session as session_module

    session = _session_copy(capture, tmp_path)
    victim = session / "images" / "cam2" / "000001.png"
    original = np.fromfile

    def fromfile(path: object, *args: object, **kwargs: object) -> np.ndarray:
        if Path(str(path)) == victim:
            raise PermissionError(13, "Permission denied", str(path))
        return original(path, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(session_module.np, "fromfile", fromfile)
    track = run_track(session, tmp_path / "t.npz", resolve_config({"frames": {"start": 0, "stop": 3}}))
    failed = {f.frame: f.reason for f in track.failed_frames}
    assert list(failed) == [1]
    assert "Permission denied" in failed[1] and "000001.png" in failed[1]


def test_a_vanished_image_fails_that_frame_only(capture: Path, tmp_path: Path) -> None:
    from spinemocap.io.session import FrameReadError, open_session

    session = _session_copy(capture, tmp_path)
    with open_session(session) as s:
        (session / "images" / "cam1" / "000002.png").unlink()
        results = dict(s.iter_frames([1, 2]))
    assert not isinstance(results[1], FrameReadError)
    assert isinstance(results[2], FrameReadError) and "No such file" in str(results[2])


def test_an_undecodable_frame_0_does_not_abort_other_frames(capture: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    session = _session_copy(capture, tmp_path)
    (session / "images" / "cam1" / "000000.png").write_bytes(b"not a png")
    assert run(["track", str(session), "-o", str(tmp_path / "t.npz"), "--frames", "1:2", "-q"]) == 0
    assert "1 tracked, 0 failed" in capsys.readouterr().out


def test_a_camera_with_no_readable_image_is_a_session_error(capture: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    session = _session_copy(capture, tmp_path)
    for image in (session / "images" / "cam1").iterdir():
        image.write_bytes(b"")
    assert run(["track", str(session), "-o", str(tmp_path / "t.npz")]) == 7
    assert "no image of this camera can be read" in capsys.readouterr().err


@pytest.mark.skipif(ROOT, reason="root can list a mode-000 folder")
def test_an_unlistable_camera_folder_is_a_session_error(capture: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    session = _session_copy(capture, tmp_path)
    (session / "images" / "cam1").chmod(0)
    try:
        assert run(["track", str(session)]) == 7
    finally:
        (session / "images" / "cam1").chmod(0o755)
    assert "cannot list" in capsys.readouterr().err


def test_a_bad_video_gives_our_line_only(capture: Path, tmp_path: Path) -> None:
    session = tmp_path / "video-session"
    (session / "videos").mkdir(parents=True)
    shutil.copy(capture / "calibration.toml", session)
    for cam in ("cam1", "cam2", "cam3"):
        (session / "videos" / f"{cam}.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"\x00" * 100)
    done = subprocess.run([sys.executable, "-m", "spinemocap.cli.main", "track", str(session)], capture_output=True,
                          text=True, env={**os.environ, "SPINEMOCAP_DEBUG": ""}, timeout=120)
    assert done.returncode == 7
    assert done.stderr.count("\n") == 1 and done.stderr.startswith("error: "), done.stderr


# --- 3. resume ---------------------------------------------------------------------------------------------------
def _equal(a: object, b: object) -> None:
    for name in ("frames", "positions_m", "status", "n_cams", "residual_px", "residual_mm"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def _interrupt_after(n: int) -> Callable[[Progress], None]:
    def interrupt(p: Progress) -> None:
        if p.done - p.resumed >= n:
            raise KeyboardInterrupt

    return interrupt


@pytest.fixture(scope="module")
def reference(capture: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    out = tmp_path_factory.mktemp("reference")
    return {"temporal": run_track(capture, out / "a.npz", resolve_config({"chunk_frames": 2})),
            "per-frame": run_track(capture, out / "b.npz", resolve_config({"chunk_frames": 2, "temporal": False}))}


@pytest.mark.parametrize("damage", ["empty", "truncated", "garbage", "other-run"])
def test_power_loss_damaged_last_chunk_resumes_to_the_same_track(capture: Path, tmp_path: Path, damage: str,
                                                                 reference: dict[str, object]) -> None:
    out = tmp_path / "t.npz"
    config = resolve_config({"chunk_frames": 2})
    with pytest.raises(Interrupted, match="run the same command again to resume"):
        run_track(capture, out, config, progress=_interrupt_after(3))
    chunks = sorted((tmp_path / "t.npz.partial").glob("chunk_*.npz"))
    assert len(chunks) == 1
    last = chunks[-1]
    if damage == "empty":
        last.write_bytes(b"")
    elif damage == "truncated":
        last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])
    elif damage == "garbage":
        last.write_bytes(os.urandom(500))
    else:
        with np.load(last) as data:
            entries = {k: data[k] for k in data.files}
        entries["fingerprint"] = np.frombuffer(b"0" * 64, dtype=np.uint8)
        np.savez(last, **entries)
    seen: list[Progress] = []
    resumed = run_track(capture, out, config, progress=seen.append)
    assert seen[0].resumed == 0  # the damaged chunk was recomputed, not loaded
    _equal(resumed, reference["temporal"])


def test_resume_with_a_changed_configuration_gives_the_new_configurations_track(
        capture: Path, tmp_path: Path, reference: dict[str, object]) -> None:
    out = tmp_path / "t.npz"
    with pytest.raises(Interrupted):
        run_track(capture, out, resolve_config({"chunk_frames": 2, "temporal": False}), progress=_interrupt_after(3))
    # a stale stamp saying "same run" must not let the per-frame chunks in either
    stamp = tmp_path / "t.npz.partial" / "run.json"
    seen: list[Progress] = []
    final = resolve_config({"chunk_frames": 2})
    from spinemocap.io.calibration import rig_to_toml
    from spinemocap.io.layout_file import layout_to_json
    from spinemocap.io.session import open_session_for
    from spinemocap.tracking import _fingerprint

    with open_session_for(capture, final) as s:
        fingerprint = _fingerprint(capture, final, layout_to_json(kinesio_layout(9)), rig_to_toml(s.rig))
    stamp.write_text(json.dumps({"fingerprint": fingerprint}))
    resumed = run_track(capture, out, final, progress=seen.append)
    assert seen[0].resumed == 0
    _equal(resumed, reference["temporal"])
    with pytest.raises(AssertionError):
        _equal(resumed, reference["per-frame"])


def test_kill_9_then_rerun_gives_the_same_track(capture: Path, tmp_path: Path, reference: dict[str, object]) -> None:
    out = tmp_path / "t.npz"
    script = textwrap.dedent(f"""
        import os, signal
        from spinemocap.config import resolve_config
        from spinemocap.tracking import run_track
        def kill(p):
            if p.done >= 3:
                os.kill(os.getpid(), signal.SIGKILL)
        run_track({str(capture)!r}, {str(out)!r}, resolve_config({{"chunk_frames": 2}}), progress=kill)
    """)
    done = subprocess.run([sys.executable, "-c", script], timeout=300)
    assert done.returncode == -9
    assert not out.exists() and (tmp_path / "t.npz.lock").exists()  # a stale lock file, no lock
    resumed = run_track(capture, out, resolve_config({"chunk_frames": 2}))
    _equal(resumed, reference["temporal"])
    assert not (tmp_path / "t.npz.lock").exists() and not (tmp_path / "t.npz.partial").exists()


def test_a_second_run_on_a_locked_output_fails_at_once(capture: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "t.npz"
    script = f"import time; from spinemocap.io.lock import output_lock\nwith output_lock({str(out)!r}):\n" \
             "    print('locked', flush=True); time.sleep(60)\n"
    holder = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        assert run(["track", str(capture), "-o", str(out), "-q"]) == 13
        err = capsys.readouterr().err
        assert f"process {holder.pid}" in err and "another spinemocap run" in err
    finally:
        holder.kill()
        holder.wait()
        if holder.stdout is not None:
            holder.stdout.close()
    with output_lock(out):  # free again once the holder is gone
        pass


def test_ctrl_c_exits_130_and_says_how_to_resume(capture: Path, tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    import spinemocap.tracking as tracking

    def interrupted(*args: object, **kwargs: object) -> object:
        raise KeyboardInterrupt
        yield  # a generator, as _execute is

    monkeypatch.setattr(tracking, "_execute", interrupted)
    assert run(["track", str(capture), "-o", str(tmp_path / "t.npz"), "-q"]) == 130
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "0 of 4 frames are saved" in err and "run the same command again" in err


def test_workers_die_with_their_parent(tmp_path: Path) -> None:
    pids = tmp_path / "pids"
    script = textwrap.dedent(f"""
        import os, signal, time
        from concurrent.futures import ProcessPoolExecutor
        import multiprocessing
        from spinemocap.tracking import _worker_init
        def work(_):
            with open({str(pids)!r}, "a") as f:
                f.write(f"{{os.getpid()}}\\n")
            time.sleep(60)
        if __name__ == "__main__":
            pool = ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init,
                                       initargs=(os.getpid(),))
            for _ in range(2):
                pool.submit(work, 0)
            while not os.path.exists({str(pids)!r}) or len(open({str(pids)!r}).read().split()) < 2:
                time.sleep(0.1)
            os.kill(os.getpid(), signal.SIGKILL)
    """)
    (tmp_path / "parent.py").write_text(script)
    done = subprocess.run([sys.executable, str(tmp_path / "parent.py")], timeout=120)
    assert done.returncode == -9
    workers = [int(p) for p in pids.read_text().split()]
    assert len(workers) == 2
    import time

    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(p) for p in workers):
        time.sleep(0.2)
    assert not any(_alive(p) for p in workers)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by init) counts as dead
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return True


# --- 7. atomic folders and files -----------------------------------------------------------------------------------
def test_atomic_dir_keeps_the_old_folder_on_failure_and_leaves_nothing(tmp_path: Path) -> None:
    target = tmp_path / "export"
    with atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("old")
    with pytest.raises(RuntimeError), atomic_dir(target) as tmp:
        (tmp / "a.txt").write_text("new")
        (tmp / "b.txt").write_text("new")
        raise RuntimeError("killed midway")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export"]
    assert [p.name for p in target.iterdir()] == ["a.txt"] and (target / "a.txt").read_text() == "old"
    with pytest.raises(RuntimeError), atomic_dir(tmp_path / "never") as tmp:
        raise RuntimeError("failed export")
    assert not (tmp_path / "never").exists()  # no empty folder left


def test_temporaries_of_killed_writers_are_swept(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)
    (tmp_path / f".x.c3d.{pid}.abc.part").write_bytes(b"half")
    (tmp_path / f".x.c3d.{pid}.abc.part.c3d").write_bytes(b"half")
    (tmp_path / f".out.{pid}.abc.partdir").mkdir()
    with atomic_path(tmp_path / "x.c3d") as tmp:
        tmp.write_bytes(b"whole")
    with atomic_dir(tmp_path / "out"):
        pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "x.c3d"]


def test_opensim_errors_are_kept_whole() -> None:
    from spinemocap.export.opensim.export import opensim_message

    exc = RuntimeError("SimTK Exception thrown at Xml.cpp:817:\n  Failed to parse the Xml document: "
                       "Error=2: something went wrong.\n")
    assert opensim_message(exc) == ("SimTK Exception thrown at Xml.cpp:817: Failed to parse the Xml document: "
                                    "Error=2: something went wrong.")


# --- 5. CSV ------------------------------------------------------------------------------------------------------
def test_csv_fields_are_quoted() -> None:
    import csv
    import io

    from spinemocap_exporters.csv_exporter import csv_field

    for text in ("plain", 'a,"b"', "line\nbreak"):
        assert next(csv.reader(io.StringIO(csv_field(text) + ",next\n"))) == [text, "next"]


# --- 8. scale ----------------------------------------------------------------------------------------------------
def test_a_10000_dot_layout_is_fast_and_small() -> None:
    import resource
    import time

    rows = 5000
    xy = np.array([[x, 22.0 * r] for r in range(rows) for x in (-7.5, 7.5)])
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    layout = TapeLayout("big", tuple(f"D{k}" for k in range(len(xy))), xy, 10.0, 50.0)
    described = layout.describe()
    seconds = time.perf_counter() - t0
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert described["dots"] == 10_000 and layout.n_e == rows + 4 * (rows - 1)
    assert seconds < 10 and grown_mb < 500, (seconds, grown_mb)


@pytest.mark.parametrize("rows", [3, 9, 21, 99])
def test_kd_tree_edges_equal_the_all_pairs_edges(rows: int) -> None:
    layout = kinesio_layout(rows)
    i, j = np.triu_indices(layout.n_dots, 1)
    d = np.linalg.norm(layout.xy_mm[i] - layout.xy_mm[j], axis=1)
    lo, hi = layout.base_band_mm
    keep = (d >= lo - 1e-6) & (d <= hi + 1e-6)
    np.testing.assert_array_equal(layout.lp_edges, np.stack([i[keep], j[keep]], axis=1))
