"""A recording without a calibration (e.g. of a calibration board): one image folder or video per camera.

::

    RECORDING/
      images/<camname>/<frame>.<png|jpg>       or
      videos/<camname>.<mp4|avi|mkv|mov>

Cameras are the folders (or video files) found, in numeric order (``cam2`` before ``cam10``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from spinemocap.errors import SessionError
from spinemocap.io.anipose_toml import natural_key
from spinemocap.io.session import VIDEO_SUFFIXES, FrameReadError, Image, _ImageFolder, _Video

__all__ = ["FrameReadError", "Recording", "recording_cameras"]


def recording_cameras(path: str | Path) -> tuple[str, ...]:
    """The camera names of a recording folder: its ``images/*/`` folders, else its ``videos/*`` files."""
    path = Path(path)
    if not path.is_dir():
        raise SessionError("recording folder not found", path=path)
    images = path / "images"
    if images.is_dir():
        names = [p.name for p in images.iterdir() if p.is_dir()]
    else:
        videos = path / "videos"
        names = [p.stem for p in videos.iterdir() if p.suffix.lower() in VIDEO_SUFFIXES] if videos.is_dir() else []
    if not names:
        raise SessionError("no cameras: expected images/<camera>/ folders or videos/<camera>.<mp4|avi|mkv|mov>",
                           path=path)
    return tuple(sorted(names, key=natural_key))


class Recording:
    """Frames of every camera of a recording; use as a context manager."""

    def __init__(self, path: str | Path, *, cameras: Sequence[str] | None = None) -> None:
        self.path = Path(path)
        available = recording_cameras(self.path)
        if cameras:
            unknown = [c for c in cameras if c not in available]
            if unknown:
                raise SessionError(f"camera {unknown[0]!r} is not in the recording; cameras: {', '.join(available)}",
                                   path=self.path)
        self.camera_names: tuple[str, ...] = tuple(cameras) if cameras else available
        self._sources: list[_ImageFolder | _Video] = []
        for name in self.camera_names:
            folder = self.path / "images" / name
            if folder.is_dir():
                self._sources.append(_ImageFolder(folder))
                continue
            videos = [self.path / "videos" / f"{name}{s}" for s in VIDEO_SUFFIXES]
            found = next((v for v in videos if v.is_file()), None)
            if found is None:
                raise SessionError(f"camera {name!r} has neither images nor a video", path=self.path)
            self._sources.append(_Video(found))
        self.n_frames = min(s.n_frames for s in self._sources)

    def sizes_px(self) -> tuple[tuple[int, int], ...]:
        return tuple(tuple(s.size_px()) for s in self._sources)  # type: ignore[misc]

    def read(self, camera: int, frame: int) -> Image:
        """RGB image ``(H, W, 3)`` of one camera and frame."""
        return self._sources[camera].read(frame)

    def close(self) -> None:
        for source in self._sources:
            source.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
