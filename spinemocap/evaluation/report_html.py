"""``report.html`` of ``spinemocap inspect``: the summary table first, then the legend, plots and overlays.

A single self-contained page (inline CSS, no scripts, no external resources); colours from
:mod:`spinemocap.evaluation.style`.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from spinemocap.evaluation.style import STATUS_STYLES
from spinemocap.evaluation.track_summary import TrackSummary, frame_ranges
from spinemocap.io.track import Track

MAX_FAILURE_ROWS = 30


@dataclass(frozen=True, slots=True)
class Plot:
    """One of the report's plots: its PNG, or why there is none (``path`` None, ``note`` says why)."""

    title: str
    path: Path | None
    note: str = ""


_CSS = """
body { font-family: sans-serif; margin: 1.5em; color: #222; max-width: 1400px; }
table { border-collapse: collapse; margin: 0.5em 0 1.2em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.6em; text-align: left; }
td.n { text-align: right; font-variant-numeric: tabular-nums; }
th { background: #f2f2f2; }
.swatch { display: inline-block; width: 0.9em; height: 0.9em; border-radius: 50%; vertical-align: -0.1em;
          margin-right: 0.35em; border: 1px solid #555; }
.note { color: #8a4b00; }
.overlays img { max-width: 32%; margin: 0 0.5% 0.5% 0; }
"""


def _e(value: object) -> str:
    return html.escape(str(value))


def _num(value: float | None, fmt: str = ".2f", unit: str = "") -> str:
    return "–" if value is None else f"{value:{fmt}}{unit}"


def _swatch(hex_colour: str) -> str:
    return f"<span class='swatch' style='background:{hex_colour}'></span>"


def _rows(rows: Sequence[tuple[str, str]]) -> str:
    return "".join(f"<tr><th>{_e(k)}</th><td>{v}</td></tr>" for k, v in rows)


def _summary_table(track: Track, summary: TrackSummary) -> str:
    if summary.n_frames:
        span = f"{summary.first_frame}–{summary.last_frame}" if summary.n_frames > 1 else f"{summary.first_frame}"
        frames = f"{summary.n_frames} (session frames {span})"
    else:
        frames = "0"
    rate = "unknown (the session states none)" if summary.rate_hz is None else f"{summary.rate_hz:g} Hz"
    tracked = f"{summary.n_tracked} tracked, {summary.n_failed} failed"
    if summary.n_frames and summary.n_tracked == 0:
        tracked += " <strong class='note'>(every frame failed; reasons below)</strong>"
    by_status = "<br>".join(f"{_swatch(s.hex)}{_e(s.name)}: {100 * summary.status_fractions[s.status]:.1f} %"
                            for s in STATUS_STYLES.values())
    residual = (f"{_num(summary.median_residual_px)} px, {_num(summary.median_residual_mm)} mm"
                if summary.median_residual_px is not None else "– (no measured dots)")
    return "<table class='summary'>" + _rows([
        ("session", _e(track.meta.session)),
        ("frames", frames),
        ("frame rate", rate),
        ("outcome", tracked),
        ("completeness", f"{100 * summary.completeness:.1f} % of {summary.n_dots} dots × {summary.n_frames} frames "
                         "have an estimate"),
        ("dots by status", by_status),
        ("median residual (measured dots)", residual),
        ("layout", _e(track.layout.name)),
        ("spinemocap", _e(track.meta.spinemocap_version)),
    ]) + "</table>"


def _camera_table(summary: TrackSummary) -> str:
    head = ("<tr><th>camera</th><th>holes found per frame</th><th>tracked frames it supports</th>"
            "<th>dots it supports per tracked frame</th><th>median residual (px)</th>"
            "<th>worst frame's median (px)</th></tr>")
    body = "".join(
        f"<tr><td>{_e(c.name)}</td><td class='n'>{_num(c.holes_per_frame, '.1f')}</td>"
        f"<td class='n'>{'–' if c.frames_supporting is None else c.frames_supporting}</td>"
        f"<td class='n'>{_num(c.dots_per_frame, '.1f')}</td><td class='n'>{_num(c.median_residual_px)}</td>"
        f"<td class='n'>{_num(c.worst_residual_px)}</td></tr>"
        for c in summary.cameras)
    return f"<table class='cameras'>{head}{body}</table>"


def _failure_table(summary: TrackSummary) -> str:
    if not summary.failures:
        return "<p>No frame failed.</p>"
    rows = "".join(f"<tr><td>{_e(g.reason)}</td><td class='n'>{len(g.frames)}</td><td>{_e(frame_ranges(g.frames))}</td></tr>"
                   for g in summary.failures[:MAX_FAILURE_ROWS])
    more = (f"<p>… and {len(summary.failures) - MAX_FAILURE_ROWS} more reasons.</p>"
            if len(summary.failures) > MAX_FAILURE_ROWS else "")
    return f"<table class='failures'><tr><th>reason</th><th>frames</th><th>which</th></tr>{rows}</table>{more}"


def _legend() -> str:
    items = "".join(f"<li>{_swatch(s.hex)}<strong>{_e(s.name)}</strong>: {_e(s.description)}</li>"
                    for s in STATUS_STYLES.values())
    return f"<ul class='legend'>{items}</ul>"


def report_html(track: Track, summary: TrackSummary, plots: Sequence[Plot], overlays: Sequence[Path],
                notes: Sequence[str]) -> str:
    """The report page; ``plots`` and ``overlays`` are paths relative to the report's folder."""
    parts = [
        "<!doctype html>",
        "<html lang='en'><head><meta charset='utf-8'><title>spinemocap track report</title>",
        f"<style>{_CSS}</style></head><body>",
        "<h1>spinemocap track report</h1>",
        "<h2>summary</h2>",
        _summary_table(track, summary),
        "<h3>cameras</h3>",
        _camera_table(summary),
        "<h3>failed frames</h3>",
        _failure_table(summary),
        *[f"<p class='note'>{_e(n)}</p>" for n in notes],
        "<h2>dot status colours</h2>",
        _legend(),
    ]
    for plot in plots:
        parts.append(f"<h2>{_e(plot.title)}</h2>")
        if plot.path is None:
            parts.append(f"<p class='note'>{_e(plot.note)}</p>")
        else:
            parts.append(f"<img src='{_e(plot.path.name)}' alt='{_e(plot.title)}' style='max-width:100%'>")
    parts.append("<h2>overlays</h2>")
    if overlays:
        parts.append("<p>Dots reprojected into each camera, coloured by status as above and labelled.</p>")
        parts.append("<div class='overlays'>" + "".join(
            f"<a href='{_e(p.as_posix())}'><img src='{_e(p.as_posix())}' alt='{_e(p.stem)}'></a>" for p in overlays)
            + "</div>")
    else:
        parts.append("<p>No overlays.</p>")
    parts.append("</body></html>")
    return "\n".join(parts)
