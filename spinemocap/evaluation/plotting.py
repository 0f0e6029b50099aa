"""Plots saved as PNG (matplotlib with the Agg backend; never opens a window)."""

from __future__ import annotations

from pathlib import Path

from spinemocap.io.atomic import write_atomic
from spinemocap.layout import EDGE_KINDS, TapeLayout


def plot_layout(layout: TapeLayout, path: str | Path) -> Path:
    """Dots (labelled) and the MRF edges by kind, in tape-plane mm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4, 2 + layout.length_mm / 40))
    colours = {"transverse": "tab:blue", "longitudinal": "tab:green", "long": "tab:orange"}
    for k, kind in enumerate(EDGE_KINDS):
        for a, b in layout.edges[layout.edge_kinds == k]:
            xa, ya = layout.xy_mm[a]
            xb, yb = layout.xy_mm[b]
            ax.plot([xa, xb], [ya, yb], color=colours[kind], lw=1, alpha=0.7,
                    label=kind if (a, b) == tuple(layout.edges[layout.edge_kinds == k][0]) else None)
    ax.scatter(layout.xy_mm[:, 0], layout.xy_mm[:, 1], s=60, c="k", zorder=3)
    for label, (x, y) in zip(layout.labels, layout.xy_mm, strict=True):
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(5, 3), fontsize=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x across (mm), negative = subject's left")
    ax.set_ylabel("y along (mm), caudal → cranial")
    ax.set_title(f"{layout.name}: {layout.n_dots} dots, {layout.n_rows} rows")
    ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png", bbox_inches="tight"))
    plt.close(fig)
    return Path(path)
