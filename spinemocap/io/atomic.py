"""Atomic, durable writes: write beside the target, fsync, rename, fsync the folder.

A reader sees the old file or the new one, never a mix, even after a power loss (the data and
the rename are on disk before the call returns). Temporary names carry the writer's process id
(``.<name>.<pid>.<random>.part``); a temporary left by a killed writer (its process is gone) is
removed by the next write of the same target. :func:`atomic_dir` does the same for a folder.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

_FILE_SUFFIX = ".part"
_DIR_SUFFIXES = (".partdir", ".old")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _sweep_stale(target: Path, suffixes: tuple[str, ...]) -> None:
    """Remove temporaries of ``target`` whose writer process no longer exists."""
    prefix = f".{target.name}."
    try:
        siblings = list(target.parent.iterdir())
    except OSError:
        return
    for sibling in siblings:
        name = sibling.name
        if not name.startswith(prefix) or not any(suffix in name for suffix in suffixes):
            continue
        pid_text = name[len(prefix):].split(".", 1)[0]
        if not pid_text.isdigit() or _alive(int(pid_text)):
            continue
        with suppress(OSError):
            if sibling.is_dir() and not sibling.is_symlink():
                shutil.rmtree(sibling)
            else:
                sibling.unlink()


def fsync_path(path: Path) -> None:
    """Flush a file's or folder's data to disk (folders: where supported)."""
    flags = os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() and hasattr(os, "O_DIRECTORY") else 0)
    try:
        fd = os.open(path, flags)
    except OSError:
        return  # e.g. folders on Windows
    try:
        with suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def _writable(target: Path) -> Iterator[None]:
    """Turn an OS error while making the temporary beside ``target`` into an :class:`OutputError` naming it
    (a folder that refuses new files although its permissions allow them: /proc, a full disk, …)."""
    try:
        yield
    except OSError as exc:
        from spinemocap.errors import OutputError

        raise OutputError(f"cannot write here: {exc.strerror or exc}", path=target) from None


@contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; on success it replaces ``target`` durably."""
    target = Path(target)
    with _writable(target):
        target.parent.mkdir(parents=True, exist_ok=True)
        _sweep_stale(target, (_FILE_SUFFIX,))
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=_FILE_SUFFIX,
                                        dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    # mkstemp makes the file 0600; give the result the mode a plain open() would (0666 & ~umask).
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        yield tmp
        fsync_path(tmp)
        os.replace(tmp, target)
        fsync_path(target.parent)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextmanager
def atomic_dir(target: str | Path) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``target``; on success it replaces ``target`` as a whole.

    On failure (or Ctrl-C) the temporary folder is removed and ``target`` is as it was: no mix of
    old and new files, no empty folder.
    """
    target = Path(target)
    with _writable(target):
        target.parent.mkdir(parents=True, exist_ok=True)
        _sweep_stale(target, _DIR_SUFFIXES)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.{os.getpid()}.", suffix=_DIR_SUFFIXES[0],
                                    dir=target.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        for file in tmp.rglob("*"):
            if file.is_file():
                fsync_path(file)
        old: Path | None = None
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.{os.getpid()}.", suffix=_DIR_SUFFIXES[1],
                                        dir=target.parent))
            os.replace(target, old / "previous")
        os.replace(tmp, target)
        fsync_path(target.parent)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def write_text_atomic(target: str | Path, text: str) -> Path:
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(target)


def write_atomic(target: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp_path)`` and move the result onto ``target`` atomically."""
    with atomic_path(target) as tmp:
        write(tmp)
    return Path(target)
