"""Fuzzing the ``.npz`` readers: track files, detections files, resume chunks and tape colour models.

Each gets byte mutations of a valid file (flips, cuts, inserted junk: reaching the zip, deflate and
``.npy`` layers), archives with entries replaced by junk arrays of other dtypes, shapes and values,
and extra members. A reader may succeed; if it raises, it must be its own error type with a
one-line message naming the file (the chunk loader never raises: a bad chunk is recomputed). A
track that is read must hold valid values. ``filterwarnings = error`` makes numpy warnings fail.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spinemocap.errors import InputError, TrackFileError
from spinemocap.io.calibration import read_calibration
from spinemocap.io.detections import (
    DetectionsMeta,
    build_detections,
    read_detections,
    write_detections,
)
from spinemocap.io.track import FrameRecord, Track, make_meta, read_track, write_track
from spinemocap.layout import kinesio_layout
from spinemocap.pipeline import ChunkResult
from spinemocap.tracking import _load_chunk, _save_chunk
from spinemocap.types import Dots2D, DotStatus, FrameDetections

FUZZ = settings(max_examples=int(os.environ.get("SPINEMOCAP_FUZZ_EXAMPLES", "150")), deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
LAYOUT = kinesio_layout(3)
T, D = 3, LAYOUT.n_dots
FINGERPRINT = "ab" * 32


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    from test_fuzz import VALID_CALIBRATION

    work = tmp_path_factory.mktemp("archives")
    (work / "c.toml").write_text(VALID_CALIBRATION)
    rig = read_calibration(work / "c.toml")
    rng = np.random.default_rng(0)
    positions = rng.normal(size=(T, D, 3))
    status = rng.integers(0, 5, size=(T, D)).astype(np.int8)
    records = [FrameRecord(frame=f, state="ok") for f in range(T)]
    meta = make_meta(session="s", rate_hz=100.0, up_axis="z", layout=LAYOUT, rig=rig, config={}, frames=records)
    track = Track(meta=meta, frames=np.arange(T, dtype=np.int64), positions_m=positions, status=status,
                  n_cams=np.full((T, D), 2, np.int16), residual_px=np.full((T, D), 0.1),
                  residual_mm=np.full((T, D), 0.2))
    write_track(work / "t.npz", track)
    dets = [FrameDetections((Dots2D(rng.uniform(0, 100, (2, 2)), np.full(2, 5.0), np.full(2, 0.9)), Dots2D.empty()),
                            (None, None)) for _ in range(T)]
    dmeta = DetectionsMeta(spinemocap_version="0", session="s", camera_names=["A", "B"],
                           image_sizes_px=[(1920, 1080)] * 2, tape_detector="classical", dot_detector="centroid")
    write_detections(work / "d.npz", build_detections(dmeta, list(range(T)), dets))
    chunk = ChunkResult(np.arange(T, dtype=np.int64), positions, status, np.full((T, D), 2, np.int16),
                        np.full((T, D), 0.1), np.full((T, D), 0.2),
                        tuple({"frame": f, "state": "ok", "reason": "", "diagnostics": {}, "timings_s": {}}
                              for f in range(T)))
    _save_chunk(work / "chunk.npz", chunk, FINGERPRINT)
    from spinemocap_detectors.colour import ColourLut, save_colour_lut

    save_colour_lut(work / "lut.npz", ColourLut(np.zeros(1 << 12, bool), 4, "test"))
    return {name: (work / f"{name}.npz").read_bytes() for name in ("t", "d", "chunk", "lut")}


mutations = st.lists(st.tuples(st.sampled_from(["flip", "cut", "insert", "zero"]), st.integers(0, 10**6),
                               st.binary(min_size=1, max_size=8)), min_size=1, max_size=4)


def _mutate(raw: bytes, ops: list[tuple[str, int, bytes]]) -> bytes:
    data = bytearray(raw)
    for op, at, junk in ops:
        k = at % max(len(data), 1)
        if op == "flip" and data:
            data[k] ^= junk[0] or 1
        elif op == "cut":
            del data[k:]
        elif op == "insert":
            data[k:k] = junk
        elif op == "zero":
            data[k:k + len(junk)] = bytes(len(data[k:k + len(junk)]))
    return bytes(data)


junk_arrays = st.one_of(
    st.just(np.array(["a", "b"])), st.just(np.array([2, 0, -5])), st.just(np.array([[7] * D] * T, np.int8)),
    st.just(np.full((T, D, 3), np.inf)), st.just(np.zeros((0,))), st.just(np.zeros((T, D + 1))),
    st.just(np.array([1.5, 2.5, 3.5])), st.just(np.array([True, False, True])), st.just(np.zeros((2, 2, 2, 2))),
    st.just(np.array([2**40, 2**41, 2**42])), st.just(np.full((T, D), -1, np.int64)),
    st.just(np.frombuffer(b'{"format": 1}', np.uint8)), st.just(np.frombuffer(b"\xff\xfe", np.uint8)),
    st.just(np.array([[1 + 2j] * D] * T)), st.just(np.full((T, D), np.nan)),
)


def _replace(raw: bytes, name: str, value: np.ndarray | None, extra: bool) -> bytes:
    with np.load(io.BytesIO(raw)) as data:
        entries: dict[str, Any] = {k: data[k] for k in data.files}
    if value is None:
        entries.pop(name, None)
    else:
        entries[name] = value
    if extra:
        entries["extra"] = np.zeros(1 << 20, np.uint8)  # a member no reader may decompress
    out = io.BytesIO()
    np.savez_compressed(out, **entries)
    return out.getvalue()


def _member_names(raw: bytes) -> list[str]:
    return [n[:-4] for n in zipfile.ZipFile(io.BytesIO(raw)).namelist()]


def _check_error(exc: Exception, path: Path) -> None:
    assert "\n" not in str(exc)
    assert str(path) in str(exc)


def _read_track_checked(path: Path) -> None:
    try:
        track = read_track(path)
    except TrackFileError as exc:
        _check_error(exc, path)
        return
    assert np.all((track.status >= 0) & (track.status < len(DotStatus)))
    assert np.all(np.diff(track.frames) > 0) and np.all(track.frames >= 0)
    assert not np.isinf(track.positions_m).any() and np.isfinite(track.meta.rate_hz)
    assert track.layout.labels == tuple(track.meta.labels)


def _read_detections_checked(path: Path) -> None:
    try:
        read_detections(path)
    except InputError as exc:
        _check_error(exc, path)


def _load_chunk_checked(path: Path) -> None:
    chunk = _load_chunk(path, fingerprint=FINGERPRINT, frames=list(range(T)), n_dots=D)
    if chunk is None:
        assert not path.exists()  # removed, to be recomputed
    else:
        assert chunk.positions_m.shape == (T, D, 3) and list(chunk.frames) == list(range(T))
        assert np.all((chunk.status >= 0) & (chunk.status < len(DotStatus)))


def _load_lut_checked(path: Path) -> None:
    from spinemocap_detectors.colour import load_colour_lut

    try:
        load_colour_lut(path)
    except InputError as exc:
        _check_error(exc, path)


READERS = {"t": _read_track_checked, "d": _read_detections_checked, "chunk": _load_chunk_checked,
           "lut": _load_lut_checked}


@pytest.mark.parametrize("kind", sorted(READERS))
def test_valid_files_are_read(files: dict[str, bytes], tmp_path: Path, kind: str) -> None:
    path = tmp_path / "x.npz"
    path.write_bytes(files[kind])
    READERS[kind](path)
    if kind == "chunk":
        assert _load_chunk(path, fingerprint=FINGERPRINT, frames=list(range(T)), n_dots=D) is not None
    if kind == "t":
        read_track(path)


@pytest.mark.parametrize("kind", sorted(READERS))
@FUZZ
@given(ops=mutations)
def test_byte_mutations(files: dict[str, bytes], tmp_path: Path, kind: str, ops: list[tuple[str, int, bytes]]) -> None:
    path = tmp_path / "x.npz"
    path.write_bytes(_mutate(files[kind], ops))
    READERS[kind](path)


@pytest.mark.parametrize("kind", sorted(READERS))
@FUZZ
@given(data=st.data(), extra=st.booleans())
def test_junk_members(files: dict[str, bytes], tmp_path: Path, kind: str, data: st.DataObject, extra: bool) -> None:
    raw = files[kind]
    name = data.draw(st.sampled_from(_member_names(raw)))
    value = data.draw(st.none() | junk_arrays)
    path = tmp_path / "x.npz"
    path.write_bytes(_replace(raw, name, value, extra))
    READERS[kind](path)


@pytest.mark.parametrize("kind", ["t", "chunk"])
@FUZZ
@given(edit=st.sampled_from(["rate_inf", "rate_neg", "frames_str", "labels", "state", "records_frames"]))
def test_meta_edits(files: dict[str, bytes], tmp_path: Path, kind: str, edit: str) -> None:
    raw = files[kind]
    member = "meta" if kind == "t" else "records"
    with np.load(io.BytesIO(raw)) as archive:
        doc = json.loads(archive[member].tobytes())
    frames = doc["frames"] if kind == "t" else doc
    if edit == "rate_inf" and kind == "t":
        doc["rate_hz"] = float("inf")
    elif edit == "rate_neg" and kind == "t":
        doc["rate_hz"] = -5
    elif edit == "frames_str":
        frames[0]["frame"] = "zero"
    elif edit == "labels" and kind == "t":
        doc["labels"] = doc["labels"][::-1]
    elif edit == "state":
        frames[-1]["state"] = "maybe"
    else:
        frames[0]["frame"] = 7
    path = tmp_path / "x.npz"
    path.write_bytes(_replace(raw, member, np.frombuffer(json.dumps(doc).encode(), np.uint8), False))
    READERS[kind](path)
    if kind == "t" and edit in ("rate_inf", "rate_neg", "frames_str", "labels", "state", "records_frames"):
        with pytest.raises(TrackFileError):
            read_track(path)


def test_an_extra_huge_member_is_never_decompressed(files: dict[str, bytes], tmp_path: Path) -> None:
    with np.load(io.BytesIO(files["t"])) as data:
        entries = {k: data[k] for k in data.files}
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, value in entries.items():
            buffer = io.BytesIO()
            np.save(buffer, value)
            archive.writestr(f"{name}.npy", buffer.getvalue())
        with archive.open("bomb.npy", "w", force_zip64=True) as bomb:
            block = bytes(1 << 20)
            for _ in range(1024):  # 1 GiB of zeros, ~1 MB compressed
                bomb.write(block)
    path = tmp_path / "bomb.npz"
    path.write_bytes(out.getvalue())
    import resource

    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    read_track(path)
    assert (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024 < 200
