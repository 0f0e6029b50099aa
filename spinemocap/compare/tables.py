"""The paper's tables beside ours (Markdown), their plots (PNG), and the docs section they fill.

The Markdown printed by ``spinemocap benchmark paper`` is exactly what it writes between the
markers ``<!-- paper-tables:begin -->`` / ``<!-- paper-tables:end -->`` of ``docs/benchmarks.md``.
"""

from __future__ import annotations

import math
import os
import platform
from pathlib import Path

import numpy as np

from spinemocap.compare.paper import PaperResults
from spinemocap.evaluation.tracks import VIEW_BINS
from spinemocap.io.atomic import write_atomic, write_text_atomic

PAPER_PLANES_MM = {1: 37.67, 2: 21.89, 3: 10.29}
"""One-sided Hausdorff distance of the true dots to 1/2/3 planes (paper, synthetic sequence)."""
PAPER_OURS_MM = {"none": 5.55, "moderate": 6.17, "heavy": 7.89}
"""The paper's mean dot error on its synthetic sequence with no balls, 5000 and 10000 balls."""
PAPER_BALLS = {"none": "no balls", "moderate": "5000 balls", "heavy": "10000 balls"}
PAPER_VISIBILITY = {"none": "all dot-frames seen by 4 cameras",
                    "moderate": "about ⅓ seen by < 4, ~1 % by none",
                    "heavy": "over ½ seen by < 4, ~3 % by none"}
"""The paper's occlusion table as summarised in the project's issue 3 (its per-bin numbers are not quoted)."""
PAPER_STUDIO_MM = {"ours": 4.12, "mosh": 24.75}
BEGIN, END = "<!-- paper-tables:begin -->", "<!-- paper-tables:end -->"
SECTION = "## comparisons: the paper's tables"
IMG_TIME = "paper_error_over_time.png"
IMG_VIS = "paper_error_by_visibility.png"


def _mm(value: float, digits: int = 2) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _ours_none(results: PaperResults) -> tuple[str, str]:
    run = results.run("none")
    if run is None or run.ours is None:
        reason = "not run" if run is None else run.ours_unavailable
        return "n/a", reason
    ev = run.ours
    errors = np.where(ev.estimated, ev.errors_mm, -np.inf)
    per_frame_max = errors.max(axis=1)[ev.estimated.any(axis=1)]
    return _mm(ev.overall.mean_mm), _mm(float(per_frame_max.mean()) if per_frame_max.size else float("nan"))


def _timing_note(results: PaperResults) -> str:
    t = results.timings_s
    render = sum(v for k, v in t.items() if k.startswith("render_"))
    track = sum(v for k, v in t.items() if k.startswith("track_"))
    reused = [r.occluders for r in results.occlusion if r.render_s == 0.0]
    note = f"rendering {render:.0f} s, tracking {track:.0f} s, baselines {t.get('baselines', 0.0):.0f} s"
    return note + (f"; captures reused: {', '.join(reused)}" if reused else "")


def markdown(results: PaperResults, *, image_dir: str = "img", command: str = "") -> str:
    """The tables (and plot links) as Markdown."""
    s = results.settings
    lines = [
        f"Synthetic captures: preset `{s['preset']}`, {s['frames']} frames at 100 Hz, motion `{s['motion']}`, seed "
        f"{s['seed']}, layout `{s['layout']}` ({s['dots']} dots), {s['cameras']} cameras. Machine: "
        f"{platform.machine()} CPU, {os.cpu_count()} cores; total {results.seconds_total:.0f} s"
        + (f" for `{command}`" if command else "") + f" ({_timing_note(results)}).",
        "",
        "### Tracking results (paper Table: planes and MoSh vs the tape)",
        "",
        "| method | measure | paper (mm) | this run (mm) |",
        "|---|---|---:|---:|",
    ]
    for pb in results.planes:
        d = pb.to_dict()
        kind = "patches" if pb.bounded else "infinite planes"
        lines.append(f"| {pb.n_planes} plane{'s' if pb.n_planes > 1 else ''} through {d['keypoints']} keypoints "
                     f"({pb.keypoint_source}) | one-sided Hausdorff, true dots → {kind}, mean over frames "
                     f"(max {d['hausdorff_max_mm']:.2f}; mean dot distance {d['mean_distance_mm']:.2f}) | "
                     f"{PAPER_PLANES_MM.get(pb.n_planes, float('nan')):.2f} | {d['hausdorff_mean_mm']:.2f} |")
    mean_ours, hd_ours = _ours_none(results)
    paper_ours = PAPER_OURS_MM["none"]
    if mean_ours == "n/a":
        lines.append(f"| tape tracking (ours), no occlusion | mean dot error | {paper_ours:.2f} | n/a: {hd_ours} |")
    else:
        lines.append(f"| tape tracking (ours), no occlusion | mean dot error | {paper_ours:.2f} | {mean_ours} |")
        lines.append(f"| tape tracking (ours), no occlusion | per-frame max dot error, mean over frames (the "
                     f"Hausdorff analogue) | — | {hd_ours} |")
    for m in results.mosh:
        d = m.to_dict()
        sta = d["soft_tissue_mm"]
        lines.append(f"| MoSh-style *emulation* (secondary; the body-model fit is in the realistic-body table): "
                     f"smooth fit (rigid + degree-{d['degree']} field) to {d['markers']} sparse "
                     f"markers ({d['noise_mm']:g} mm noise{f', {sta:g} mm soft-tissue sliding' if sta else ''}), tape "
                     f"registered on it | mean dot error (p95 {d['p95_mm']:.2f}) | {PAPER_STUDIO_MM['mosh']:.2f}* | "
                     f"{d['mean_mm']:.2f} |")
    lines += [
        f"| tape tracking (ours), studio vs manual ground truth | mean dot error | {PAPER_STUDIO_MM['ours']:.2f} | "
        "n/a (no studio recording) |",
        "",
        "\\* the paper's MoSh number is a studio measurement of the real MoSh (SMPL body fit to Vicon markers); "
        "the emulation rows here are the smooth-field stand-in described in `docs/comparisons.md`, on the "
        "procedural capture; the MoSh-style fit with a real body model (anny) is in the realistic-body table.",
        f"Mesh self-check: the generator's own mesh carries the true dots (registered on frame 0) to every frame "
        f"within {results.mesh_self_check_max_mm:.5f} mm (max).",
        "",
        "### Occlusion (paper Table: dot-frames by number of cameras that see them, and the error)",
        "",
        "| occlusion | balls (paper) | dot-frames seen by 4+ / 3 / 2 / 1 / 0 cameras (%) | paper's visibility "
        "| paper mean error (mm) | ours mean error (mm) | completeness | frames failed |",
        "|---|---|---|---|---:|---:|---:|---:|",
    ]
    for run in results.occlusion:
        counts = run.visibility
        pct = 100.0 * counts / max(int(counts.sum()), 1)
        seen = " / ".join(f"{pct[k]:.1f}" for k in (4, 3, 2, 1, 0))
        if run.ours is None:
            ours, comp, failed = "n/a", "—", "—"
        else:
            ours, comp, failed = _mm(run.ours.overall.mean_mm), f"{run.ours.completeness:.3f}", str(run.failed_frames)
        lines.append(f"| {run.occluders} ({run.n_balls} balls) | {PAPER_BALLS.get(run.occluders, '—')} | {seen} | "
                     f"{PAPER_VISIBILITY.get(run.occluders, '—')} | {PAPER_OURS_MM.get(run.occluders, float('nan')):.2f}"
                     f" | {ours} | {comp} | {failed} |")
    lines += ["", "Ours, mean error (mm) by the number of cameras that saw the dot (n dot-frames):", "",
              "| occlusion | " + " | ".join(f"{b} cams" for b in reversed(VIEW_BINS)) + " |",
              "|---|" + "---:|" * len(VIEW_BINS)]
    for run in results.occlusion:
        if run.ours is None:
            cells = ["n/a"] * len(VIEW_BINS)
        else:
            views = run.ours.by_views()
            cells = [f"{_mm(views[b].mean_mm)} ({views[b].n})" for b in reversed(VIEW_BINS)]
        lines.append(f"| {run.occluders} | " + " | ".join(cells) + " |")
    unavailable = [r for r in results.occlusion if r.ours is None]
    if unavailable:
        lines += ["", "**Ours is not reported** for " + ", ".join(r.occluders for r in unavailable)
                  + f": {unavailable[0].ours_unavailable}"]
    lines += ["", f"![error over time]({image_dir}/{IMG_TIME})", "",
              f"![error by visibility]({image_dir}/{IMG_VIS})"]
    return "\n".join(lines) + "\n"


def plot_error_over_time(results: PaperResults, path: str | Path) -> Path:
    """Per-frame errors over time: ours per occlusion preset, planes (Hausdorff), MoSh-style (mean)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4))
    rate = float(results.settings.get("rate_hz", 100.0))
    for run in results.occlusion:
        if run.ours is not None:
            ax.plot(run.ours.frames / rate, run.ours.per_frame_mean_mm(), lw=1.5,
                    label=f"ours, {run.occluders} (mean dot error)")
    for pb in results.planes:
        if pb.bounded:
            ax.plot(pb.frames / rate, pb.hausdorff_mm, ls="--", lw=1, label=f"{pb.n_planes} plane(s) (Hausdorff)")
    for m in results.mosh:
        sta = m.settings["soft_tissue_mm"]
        ax.plot(m.frames / rate, m.per_frame_mean_mm(), ls=":", lw=1.5,
                label=f"MoSh-style{f' +{sta:g} mm STA' if sta else ''} (mean dot error)")
    if all(r.ours is None for r in results.occlusion):
        ax.text(0.98, 0.03, "ours: not available (pipeline did not run)", transform=ax.transAxes, ha="right",
                va="bottom", fontsize=8, color="tab:red")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("error (mm)")
    ax.set_title("Error over time (synthetic, no occlusion for the baselines)")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7, ncol=2, loc="upper left")
    ax.set_ylim(top=ax.get_ylim()[1] * 1.3)  # room for the legend
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return Path(path)


def plot_error_by_visibility(results: PaperResults, path: str | Path) -> Path:
    """Left: share of dot-frames by cameras that see them; right: ours' mean error per bin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6))
    bins = list(reversed(VIEW_BINS))
    x = np.arange(len(bins))
    width = 0.8 / max(len(results.occlusion), 1)
    for i, run in enumerate(results.occlusion):
        pct = 100.0 * run.visibility / max(int(run.visibility.sum()), 1)
        left.bar(x + i * width, [pct[4 if b == "4+" else int(b)] for b in bins], width, label=run.occluders)
        if run.ours is not None:
            views = run.ours.by_views()
            right.bar(x + i * width, [views[b].mean_mm if views[b].n else 0.0 for b in bins], width,
                      label=run.occluders)
    for ax in (left, right):
        ax.set_xticks(x + width * (len(results.occlusion) - 1) / 2, [f"{b}" for b in bins])
        ax.set_xlabel("cameras that see the dot")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    left.set_ylabel("dot-frames (%)")
    left.set_title("Visibility (ground truth)")
    right.set_ylabel("mean error (mm)")
    right.set_title("Ours: error by visibility")
    if all(r.ours is None for r in results.occlusion):
        right.text(0.5, 0.5, "not available:\npipeline did not run", ha="center", va="center",
                   transform=right.transAxes, color="tab:red")
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return Path(path)


def write_docs_section(benchmarks_md: str | Path, body: str, *, begin: str = BEGIN, end: str = END,
                       heading: str = SECTION,
                       intro: str = "Regenerate with `spinemocap benchmark paper` (see `docs/comparisons.md`).") -> Path:
    """Put ``body`` between the ``begin``/``end`` markers (default: the paper tables') of
    ``benchmarks_md`` (re-read right before writing).

    Only this section changes; the file and the section (``heading``, ``intro``) are created when missing.
    """
    path = Path(benchmarks_md)
    text = path.read_text(encoding="utf-8") if path.exists() else "# Benchmarks\n"
    block = f"{begin}\n{body.rstrip()}\n{end}"
    if begin in text and end in text and text.index(begin) < text.index(end):
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = head + block + tail
    else:
        text = text.rstrip("\n") + f"\n\n{heading}\n\n{intro}\n\n{block}\n"
    return write_text_atomic(path, text)
