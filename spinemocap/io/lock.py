"""A lock on an output, so that two runs writing one track do not both work.

``output_lock(TRACK)`` holds an exclusive ``flock`` on ``TRACK.lock`` (beside the output) for the
duration of the run and writes the holder's process id into it. A second run on the same output
fails at once with :class:`~spinemocap.errors.OutputError` naming that process. The operating
system drops the lock when its holder dies (even by ``kill -9``), so a stale lock file never
blocks a rerun. On systems without ``fcntl`` (Windows) no lock is taken.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from spinemocap.errors import OutputError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]


def lock_path_of(output: Path) -> Path:
    return output.with_name(output.name + ".lock")


@contextmanager
def output_lock(output: str | Path) -> Iterator[None]:
    """Hold the lock of ``output`` (see the module docstring)."""
    if fcntl is None:  # pragma: no cover
        yield
        return
    output = Path(output)
    path = lock_path_of(output)
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
        except OSError as exc:
            raise OutputError(f"cannot create the lock file {path.name}: {exc.strerror or exc}", path=output) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.read(fd, 32).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise OutputError(f"another spinemocap run (process {holder}) is writing this output; wait for it "
                              f"to finish or stop it", path=output) from None
        try:  # the previous holder may have removed the file between our open and flock: retry
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode("ascii"))
        yield
    finally:
        with suppress(OSError):
            path.unlink()
        os.close(fd)
