"""What every reader of a user's file does: bounded reads, one-line messages for bad content.

Each reader raises its own :class:`~spinemocap.errors.SpinemocapError` subclass (its exit code),
so the helpers take that class and a short name of the file kind for the messages.
"""

from __future__ import annotations

import io
import zipfile
import zlib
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


_NPY_HEADER_BYTES = 65_536
"""Room for an ``.npy`` header beside the data when bounding a member's size."""


def array_bytes_bound(shape: tuple[int, ...], itemsize: int = 8) -> int:
    """Most bytes an ``.npy`` member of ``shape`` may take (data at ``itemsize`` plus a header)."""
    return int(np.prod(shape, dtype=np.int64)) * itemsize + _NPY_HEADER_BYTES


class NpzReader:
    """A spinemocap ``.npz`` read member by member: only members asked for, each bounded in size.

    Nothing else in the archive is decompressed (an extra member cannot exhaust memory), and every
    way a damaged archive can fail (bad zip structure, bad deflate stream, encryption, an unknown
    compression method, a bad ``.npy`` header, pickled objects) raises ``error`` naming the file.
    """

    def __init__(self, raw: bytes, *, path: Path, error: type[SpinemocapError], kind: str) -> None:
        self.path = path
        self.error = error
        self.kind = kind
        try:
            self._zip = zipfile.ZipFile(io.BytesIO(raw))
            self._names = set(self._zip.namelist())
        except (zipfile.BadZipFile, zipfile.LargeZipFile, ValueError, OSError, EOFError, KeyError,
                NotImplementedError, RuntimeError, UnicodeDecodeError) as exc:
            raise error(f"not a spinemocap {kind} (.npz): {exc}", path=path) from None

    def has(self, name: str) -> bool:
        return f"{name}.npy" in self._names

    def array(self, name: str, *, max_bytes: int) -> np.ndarray[Any, Any]:
        """The array ``name``; a missing member, or one over ``max_bytes`` uncompressed, raises."""
        member = f"{name}.npy"
        if member not in self._names:
            raise self.error(f"missing array {name!r}", path=self.path)
        info = self._zip.getinfo(member)
        if info.flag_bits & 0x1:
            raise self.error(f"array {name!r} is encrypted", path=self.path)
        if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
            raise self.error(f"array {name!r} uses an unsupported compression method ({info.compress_type})",
                             path=self.path)
        if info.file_size > max_bytes:
            raise self.error(f"array {name!r} is {info.file_size} bytes uncompressed, more than its shape allows "
                             f"({max_bytes})", path=self.path)
        try:
            with self._zip.open(info) as handle:
                data = handle.read(max_bytes + 1)
        except (zipfile.BadZipFile, zlib.error, OSError, EOFError, ValueError, NotImplementedError,
                RuntimeError) as exc:
            raise self.error(f"array {name!r} is damaged: {exc}", path=self.path) from None
        if len(data) > max_bytes:
            raise self.error(f"array {name!r} decompresses to more than {max_bytes} bytes", path=self.path)
        try:
            return np.lib.format.read_array(io.BytesIO(data), allow_pickle=False)
        except (ValueError, OSError, EOFError, TypeError, SyntaxError, MemoryError, OverflowError) as exc:
            raise self.error(f"array {name!r} is not a valid .npy array: {_first_line(exc)}", path=self.path) from None

    def meta(self, model: type[Model], *, max_bytes: int) -> Model:
        """The ``meta`` member (UTF-8 JSON bytes) validated against ``model``."""
        if not self.has("meta"):
            raise self.error(f"not a spinemocap {self.kind}: no 'meta' entry", path=self.path)
        raw = self.array("meta", max_bytes=max_bytes)
        if raw.dtype != np.uint8 or raw.ndim != 1:
            raise self.error("meta: expected UTF-8 JSON bytes (1-D uint8)", path=self.path)
        try:
            return model.model_validate_json(raw.tobytes())
        except ValidationError as exc:
            raise self.error(validation_message(exc, prefix="meta."), path=self.path) from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def integer_array(array: np.ndarray[Any, Any], name: str, *, path: Path, error: type[SpinemocapError],
                  dtype: Any, low: int | None = None, high: int | None = None) -> np.ndarray[Any, Any]:
    """``array`` as ``dtype`` if it holds integers in ``[low, high]``; otherwise raise ``error``."""
    if array.dtype.kind not in "iub" or array.dtype == np.bool_:
        raise error(f"array {name!r} must hold integers, not {array.dtype}", path=path)
    if array.size:
        lo, hi = int(array.min()), int(array.max())
        info = np.iinfo(dtype)
        low = info.min if low is None else max(low, info.min)
        high = info.max if high is None else min(high, info.max)
        if lo < low or hi > high:
            raise error(f"array {name!r} has values {lo}..{hi}, outside {low}..{high}", path=path)
    return array.astype(dtype, copy=False)


def float_array(array: np.ndarray[Any, Any], name: str, *, path: Path, error: type[SpinemocapError],
                non_negative: bool = False) -> np.ndarray[Any, Any]:
    """``array`` as float64 if it holds finite numbers or NaN (and ≥ 0 if asked); otherwise raise."""
    if array.dtype.kind not in "fiu":
        raise error(f"array {name!r} must hold numbers, not {array.dtype}", path=path)
    values = array.astype(np.float64, copy=False)
    if np.isinf(values).any():
        raise error(f"array {name!r} holds infinite values", path=path)
    if non_negative and (values[~np.isnan(values)] < 0).any():
        raise error(f"array {name!r} holds negative values", path=path)
    return values
