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
