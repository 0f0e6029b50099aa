"""Looking at results: overlays of reprojected dots on the images, plots, and an HTML report."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from spinemocap.evaluation.overlay import draw_overlay
from spinemocap.evaluation.report_html import Plot, report_html
from spinemocap.evaluation.style import STATUS_STYLES
from spinemocap.evaluation.track_summary import summarise_track
from spinemocap.geometry import Rig
from spinemocap.io.atomic import write_atomic, write_text_atomic
from spinemocap.io.session import FrameReadError, open_session
from spinemocap.io.track import Track
from spinemocap.layout import TapeLayout
from spinemocap.types import DotStatus

log = logging.getLogger(__name__)


def overlay_frame(track: Track, row: int, images: Sequence[np.ndarray], rig: Rig, layout: TapeLayout) -> list[np.ndarray]:
    """Per camera, the image (BGR) with the track's dots of ``row`` projected, coloured by status
    (:data:`~spinemocap.evaluation.style.STATUS_STYLES`) and labelled (:func:`~spinemocap.evaluation.overlay.draw_overlay`).

    ``rig`` and ``layout`` are the track's (``track.rig``, ``track.layout``), parsed once by the caller.
    """
    positions = track.positions_m[row]
    status = track.status[row]
    frame = int(track.frames[row])
    failed = any(r.frame == frame for r in track.failed_frames)
    return [draw_overlay(image[:, :, ::-1], cam.project(positions), status, layout,
                         f"{cam.name} frame {frame}" + (" failed" if failed else ""))
            for cam, image in zip(rig, images, strict=True)]


def _savefig(fig: object, path: Path) -> None:
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))  # type: ignore[attr-defined]


def _finish_plot(fig: object, name: str, out_dir: Path) -> Plot:
    """Lay out, write ``out_dir/<name>.png`` atomically and close ``fig``; its :class:`Plot`."""
    import matplotlib.pyplot as plt

    fig.tight_layout()  # type: ignore[attr-defined]
    path = out_dir / f"{name}.png"
    _savefig(fig, path)
    plt.close(fig)  # type: ignore[arg-type]
    return Plot(name, path)


def _frame_medians(values: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Per row, the median of ``values`` where ``keep`` and finite; NaN for a row without any (no warning)."""
    out = np.full(len(values), np.nan)
    ok = keep & np.isfinite(values)
    for t in np.flatnonzero(ok.any(axis=1)):
        out[t] = np.median(values[t, ok[t]])
    return out


def write_plots(track: Track, out_dir: Path) -> list[Plot]:
    """Trajectories, residuals and per-frame status as PNG; a plot without data is left out, saying why."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layout = track.layout
    rate = track.meta.rate_hz  # None: the session stated no rate; plot over frame numbers
    times = track.frames / rate if rate is not None else track.frames.astype(float)
    time_label = "time (s)" if rate is not None else "frame"
    spacing = float(np.min(np.diff(times))) if len(times) > 1 else (1.0 / rate if rate is not None else 1.0)
    xlim = (float(times[0]) - spacing / 2, float(times[-1]) + spacing / 2) if len(times) else (0.0, 1.0)
    plots: list[Plot] = []

    if np.isfinite(track.positions_m).any():
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        marker = "." if len(times) < 3 else None
        for k, axis_name in enumerate("xyz"):
            for d in range(layout.n_dots):
                axes[k].plot(times, track.positions_m[:, d, k] * 1000, lw=0.8, marker=marker)
            axes[k].set_ylabel(f"{axis_name} (mm)")
        axes[-1].set_xlabel(time_label)
        axes[-1].set_xlim(*xlim)
        fig.suptitle(f"dot trajectories ({layout.n_dots} dots)")
        plots.append(_finish_plot(fig, "trajectories", out_dir))
    else:
        plots.append(Plot("trajectories", None, "no dot has a position in any frame: nothing to plot"))

    measured = STATUS_STYLES[DotStatus.MEASURED]
    med = _frame_medians(np.asarray(track.residual_px), track.status == DotStatus.MEASURED)
    if np.isfinite(med).any():
        fig, ax = plt.subplots(figsize=(8, 3))
        ax.plot(times, med, ".-", color=measured.hex, label=f"{measured.name} dots")
        ax.set_xlim(*xlim)
        ax.set_ylim(bottom=0)
        ax.set_xlabel(time_label)
        ax.set_ylabel("median residual (px)")
        ax.set_title("reprojection residual of measured dots, median per frame", fontsize=9)
        plots.append(_finish_plot(fig, "residuals", out_dir))
    else:
        plots.append(Plot("residuals", None, "no measured dot in any frame: no residuals to plot"))

    fig, ax = plt.subplots(figsize=(8, 3.2))
    bottom = np.zeros(len(times))
    for style in STATUS_STYLES.values():
        counts = np.sum(track.status == style.status, axis=1)
        ax.bar(times, counts, bottom=bottom, width=spacing, color=style.hex, label=style.name, linewidth=0)
        bottom += counts
    ax.set_xlim(*xlim)
    ax.set_ylim(0, layout.n_dots)
    ax.set_xlabel(time_label)
    ax.set_ylabel("dots")
    # above the axes, never over the bars
    ax.legend(fontsize=7, ncol=len(STATUS_STYLES), loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    plots.append(_finish_plot(fig, "status", out_dir))
    return plots


def inspect(track: Track, out_dir: str | Path, *, session: str | Path | None = None,
            n_overlays: int = 6) -> Path:
    """Write overlays (if the session is reachable), plots and ``report.html`` to ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plots = write_plots(track, out_dir)
    overlays: list[Path] = []
    session_path = Path(session) if session is not None else Path(track.meta.session)
    notes: list[str] = []
    if n_overlays > 0 and len(track.frames) and session_path.is_dir():
        rows = np.unique(np.linspace(0, len(track.frames) - 1, min(n_overlays, len(track.frames))).astype(int))
        rig, layout = track.rig, track.layout
        unit = track.meta.config.get("translation_unit", "m")  # tracks made before the option: metres
        with open_session(session_path, cameras=list(rig.names), translation_unit=unit) as s:
            for row, (frame, images) in zip(rows, s.iter_frames([int(track.frames[r]) for r in rows]), strict=True):
                if isinstance(images, FrameReadError):
                    log.warning("inspect: frame %d cannot be read for its overlay: %s", frame, images)
                    notes.append(f"frame {frame} could not be read: no overlay")
                    continue
                for cam, canvas in zip(rig, overlay_frame(track, int(row), images, rig, layout), strict=True):
                    path = out_dir / "overlays" / f"{frame:06d}_{cam.name}.jpg"
                    path.parent.mkdir(exist_ok=True)
                    ok, data = cv2.imencode(".jpg", canvas, [cv2.IMWRITE_JPEG_QUALITY, 90])
                    if ok:
                        payload = data.tobytes()
                        write_atomic(path, lambda tmp: tmp.write_bytes(payload))  # noqa: B023
                        overlays.append(path)
    elif n_overlays > 0 and not session_path.is_dir():
        log.warning("inspect: session %s not found: no overlays", session_path)
        notes.append(f"session {session_path} not found: no overlays")
    report = out_dir / "report.html"
    write_text_atomic(report, report_html(track, summarise_track(track), plots,
                                          [p.relative_to(out_dir) for p in overlays], notes))
    log.info("inspect: wrote %s (%d plots, %d overlays)", report, sum(p.path is not None for p in plots),
             len(overlays))
    return report
