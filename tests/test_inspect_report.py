"""`spinemocap inspect`: one colour scheme, a summary table, labelled overlays and a sensible report of a
track whose every frame failed; both reports looked at in a real headless browser (Chromium)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from spinemocap.cli.main import run
from spinemocap.config import resolve_config
from spinemocap.evaluation.inspect import overlay_frame
from spinemocap.evaluation.overlay import draw_overlay
from spinemocap.evaluation.style import STATUS_STYLES
from spinemocap.evaluation.track_summary import frame_ranges, summarise_track
from spinemocap.io.calibration import write_calibration
from spinemocap.io.session import open_session
from spinemocap.io.track import read_track
from spinemocap.layout import kinesio_layout
from spinemocap.synth import CaptureInfo
from spinemocap.synth.observe import arc_rig
from spinemocap.tracking import run_track
from spinemocap.types import DotStatus

FAILED_FRAMES = 3


def blank_session(root: Path, n_frames: int = FAILED_FRAMES) -> Path:
    """A session of plain grey images: nothing to find, every frame fails (a real track of nothing)."""
    rig = arc_rig(3, size_px=(320, 240), focal_px=300.0)
    write_calibration(rig, root / "calibration.toml", metadata={"fps": 50.0})
    for cam in rig:
        folder = root / "images" / cam.name
        folder.mkdir(parents=True)
        for i in range(n_frames):
            cv2.imwrite(str(folder / f"{i:06d}.png"), np.full((240, 320, 3), 90, np.uint8))
    return root


@pytest.fixture(scope="module")
def failed_track(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("inspect-failed")
    track = root / "t.npz"
    assert run(["track", str(blank_session(root / "session")), "-o", str(track), "-q"]) == 0
    return track


@pytest.fixture(scope="module")
def normal_track(capture_small_seed3: CaptureInfo, tmp_path_factory: pytest.TempPathFactory) -> Path:
    track = tmp_path_factory.mktemp("inspect-normal") / "t.npz"
    run_track(capture_small_seed3.session_dir, track, resolve_config({"frames": {"start": 0, "stop": 2}}))
    return track


def _colour_mask(image_bgr: np.ndarray, status: DotStatus, tolerance: int = 12) -> np.ndarray:
    want = np.array(STATUS_STYLES[status].bgr)
    return np.all(np.abs(image_bgr.astype(int) - want) <= tolerance, axis=-1)


def _largest_blob_fill(mask: np.ndarray) -> tuple[float, int]:
    """Of the largest connected region of ``mask``: the fraction of its bounding box it fills, and its area."""
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=4)
    assert n > 1, "no pixel of the colour"
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    _, _, w, h, area = stats[k]
    return area / (w * h), int(area)


# --- the browser -------------------------------------------------------------------------------

_PROBE = """<script>
addEventListener('load', () => {
  let bad = 0;
  for (const im of document.images) {
    if (!(im.complete && im.naturalWidth > 0)) { bad++; console.error('image did not load: ' + im.getAttribute('src')); }
  }
  console.log('probe: ' + document.images.length + ' images, ' + bad + ' not loaded');
});
</script>"""


def chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        found = shutil.which(name)
        if found:
            return found
    return None


def look_in_browser(report: Path, screenshot: Path, tmp: Path) -> list[str]:
    """Open ``report`` in headless Chromium; write a screenshot; return the page's console messages.

    The page is the report with a probe script appended (beside it, so its relative links hold):
    every image that did not load is a console error, and a last line counts the images.
    """
    exe = chromium()
    if exe is None:
        pytest.skip("Chromium is not installed (apt-get install chromium; .ci/run installs it as root)")
    page = report.with_name("probe.html")
    page.write_text(report.read_text(encoding="utf-8").replace("</body>", _PROBE + "</body>"), encoding="utf-8")
    profile = tmp / "chromium-profile"
    result = subprocess.run(
        [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
         f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0", "--window-size=1280,1800",
         "--virtual-time-budget=5000", f"--screenshot={screenshot}", page.as_uri()],
        capture_output=True, text=True, timeout=120, env={**os.environ, "HOME": str(tmp)})
    assert result.returncode == 0, result.stderr[-2000:]
    return re.findall(r':CONSOLE[^\]]*\] "(.*)", source:', result.stderr)


def _check_in_browser(report: Path, tmp: Path, n_images: int) -> np.ndarray:
    shot = tmp / "screenshot.png"
    messages = look_in_browser(report, shot, tmp)
    assert messages == [f"probe: {n_images} images, 0 not loaded"], messages  # no console error at all
    image = cv2.imread(str(shot))
    assert image is not None and image.shape[:2] == (1800, 1280)
    assert image.std() > 10  # not a blank page
    return image


# --- an all-failed track ------------------------------------------------------------------------

def test_all_failed_track_gives_a_sensible_report_without_warnings(failed_track: Path, tmp_path: Path) -> None:
    out = tmp_path / "inspect"
    result = subprocess.run([sys.executable, "-W", "error", "-m", "spinemocap.cli.main", "inspect", str(failed_track),
                             "-o", str(out), "--overlays", "2"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""  # no numpy All-NaN (or any other) warning on the console
    assert not (out / "trajectories.png").exists() and not (out / "residuals.png").exists()
    report = (out / "report.html").read_text()
    assert "nothing to plot" in report and "no residuals to plot" in report
    assert "0 tracked, 3 failed" in report and "every frame failed" in report and "0.0 % of 22 dots" in report
    # the failed frames, grouped by reason, in the summary before any plot
    row = re.search(r"<tr><td>(no tape[^<]*)</td><td class='n'>(\d+)</td><td>([^<]*)</td></tr>", report)
    assert row is not None and row.group(2) == "3" and row.group(3) == "0–2"
    assert report.index("failed frames") < report.index("<h2>status</h2>")
    # the status plot: one region of the missing colour filling its axes over the frames tracked
    status = cv2.imread(str(out / "status.png"))
    fill, area = _largest_blob_fill(_colour_mask(status, DotStatus.MISSING))
    assert fill > 0.98 and area > 0.3 * status.shape[0] * status.shape[1]
    # overlays of the frames, captioned failed, no dots
    assert len(list((out / "overlays").glob("*.jpg"))) == 2 * 3
    _check_in_browser(out / "report.html", tmp_path, n_images=1 + 2 * 3)


def test_summary_of_an_all_failed_track(failed_track: Path) -> None:
    summary = summarise_track(read_track(failed_track))
    assert (summary.n_frames, summary.n_tracked, summary.n_failed) == (3, 0, 3)
    assert summary.completeness == 0.0 and summary.status_fractions[DotStatus.MISSING] == 1.0
    assert summary.median_residual_px is None
    assert [c.holes_per_frame for c in summary.cameras] == [0.0, 0.0, 0.0]
    assert all(c.median_residual_px is None and c.frames_supporting is None for c in summary.cameras)
    assert [(g.reason, g.frames) for g in summary.failures] == [
        ("no tape: fewer than two cameras found holes", (0, 1, 2))]


def test_frame_ranges() -> None:
    assert frame_ranges([5, 0, 1, 2, 8, 10, 11]) == "0–2, 5, 8, 10–11"
    assert frame_ranges(list(range(0, 40, 2)), limit=3) == "0, 2, 4, … (17 more)"


# --- a normal track ----------------------------------------------------------------------------

@pytest.mark.slow
def test_normal_track_report_has_one_colour_scheme_a_summary_and_labels(
        normal_track: Path, capture_small_seed3: CaptureInfo, tmp_path: Path) -> None:
    track = read_track(normal_track)
    out = tmp_path / "inspect"
    assert run(["inspect", str(normal_track), "-o", str(out), "--overlays", "2"]) == 0
    report = (out / "report.html").read_text()
    # the summary table comes first, the legend of the one scheme after it
    assert report.index("<h2>summary</h2>") < report.index("<h2>dot status colours</h2>") < report.index(
        "<h2>trajectories</h2>")
    for style in STATUS_STYLES.values():
        assert report.count(style.hex) >= 2  # summary (dots by status) and legend
    assert "2 tracked, 0 failed" in report and "No frame failed." in report

    summary = summarise_track(track)
    not_missing = float(np.mean(track.status != DotStatus.MISSING))
    assert summary.completeness == pytest.approx(not_missing) and f"{100 * not_missing:.1f} %" in report
    assert len(summary.cameras) == len(track.rig)
    for record in track.meta.frames:  # the per-camera counts agree with the track's per-dot camera counts
        row = int(np.flatnonzero(track.frames == record.frame)[0])
        assert sum(record.diagnostics["camera_dots"]) == int(track.n_cams[row].sum())
        for n, med in zip(record.diagnostics["camera_dots"], record.diagnostics["camera_residual_px"], strict=True):
            assert (med is None) == (n == 0)
    seeing = [c for c in summary.cameras if c.frames_supporting]
    assert len(seeing) >= 2
    for cam in seeing:
        assert 0 < cam.median_residual_px <= cam.worst_residual_px < 1.0  # 612×400 renders: ~0.05 px
        assert f"<td>{cam.name}</td>" in report and f"{cam.median_residual_px:.2f}" in report

    # the status plot: every dot measured, in the measured colour, and the legend (above) covers none of it
    status = cv2.imread(str(out / "status.png"))
    fill, area = _largest_blob_fill(_colour_mask(status, DotStatus.MEASURED))
    assert fill > 0.98 and area > 0.3 * status.shape[0] * status.shape[1]
    residuals = cv2.imread(str(out / "residuals.png"))
    assert _colour_mask(residuals, DotStatus.MEASURED, tolerance=40).sum() > 50

    # overlays: measured dots in the measured colour, and a labelled zoom panel beside the small frame
    with open_session(capture_small_seed3.session_dir) as session:
        images = session.read_frame(int(track.frames[0]))
    canvases = overlay_frame(track, 0, images, track.rig, track.layout)
    for cam, image, canvas in zip(track.rig, images, canvases, strict=True):
        height, width = image.shape[:2]
        px = cam.project(track.positions_m[0])
        inside = np.all((px >= 8) & (px < [width - 8, height - 8]), axis=1) & (track.status[0] == DotStatus.MEASURED)
        if not inside.any():
            continue
        assert canvas.shape[0] == height and canvas.shape[1] > width  # the panel
        frame_part = canvas[:, :width]
        measured = _colour_mask(frame_part, DotStatus.MEASURED, tolerance=30)
        for u, v in np.round(px[inside]).astype(int):
            assert measured[v - 7: v + 8, u - 7: u + 8].any(), (cam.name, u, v)
        panel = canvas[:, width + 4:]
        white = np.all(panel >= 250, axis=-1)
        assert white.sum() > 200  # the labels (white text)
    n_overlays = len(list((out / "overlays").glob("*.jpg")))
    assert n_overlays == 2 * len(track.rig)
    _check_in_browser(out / "report.html", tmp_path, n_images=3 + n_overlays)


def test_labels_go_on_the_frame_when_the_tape_is_large() -> None:
    layout = kinesio_layout(5)
    px = [320, 420] + 4 * layout.xy_mm * [1, -1]  # 4 px per mm: holes 60+ px apart
    image = np.full((480, 640, 3), 60, np.uint8)
    status = np.full(layout.n_dots, DotStatus.MEASURED, np.int8)
    status[0] = DotStatus.GAP_FILLED
    status[1] = DotStatus.MISSING
    canvas = draw_overlay(image, px, status, layout, "cam frame 0")
    assert canvas.shape == image.shape  # no panel
    assert _colour_mask(canvas, DotStatus.GAP_FILLED, tolerance=20)[
        int(px[0, 1]) - 12: int(px[0, 1]) + 13, int(px[0, 0]) - 12: int(px[0, 0]) + 13].any()
    for d in (1,):  # a missing dot is not drawn
        u, v = np.round(px[d]).astype(int)
        assert not np.any(np.abs(canvas[v - 3: v + 4, u - 3: u + 4].astype(int) - 60) > 0)
    small = draw_overlay(image, [320, 300] + 0.3 * layout.xy_mm * [1, -1], status, layout, "cam frame 0")
    assert small.shape[0] == image.shape[0] and small.shape[1] > image.shape[1]
