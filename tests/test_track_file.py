"""The track file: round trip, atomic writes, and clear errors for damaged files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from spinemocap.errors import TrackFileError
from spinemocap.io.track import FrameRecord, Track, make_meta, read_track, write_track
from spinemocap.layout import kinesio_layout
from spinemocap.synth.observe import arc_rig


def small_track(n_frames: int = 4) -> Track:
    layout = kinesio_layout(3)
    rig = arc_rig(3, size_px=(64, 48), focal_px=80.0)
    rng = np.random.default_rng(1)
    d = layout.n_dots
    records = [FrameRecord(frame=10 + i, state="ok", diagnostics={"blobs": [7, 7, 6]}, timings_s={"fit": 0.01})
               for i in range(n_frames)]
    records[1] = FrameRecord(frame=11, state="failed", reason="no tape")
    meta = make_meta(session="/data/session", rate_hz=100.0, up_axis="z", layout=layout, rig=rig,
                     config={"mrf": "fast"}, frames=records)
    positions = rng.normal(size=(n_frames, d, 3))
    positions[1] = np.nan
    status = np.ones((n_frames, d), np.int8)
    status[1] = 0
    return Track(meta=meta, frames=np.arange(10, 10 + n_frames), positions_m=positions, status=status,
                 n_cams=np.full((n_frames, d), 3, np.int16), residual_px=rng.random((n_frames, d)),
                 residual_mm=rng.random((n_frames, d)))


def test_round_trip(tmp_path: Path) -> None:
    track = small_track()
    path = write_track(tmp_path / "t.npz", track)
    back = read_track(path)
    np.testing.assert_array_equal(back.positions_m, track.positions_m)
    np.testing.assert_array_equal(back.status, track.status)
    np.testing.assert_array_equal(back.frames, track.frames)
    assert back.meta == track.meta
    assert back.layout.labels == kinesio_layout(3).labels
    assert back.rig.names == ("cam1", "cam2", "cam3")
    np.testing.assert_allclose(back.rig[1].matrix, arc_rig(3, size_px=(64, 48), focal_px=80.0)[1].matrix)
    traj = back.trajectories
    assert traj.first_frame == 10 and traj.rate_hz == 100.0 and traj.n_frames == 4
    assert [f.frame for f in back.failed_frames] == [11]
    assert not list(tmp_path.glob("*.part"))


def test_damaged_files_give_one_clear_error(tmp_path: Path) -> None:
    good = write_track(tmp_path / "good.npz", small_track())
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[:200])
    with pytest.raises(TrackFileError, match=r"truncated\.npz: not a spinemocap track"):
        read_track(truncated)
    with pytest.raises(TrackFileError, match=r"missing\.npz: cannot read"):
        read_track(tmp_path / "missing.npz")
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(TrackFileError, match="no 'meta' entry"):
        read_track(other)
    data = dict(np.load(good))
    data["status"] = data["status"][:, :3]
    bad_shape = tmp_path / "bad_shape.npz"
    np.savez(bad_shape, **data)
    with pytest.raises(TrackFileError, match=r"array 'status' has shape \(4, 3\), expected \(4, 7\)"):
        read_track(bad_shape)
    data = dict(np.load(good))
    data["meta"] = np.frombuffer(b'{"format": "something-else"}', dtype=np.uint8)
    bad_meta = tmp_path / "bad_meta.npz"
    np.savez(bad_meta, **data)
    with pytest.raises(TrackFileError, match=r"bad_meta\.npz: meta"):
        read_track(bad_meta)


def test_a_track_without_a_frame_rate_is_version_2_and_asks_for_fps(tmp_path: Path) -> None:
    from spinemocap.errors import UsageError
    from spinemocap.io.track import TrackMeta

    rated = small_track()
    assert rated.meta.version == 1  # a track with a rate is written as before: version 1
    base = rated.meta.model_dump()
    rateless = Track(**{**{f: getattr(rated, f) for f in ("frames", "positions_m", "status", "n_cams",
                                                          "residual_px", "residual_mm")},
                        "meta": TrackMeta.model_validate({**base, "rate_hz": None, "version": 2})})
    back = read_track(write_track(tmp_path / "t.npz", rateless))
    assert back.meta.rate_hz is None and back.meta.version == 2
    with pytest.raises(UsageError, match=r"no frame rate.*--fps"):
        _ = back.trajectories
    assert back.trajectories_at(50.0).rate_hz == 50.0
    assert rated.trajectories_at(25.0).rate_hz == 25.0  # a given rate overrides the track's
    # validation stays strict: null only in version 2, never 0 or infinite
    with pytest.raises(ValueError, match="version 2"):
        TrackMeta.model_validate({**base, "rate_hz": None, "version": 1})
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError):
            TrackMeta.model_validate({**base, "rate_hz": bad})
    assert make_meta(session="s", rate_hz=None, up_axis="z", layout=kinesio_layout(3),
                     rig=arc_rig(3, size_px=(64, 48), focal_px=80.0), config={}, frames=[]).version == 2


def test_a_rated_track_is_written_exactly_as_version_1_was(tmp_path: Path) -> None:
    """The meta JSON of a track with a rate keeps version 1's keys, order and values."""
    import json

    path = write_track(tmp_path / "rated.npz", small_track())
    with np.load(path) as data:
        meta = json.loads(data["meta"].tobytes())
    assert list(meta) == ["format", "version", "spinemocap_version", "session", "rate_hz", "up_axis", "labels",
                          "layout_json", "calibration_toml", "config", "frames"]
    assert meta["version"] == 1 and meta["rate_hz"] == 100.0
