"""Looking at results: overlays of reprojected dots on the images, plots, and an HTML report."""

from __future__ import annotations

import html
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from spinemocap.geometry import Rig
from spinemocap.io.atomic import write_atomic, write_text_atomic
from spinemocap.io.session import FrameReadError, open_session
from spinemocap.io.track import Track
from spinemocap.layout import TapeLayout
from spinemocap.types import DotStatus

# BGR colours per status, for OpenCV drawing.
STATUS_COLOURS_BGR: dict[int, tuple[int, int, int]] = {
    DotStatus.MEASURED: (60, 200, 60),
    DotStatus.INFERRED_ONE_VIEW: (0, 200, 255),
    DotStatus.INFERRED_MODEL: (0, 120, 255),
    DotStatus.GAP_FILLED: (255, 120, 0),
}


def overlay_frame(track: Track, row: int, images: Sequence[np.ndarray], rig: Rig, layout: TapeLayout) -> list[np.ndarray]:
    """Per camera, the image (BGR) with the track's dots of ``row`` projected and coloured by status.

    ``rig`` and ``layout`` are the track's (``track.rig``, ``track.layout``), parsed once by the caller.
    """
    positions = track.positions_m[row]
    status = track.status[row]
    out = []
    for cam, image in zip(rig, images, strict=True):
        canvas = np.ascontiguousarray(image[:, :, ::-1]).copy()
        px = cam.project(positions)
        scale = max(1, round(canvas.shape[1] / 800))
        for a, b in layout.edges[layout.edge_kinds == 0]:
            if status[a] and status[b] and np.all(np.isfinite(px[[a, b]])):
                cv2.line(canvas, tuple(np.round(px[a]).astype(int)), tuple(np.round(px[b]).astype(int)),
                         (200, 200, 200), scale, cv2.LINE_AA)
        for d, (u, v) in enumerate(px):
            if status[d] == DotStatus.MISSING or not np.isfinite(u + v):
                continue
            colour = STATUS_COLOURS_BGR.get(int(status[d]), (255, 255, 255))
            cv2.circle(canvas, (round(u), round(v)), 4 * scale, colour, scale, cv2.LINE_AA)
        cv2.putText(canvas, f"{cam.name} frame {int(track.frames[row])}", (10, 20 * scale), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5 * scale, (255, 255, 255), scale, cv2.LINE_AA)
        out.append(canvas)
    return out


def _savefig(fig: object, path: Path) -> None:
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))  # type: ignore[attr-defined]


def write_plots(track: Track, out_dir: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    layout = track.layout
    rate = track.meta.rate_hz  # None: the session stated no rate; plot over frame numbers
    times = track.frames / rate if rate is not None else track.frames.astype(float)
    time_label = "time (s)" if rate is not None else "frame"
    paths = []
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, axis_name in enumerate("xyz"):
        for d in range(layout.n_dots):
            axes[k].plot(times, track.positions_m[:, d, k] * 1000, lw=0.8)
        axes[k].set_ylabel(f"{axis_name} (mm)")
    axes[-1].set_xlabel(time_label)
    fig.suptitle("dot trajectories")
    fig.tight_layout()
    paths.append(out_dir / "trajectories.png")
    _savefig(fig, paths[-1])
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3))
    with np.errstate(all="ignore"):
        med = np.nanmedian(np.where(track.status == DotStatus.MEASURED, track.residual_px, np.nan), axis=1)
    ax.plot(times, med, ".-")
    ax.set_xlabel(time_label)
    ax.set_ylabel("median residual (px)")
    fig.tight_layout()
    paths.append(out_dir / "residuals.png")
    _savefig(fig, paths[-1])
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3))
    bottom = np.zeros(len(times))
    for s in DotStatus:
        counts = np.sum(track.status == s, axis=1)
        ax.bar(times, counts, bottom=bottom, width=1.0 / rate if rate is not None else 1.0, label=s.name.lower())
        bottom += counts
    ax.set_xlabel(time_label)
    ax.set_ylabel("dots")
    ax.legend(fontsize=7, ncol=5)
    fig.tight_layout()
    paths.append(out_dir / "status.png")
    _savefig(fig, paths[-1])
    plt.close(fig)
    return paths


def inspect(track: Track, out_dir: str | Path, *, session: str | Path | None = None,
            n_overlays: int = 6) -> Path:
    """Write overlays (if the session is reachable), plots and ``report.html`` to ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plots = write_plots(track, out_dir)
    overlays: list[Path] = []
    session_path = Path(session) if session is not None else Path(track.meta.session)
    note = ""
    if session_path.is_dir():
        rows = np.unique(np.linspace(0, len(track.frames) - 1, min(n_overlays, len(track.frames))).astype(int))
        rig, layout = track.rig, track.layout
        unit = track.meta.config.get("translation_unit", "m")  # tracks made before the option: metres
        with open_session(session_path, cameras=list(rig.names), translation_unit=unit) as s:
            for row, (frame, images) in zip(rows, s.iter_frames([int(track.frames[r]) for r in rows]), strict=True):
                if isinstance(images, FrameReadError):
                    continue
                for cam, canvas in zip(rig, overlay_frame(track, int(row), images, rig, layout), strict=True):
                    path = out_dir / "overlays" / f"{frame:06d}_{cam.name}.jpg"
                    path.parent.mkdir(exist_ok=True)
                    ok, data = cv2.imencode(".jpg", canvas, [cv2.IMWRITE_JPEG_QUALITY, 90])
                    if ok:
                        payload = data.tobytes()
                        write_atomic(path, lambda tmp: tmp.write_bytes(payload))  # noqa: B023
                        overlays.append(path)
    else:
        note = f"<p>Session {html.escape(str(session_path))} not found: no overlays.</p>"
    failed = track.failed_frames
    items = "".join(f"<li>frame {f.frame}: {html.escape(f.reason)}</li>" for f in failed[:50])
    body = [
        "<!doctype html><meta charset='utf-8'><title>spinemocap track report</title>",
        "<h1>spinemocap track report</h1>",
        f"<p>session {html.escape(track.meta.session)}, {len(track.frames)} frames, {len(failed)} failed, "
        f"layout {html.escape(track.layout.name)}, spinemocap {html.escape(track.meta.spinemocap_version)}</p>",
        note,
        *[f"<h2>{p.stem}</h2><img src='{p.name}' style='max-width:100%'>" for p in plots],
        "<h2>overlays</h2>",
        "<p>green: measured, yellow: one view + model, orange: model only, blue: gap-filled</p>",
        *[f"<a href='overlays/{p.name}'><img src='overlays/{p.name}' style='max-width:32%'></a>" for p in overlays],
        f"<h2>failed frames</h2><ul>{items}</ul>",
    ]
    report = out_dir / "report.html"
    write_text_atomic(report, "\n".join(body))
    return report
