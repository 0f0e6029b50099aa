"""Shared fixtures: rendered synthetic captures, rendered once per test session.

Rendering a capture (``spinemocap.synth.make_capture``, Mesa EGL) is the slowest part of many
modules' setup. Every module that needs a rendered capture asks :func:`render_capture` for it with
the exact ``make_capture`` arguments it wants; identical arguments give the *same* folder, rendered
once for the whole session. The named fixtures below are the captures that more than one module
uses.

A shared capture is read-only. A test that writes into a session folder (corrupts a frame, deletes
an image) copies it first (``shutil.copytree``) or renders a private one into ``tmp_path``. At the
end of the session every shared capture is checked against the file list, sizes and modification
times it had when it was rendered; a changed one fails the session with the files named.

``test_compare_synth`` keeps a private capture: ``benchmark paper --work`` finds it by its folder
name (``none``) and writes its results next to it.

Slow tests
----------
Tests that take more than about 2 s are marked ``@pytest.mark.slow``. CI runs everything
(``python -m pytest``); to skip them locally::

    python -m pytest -m "not slow"
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from spinemocap.synth import CaptureInfo

RenderCapture = Callable[..., CaptureInfo]


def _manifest(root: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for dirpath, _, files in os.walk(root):
        for name in files:
            path = Path(dirpath) / name
            st = path.stat()
            out[str(path.relative_to(root))] = (st.st_size, st.st_mtime_ns)
    return out


@pytest.fixture(scope="session")
def render_capture(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RenderCapture]:
    """``render_capture(**make_capture_kwargs) -> CaptureInfo``, memoised on the arguments.

    The returned folder is shared with every other caller that passes the same arguments: do not
    write into it.
    """
    from spinemocap.synth import make_capture

    rendered: dict[tuple[tuple[str, Any], ...], tuple[CaptureInfo, dict[str, tuple[int, int]]]] = {}

    def render(**kwargs: Any) -> CaptureInfo:
        assert "out_dir" not in kwargs and "overwrite" not in kwargs
        key = tuple(sorted(kwargs.items()))
        if key not in rendered:
            slug = re.sub(r"[^A-Za-z0-9]+", "-", "_".join(f"{k}{v}" for k, v in key))[:60]
            info = make_capture(tmp_path_factory.mktemp(f"capture-{slug}") / "session", **kwargs)
            rendered[key] = (info, _manifest(info.session_dir))
        return rendered[key][0]

    yield render

    changed = []
    for key, (info, before) in rendered.items():
        after = _manifest(info.session_dir)
        if after != before:
            files = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
            changed.append(f"{dict(key)}: {files[:5]}")
    assert not changed, "a test wrote into a shared capture (copy it first): " + "; ".join(changed)


@pytest.fixture(scope="session")
def capture_small_seed3(render_capture: RenderCapture) -> CaptureInfo:
    """``small``, 6 frames, seed 3, no occluders, hip circles, blue tape on light skin.

    Tracked end to end (``test_track_end_to_end``) and the independent second render in
    ``test_synth``'s same-seed-same-pixels check (its frames 0–5 equal those of any other
    seed-3 capture of the same options, whatever its frame count).
    """
    return render_capture(preset="small", n_frames=6, seed=3)
