"""Session folders: valid ones open and stream; wrong ones fail at once with one clear message."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from spinemocap.errors import SessionError
from spinemocap.io.calibration import write_calibration
from spinemocap.io.session import FrameReadError, open_session
from spinemocap.synth.observe import arc_rig


def make_session(root: Path, *, n_frames: int = 3, size: tuple[int, int] = (64, 48), cams: int = 3,
                 video: bool = False, fps: float | None = 100.0) -> Path:
    rig = arc_rig(cams, size_px=size, focal_px=80.0)
    write_calibration(rig, root / "calibration.toml", metadata={"fps": fps} if fps else None)
    rng = np.random.default_rng(0)
    for cam in rig:
        frames = [rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8) for _ in range(n_frames)]
        if video:
            (root / "videos").mkdir(exist_ok=True)
            writer = cv2.VideoWriter(str(root / "videos" / f"{cam.name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"),
                                     100.0, size)
            for f in frames:
                writer.write(f)
            writer.release()
        else:
            folder = root / "images" / cam.name
            folder.mkdir(parents=True)
            for i, f in enumerate(frames):
                cv2.imwrite(str(folder / f"{i:06d}.png"), f)
    return root


def test_image_session_streams_frames_in_rig_order(tmp_path: Path) -> None:
    make_session(tmp_path)
    with open_session(tmp_path) as session:
        assert session.camera_names == ("cam1", "cam2", "cam3")
        assert session.n_frames == 3
        assert session.fps == 100.0
        images = session.read_frame(2)
        assert [im.shape for im in images] == [(48, 64, 3)] * 3
        expected = cv2.imread(str(tmp_path / "images" / "cam2" / "000002.png"))[:, :, ::-1]
        np.testing.assert_array_equal(images[1], expected)
        assert [i for i, _ in session.iter_frames(range(3))] == [0, 1, 2]


def test_numeric_frame_order(tmp_path: Path) -> None:
    make_session(tmp_path, n_frames=1)
    for cam in ("cam1", "cam2", "cam3"):
        folder = tmp_path / "images" / cam
        (folder / "000000.png").rename(folder / "frame_10.png")
        image = np.full((48, 64, 3), 7, np.uint8)
        cv2.imwrite(str(folder / "frame_9.png"), image)
    with open_session(tmp_path) as session:
        assert session.read_frame(0)[0][0, 0, 0] == 7  # frame_9 sorts before frame_10


def test_video_session(tmp_path: Path) -> None:
    make_session(tmp_path, video=True, fps=None)
    with open_session(tmp_path) as session:
        assert session.n_frames == 3
        assert session.fps == pytest.approx(100.0)
        assert session.read_frame(1)[0].shape == (48, 64, 3)
        assert session.read_frame(0)[0].shape == (48, 64, 3)  # seeking back


def test_missing_calibration(tmp_path: Path) -> None:
    make_session(tmp_path)
    (tmp_path / "calibration.toml").unlink()
    with pytest.raises(SessionError, match=r"missing calibration\.toml"):
        open_session(tmp_path)


def test_camera_without_media(tmp_path: Path) -> None:
    make_session(tmp_path)
    for f in (tmp_path / "images" / "cam2").iterdir():
        f.unlink()
    (tmp_path / "images" / "cam2").rmdir()
    with pytest.raises(SessionError, match="camera 'cam2' has neither"):
        open_session(tmp_path)


def test_frame_counts_differ_unless_trimmed(tmp_path: Path) -> None:
    make_session(tmp_path)
    (tmp_path / "images" / "cam3" / "000002.png").unlink()
    with pytest.raises(SessionError, match=r"different frame counts \(cam1: 3, cam2: 3, cam3: 2\)"):
        open_session(tmp_path)
    with open_session(tmp_path, trim=True) as session:
        assert session.n_frames == 2


def test_image_size_differs_from_calibration(tmp_path: Path) -> None:
    make_session(tmp_path)
    for f in (tmp_path / "images" / "cam1").iterdir():
        cv2.imwrite(str(f), np.zeros((40, 64, 3), np.uint8))
    with pytest.raises(SessionError, match="image size 64×40 differs from the calibration's 64×48"):
        open_session(tmp_path)


def test_unreadable_video(tmp_path: Path) -> None:
    make_session(tmp_path, video=True)
    (tmp_path / "videos" / "cam2.avi").write_bytes(b"not a video at all")
    with pytest.raises(SessionError, match=r"cam2\.avi: cannot open video"):
        open_session(tmp_path)


def test_corrupt_frame_is_reported_for_that_frame_only(tmp_path: Path) -> None:
    make_session(tmp_path)
    (tmp_path / "images" / "cam1" / "000001.png").write_bytes(b"\x89PNG broken")
    with open_session(tmp_path) as session:
        results = dict(session.iter_frames(range(3)))
        assert isinstance(results[1], FrameReadError)
        assert "000001.png: cannot decode image" in str(results[1])
        assert not isinstance(results[0], FrameReadError) and not isinstance(results[2], FrameReadError)


def test_one_image_of_another_size_fails_its_frame_only(tmp_path: Path) -> None:
    make_session(tmp_path)
    cv2.imwrite(str(tmp_path / "images" / "cam2" / "000002.png"), np.zeros((40, 64, 3), np.uint8))
    with open_session(tmp_path) as session:
        results = dict(session.iter_frames(range(3)))
        assert isinstance(results[2], FrameReadError)
        assert "000002.png: image is 64×40 px, the calibration's camera 'cam2' is 64×48" in str(results[2])
        assert not isinstance(results[0], FrameReadError) and not isinstance(results[1], FrameReadError)


def test_camera_subset_and_unknown_camera(tmp_path: Path) -> None:
    make_session(tmp_path)
    with open_session(tmp_path, cameras=["cam3", "cam1"]) as session:
        assert session.camera_names == ("cam3", "cam1")
    with pytest.raises(SessionError, match="camera 'cam9' is not in the calibration"):
        open_session(tmp_path, cameras=["cam9"])
