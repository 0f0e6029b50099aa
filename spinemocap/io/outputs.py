"""Checking output paths before any work starts (every command that writes calls these).

A command that would fail only when it writes — after minutes of tracking — checks its outputs
first: a file output must not be a folder and must have a writable folder above it; a folder
output must not be a file; two outputs of one command must not be the same path. Problems raise
:class:`~spinemocap.errors.OutputError` (exit 13) naming the option and the path. Nothing is
created here: folders that do not exist yet are made when the result is written.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from spinemocap.errors import OutputError


def _nearest_existing(path: Path) -> Path:
    """``path`` or its closest ancestor that exists (symlinks followed)."""
    current = path.absolute()
    while not current.exists() and current != current.parent:
        current = current.parent
    return current


def _check_parent(path: Path, option: str) -> None:
    anchor = _nearest_existing(path.parent)
    if not anchor.is_dir():
        raise OutputError(f"{option}: {anchor} is a file, so nothing can be written under it", path=path)
    if not os.access(anchor, os.W_OK | os.X_OK):
        raise OutputError(f"{option}: the folder {anchor} is not writable", path=path)


def check_output_file(path: str | Path, *, option: str) -> Path:
    """Check that a file can be written at ``path`` (it may exist; it is replaced atomically)."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{option}: is a folder; give a file name", path=path)
    if path.is_symlink() and not path.exists():
        raise OutputError(f"{option}: is a dangling symbolic link", path=path)
    _check_parent(path, option)
    return path


def check_output_dir(path: str | Path, *, option: str) -> Path:
    """Check that a folder can be written at ``path`` (an existing folder is written into)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option}: is a file; give a folder", path=path)
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise OutputError(f"{option}: the folder is not writable", path=path)
        _check_parent(path, option)
        return path
    _check_parent(path, option)
    return path


def check_replaceable_dir(path: str | Path, *, option: str, signature: str) -> Path:
    """Check a folder output that is written as a whole (:func:`~spinemocap.io.atomic.atomic_dir`):
    it may not exist yet, be empty, or be an earlier output of the same kind (it holds
    ``signature``); a folder with other contents is never replaced."""
    path = check_output_dir(path, option=option)
    if path.is_dir():
        try:
            contents = [p.name for p in path.iterdir()]
        except OSError as exc:
            raise OutputError(f"{option}: cannot list the folder: {exc.strerror or exc}", path=path) from None
        if contents and signature not in contents:
            raise OutputError(f"{option}: the folder exists and is not an earlier output of this kind (no {signature}); "
                              "it is replaced as a whole, so give a new or empty folder", path=path)
    return path


def check_distinct(outputs: Mapping[str, Path], *, folders: frozenset[str] = frozenset()) -> None:
    """Two outputs of one command must be different paths, and no output may lie inside an output
    folder (option names in ``folders``), which is replaced as a whole."""
    resolved = {option: Path(path).resolve() for option, path in outputs.items()}
    items = sorted(resolved.items())
    for k, (a, pa) in enumerate(items):
        for b, pb in items[k + 1:]:
            if pa == pb:
                raise OutputError(f"{a} and {b} name the same path; give each output its own", path=outputs[a])
            for folder, inner, other in ((a, pb, b), (b, pa, a)):
                if folder in folders and resolved[folder] in inner.parents:
                    raise OutputError(f"{other} lies inside the {folder} folder, which is written as a whole",
                                      path=outputs[other])
