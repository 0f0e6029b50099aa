"""Session folders (docs/data_model.md#session-folder): calibration plus one video or image folder per camera.

::

    SESSION/
      calibration.toml
      videos/<camname>.<mp4|avi|mkv|mov>      or
      images/<camname>/<frame>.<png|jpg>       (sorted numerically)

Frames are streamed: nothing loads a whole video. A frame that cannot be decoded raises
:class:`FrameReadError` for that frame only; a session that is wrong as a whole (no calibration, a
camera without media, frame counts that differ, image size ≠ calibration size) fails at once with
:class:`~spinemocap.errors.SessionError`.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from spinemocap.config import TrackConfig
from spinemocap.errors import SessionError
from spinemocap.geometry import Rig
from spinemocap.io.calibration import calibration_rate_hz, calibration_warnings, read_calibration

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MAX_FRAMES = 10_000_000
Image = NDArray[np.uint8]


class FrameReadError(SessionError):
    """One frame of one camera could not be read; the run records the frame as failed."""


def _frame_number(path: Path) -> int | None:
    digits = re.findall(r"\d+", path.stem)
    return int(digits[-1]) if digits else None


def _rgb(bgr: Image) -> Image:
    """OpenCV's BGR → RGB, contiguous (cvtColor: ~30× faster than a numpy copy of ``[..., ::-1]``)."""
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


class _ImageFolder:
    def __init__(self, folder: Path) -> None:
        self.folder = folder
        try:
            files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
        except OSError as exc:
            raise SessionError(f"cannot list the camera folder: {exc.strerror or exc}", path=folder) from None
        numbered = [(n, p) for p in files if (n := _frame_number(p)) is not None]
        if len(numbered) != len(files):
            bad = next(p for p in files if _frame_number(p) is None)
            raise SessionError("image file name has no frame number", path=bad)
        numbered.sort(key=lambda item: item[0])
        numbers = [n for n, _ in numbered]
        if len(set(numbers)) != len(numbers):
            raise SessionError("two images have the same frame number", path=folder)
        self.frame_numbers = numbers
        self.files = [p for _, p in numbered]

    @property
    def n_frames(self) -> int:
        return len(self.files)

    def read(self, index: int) -> Image:
        path = self.files[index]
        try:
            data = np.fromfile(path, dtype=np.uint8)
        except OSError as exc:  # permission, vanished file, I/O error: this frame fails, the run goes on
            raise FrameReadError(f"cannot read image: {exc.strerror or exc}", path=path) from None
        image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
        if image is None:
            raise FrameReadError("cannot decode image", path=path)
        return _rgb(image)

    def size_px(self) -> tuple[int, int]:
        """The size of the first image that can be read (an unreadable frame fails only itself)."""
        first: FrameReadError | None = None
        for index in range(self.n_frames):
            try:
                image = self.read(index)
            except FrameReadError as error:
                first = first or error
                continue
            return image.shape[1], image.shape[0]
        raise SessionError(f"no image of this camera can be read ({first.message if first else 'none'})",
                           path=self.folder)

    def close(self) -> None:
        return None


class _Video:
    def __init__(self, path: Path) -> None:
        self.path = path
        self._capture = cv2.VideoCapture(str(path))
        if not self._capture.isOpened():
            raise SessionError("cannot open video (unreadable or unsupported codec)", path=path)
        count = int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT))
        if count <= 0 or count > MAX_FRAMES:
            raise SessionError(f"video reports an implausible frame count ({count})", path=path)
        self._n_frames = count
        self._next = 0
        self.fps = float(self._capture.get(cv2.CAP_PROP_FPS))

    @property
    def n_frames(self) -> int:
        return self._n_frames

    def read(self, index: int) -> Image:
        if index != self._next:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, frame = self._capture.read()
        self._next = index + 1
        if not ok or frame is None:
            self._next = -1
            raise FrameReadError(f"cannot decode frame {index}", path=self.path)
        return _rgb(frame)

    def size_px(self) -> tuple[int, int]:
        return (int(self._capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(self._capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))

    def close(self) -> None:
        self._capture.release()


@dataclass(frozen=True, slots=True)
class SessionInfo:
    path: Path
    camera_names: tuple[str, ...]
    n_frames: int
    media: tuple[Path, ...]
    kind: str  # "images" or "videos"


class Session:
    """An open session. Use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | Path, *, cameras: Sequence[str] | None = None, trim: bool = False,
                 calibration: str | Path | None = None, translation_unit: str = "m") -> None:
        self.path = Path(path)
        if not self.path.is_dir():
            raise SessionError("session folder not found", path=self.path)
        calib_path = Path(calibration) if calibration is not None else self.path / "calibration.toml"
        if not calib_path.is_file():
            if calibration is not None:  # the file the user named, not the session's own
                raise SessionError("calibration file not found (given with --calibration)", path=calib_path)
            raise SessionError("missing calibration.toml (the session's camera calibration)", path=self.path)
        rig = read_calibration(calib_path, translation_unit=translation_unit)  # type: ignore[arg-type]
        self.calibration_path = calib_path
        self.translation_unit = translation_unit
        self.calibrated_names: tuple[str, ...] = rig.names
        """Every camera of the calibration (``rig`` holds those selected with ``cameras``)."""
        if cameras:
            unknown = [c for c in cameras if c not in rig.names]
            if unknown:
                raise SessionError(f"camera {unknown[0]!r} is not in the calibration; cameras: {', '.join(rig.names)}",
                                   path=calib_path)
            rig = rig.subset(cameras)
        self.rig: Rig = rig
        self._calibration_rate_hz = calibration_rate_hz(calib_path)
        self._sources = [self._open_source(name) for name in rig.names]
        counts = [s.n_frames for s in self._sources]
        self.frame_counts: dict[str, int] = dict(zip(rig.names, counts, strict=True))
        """Frames per camera (they differ only with ``trim``: then ``n_frames`` is the smallest)."""
        if len(set(counts)) > 1:
            if not trim:
                detail = ", ".join(f"{n}: {c}" for n, c in zip(rig.names, counts, strict=True))
                raise SessionError(f"cameras have different frame counts ({detail}); pass --trim to use the shortest",
                                   path=self.path)
        self.n_frames = min(counts)
        folders = [s for s in self._sources if isinstance(s, _ImageFolder)]
        if len(folders) == len(self._sources) and not trim:
            reference = folders[0].frame_numbers
            for name, folder in zip(rig.names, folders, strict=True):
                if folder.frame_numbers != reference:
                    raise SessionError(f"camera {name!r} has other frame numbers than camera {rig.names[0]!r}",
                                       path=folder.folder)
        for cam, source in zip(rig, self._sources, strict=True):
            size = source.size_px()
            if tuple(size) != tuple(cam.size_px):
                where = source.folder if isinstance(source, _ImageFolder) else source.path
                raise SessionError(f"image size {size[0]}×{size[1]} differs from the calibration's "
                                   f"{cam.size_px[0]}×{cam.size_px[1]} for camera {cam.name!r}", path=where)

    def _open_source(self, name: str) -> _ImageFolder | _Video:
        folder = self.path / "images" / name
        if folder.is_dir():
            source = _ImageFolder(folder)
            if source.n_frames == 0:
                raise SessionError(f"camera {name!r} has no images", path=folder)
            return source
        for suffix in VIDEO_SUFFIXES:
            for candidate in (self.path / "videos" / f"{name}{suffix}", self.path / "videos" / f"{name}{suffix.upper()}"):
                if candidate.is_file():
                    return _Video(candidate)
        raise SessionError(f"camera {name!r} has neither images/{name}/ nor videos/{name}.<mp4|avi|mkv|mov>",
                           path=self.path)

    @property
    def camera_names(self) -> tuple[str, ...]:
        return self.rig.names

    @property
    def info(self) -> SessionInfo:
        media = tuple(s.folder if isinstance(s, _ImageFolder) else s.path for s in self._sources)
        kind = "images" if all(isinstance(s, _ImageFolder) for s in self._sources) else "videos"
        return SessionInfo(self.path, self.camera_names, self.n_frames, media, kind)

    def uncalibrated_media(self) -> list[Path]:
        """Camera folders and videos in the session whose name no camera of the calibration has (not used)."""
        found: list[Path] = []
        images = self.path / "images"
        if images.is_dir():
            found += [p for p in sorted(images.iterdir()) if p.is_dir() and p.name not in self.calibrated_names]
        videos = self.path / "videos"
        if videos.is_dir():
            found += [p for p in sorted(videos.iterdir()) if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES
                      and p.stem not in self.calibrated_names]
        return found

    @property
    def video_rates_hz(self) -> dict[str, float]:
        """The frame rate each video's header states (cameras with videos and a rate only)."""
        return {name: s.fps for name, s in zip(self.rig.names, self._sources, strict=True)
                if isinstance(s, _Video) and s.fps > 0}

    @property
    def fps(self) -> float | None:
        """Frame rate: the calibration's ``[metadata] fps``, else the videos' headers, else None."""
        if self._calibration_rate_hz is not None:
            return self._calibration_rate_hz
        rates = [s.fps for s in self._sources if isinstance(s, _Video) and s.fps > 0]
        return rates[0] if rates else None

    def read_frame(self, index: int) -> tuple[Image, ...]:
        """RGB images ``(H, W, 3)`` of every camera for session frame ``index``."""
        if not 0 <= index < self.n_frames:
            raise SessionError(f"frame {index} is outside 0..{self.n_frames - 1}", path=self.path)
        images = tuple(source.read(index) for source in self._sources)
        for cam, source, image in zip(self.rig, self._sources, images, strict=True):
            if image.shape[1::-1] != tuple(cam.size_px):  # one image of another size fails its frame only
                where = source.files[index] if isinstance(source, _ImageFolder) else source.path
                raise FrameReadError(f"image is {image.shape[1]}×{image.shape[0]} px, the calibration's camera "
                                     f"{cam.name!r} is {cam.size_px[0]}×{cam.size_px[1]}", path=where)
        return images

    def iter_frames(self, frames: Sequence[int]) -> Iterator[tuple[int, tuple[Image, ...] | FrameReadError]]:
        """Stream ``(index, images)`` — or ``(index, error)`` for a frame that cannot be read."""
        for index in frames:
            try:
                yield index, self.read_frame(index)
            except FrameReadError as error:
                yield index, error

    def close(self) -> None:
        for source in self._sources:
            source.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def log_session(session: Session, *, fps_option: float | None = None) -> None:
    """Log what a session holds, and warn about what of it is not used or disagrees.

    Called once by the commands that run over a session (a run opens it many times, once per chunk).
    """
    info = session.info
    log.debug("session %s: %s of cameras %s, %d frames; calibration %s (translations in %s)", info.path, info.kind,
              ", ".join(info.camera_names), info.n_frames, session.calibration_path, session.translation_unit)
    for message in calibration_warnings(session.calibration_path):
        log.warning("%s", message)
    for media in session.uncalibrated_media():
        log.warning("session %s: %s has no camera in the calibration; it is not used", info.path,
                    media.relative_to(info.path))
    counts = session.frame_counts
    if len(set(counts.values())) > 1:
        log.info("cameras have different frame counts (%s); --trim: using the first %d",
                 ", ".join(f"{k}: {v}" for k, v in counts.items()), info.n_frames)
    rates = session.video_rates_hz
    if fps_option is not None:
        log.debug("frame rate %g Hz from --fps (session: %s)", fps_option,
                  "none" if session.fps is None else f"{session.fps:g} Hz")
    elif len({round(r, 3) for r in rates.values()}) > 1:
        log.warning("the videos state different frame rates (%s); using %g Hz (give the right one with --fps)",
                    ", ".join(f"{k}: {v:g} Hz" for k, v in rates.items()), session.fps)
    elif rates and session.fps is not None and abs(next(iter(rates.values())) - session.fps) > 1e-3:
        log.warning("the calibration states %g Hz but the videos %g Hz; using the calibration's (override with "
                    "--fps)", session.fps, next(iter(rates.values())))


def open_session(path: str | Path, **options: object) -> Session:
    """Open and validate a session folder; see :class:`Session` for options."""
    return Session(path, **options)  # type: ignore[arg-type]


def open_session_for(path: str | Path, config: TrackConfig) -> Session:
    """Open a session as a tracking configuration selects it (cameras, trim, calibration, translation unit)."""
    return Session(path, cameras=config.cameras, trim=config.trim, calibration=config.calibration,
                   translation_unit=config.translation_unit)
