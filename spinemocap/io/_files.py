"""What every reader of a user's file does: bounded reads, one-line messages for bad content.

Each reader raises its own :class:`~spinemocap.errors.SpinemocapError` subclass (its exit code),
so the helpers take that class and a short name of the file kind for the messages.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from spinemocap.errors import SpinemocapError

Model = TypeVar("Model", bound=BaseModel)


def read_bytes_limited(path: Path, *, max_bytes: int, error: type[SpinemocapError], kind: str) -> bytes:
    """The file's bytes; a missing, unreadable or over-``max_bytes`` file raises ``error`` naming it."""
    try:
        size = path.stat().st_size
        if size > max_bytes:
            raise error(f"file is {size} bytes, too large for a {kind} (at most {max_bytes})", path=path)
        return path.read_bytes()
    except OSError as exc:
        raise error(f"cannot read: {exc.strerror or exc}", path=path) from None


def read_text_limited(path: Path, *, max_bytes: int, error: type[SpinemocapError], kind: str) -> str:
    """:func:`read_bytes_limited` decoded as UTF-8 (other encodings raise ``error``)."""
    raw = read_bytes_limited(path, max_bytes=max_bytes, error=error, kind=kind)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise error("not UTF-8 text", path=path) from None


def validation_message(exc: ValidationError, *, prefix: str = "") -> str:
    """``where: what`` of the first problem pydantic found (``prefix`` goes before the location).

    Keys with odd characters are shown with ``repr()``: a newline in a key must not break the
    one-line message.
    """
    first = exc.errors()[0]
    where = ".".join(str(p) if str(p).isprintable() else repr(p) for p in first["loc"])
    return f"{prefix + where if where else prefix + '(top level)'}: {first['msg']}"


def load_npz_with_meta(raw: bytes, meta_model: type[Model], *, path: Path, error: type[SpinemocapError],
                       kind: str) -> tuple[Model, dict[str, np.ndarray[Any, Any]]]:
    """Decode a spinemocap ``.npz`` (arrays + a JSON ``meta`` entry) and validate its meta.

    Returns the validated meta and every array by name; a file that is no such archive, lacks
    ``meta`` or has an invalid one raises ``error`` naming ``path``.
    """
    try:
        archive = np.load(io.BytesIO(raw), allow_pickle=False)
        entries = {name: archive[name] for name in archive.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError, KeyError, AttributeError) as exc:
        raise error(f"not a spinemocap {kind} (.npz): {exc}", path=path) from None
    if "meta" not in entries:
        raise error(f"not a spinemocap {kind}: no 'meta' entry", path=path)
    try:
        meta = meta_model.model_validate_json(entries.pop("meta").tobytes())
    except ValidationError as exc:
        raise error(validation_message(exc, prefix="meta."), path=path) from None
    return meta, entries
