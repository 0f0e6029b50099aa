"""Files of the OpenSim export: storage (.mot/.sto) text, the IK setup XML, and the angle plots."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from spinemocap.export.opensim.util import import_opensim
from spinemocap.io.atomic import atomic_path, write_atomic, write_text_atomic

FloatArray = NDArray[np.float64]


def storage_text(name: str, times_s: FloatArray, columns: tuple[str, ...], values: FloatArray, *,
                 in_degrees: bool, extra_header: Mapping[str, str] | None = None) -> str:
    """OpenSim storage text (``version=1`` header, tab-separated, NaN for missing values).

    ``values (T, C)``; ``extra_header`` adds ``key=value`` lines before ``endheader``.
    """
    t, c = values.shape
    header = [name, "version=1", f"nRows={t}", f"nColumns={c + 1}", f"inDegrees={'yes' if in_degrees else 'no'}"]
    header.extend(f"{key}={value}" for key, value in (extra_header or {}).items())
    header += ["endheader", "\t".join(("time", *columns))]
    body = np.char.mod("%.8g", np.column_stack([times_s, values]))
    body[:, 1:][~np.isfinite(values)] = "NaN"
    return "\n".join(header + ["\t".join(row) for row in body.tolist()]) + "\n"


def write_storage(path: Path, name: str, times_s: FloatArray, columns: tuple[str, ...], values: FloatArray, *,
                  in_degrees: bool, extra_header: Mapping[str, str] | None = None) -> Path:
    return write_text_atomic(path, storage_text(name, times_s, columns, values, in_degrees=in_degrees,
                                                extra_header=extra_header))


def write_ik_setup(path: Path, *, model_file: str, marker_file: str, output_motion_file: str, start_s: float,
                   end_s: float, marker_weights: Mapping[str, float], coordinate_weights: Mapping[str, float],
                   accuracy: float) -> Path:
    """An ``InverseKinematicsTool`` setup the OpenSim GUI or ``opensim-cmd run-tool`` can run.

    Paths are relative to the setup file's folder. The time range is explicit (OpenSim's default
    ends at 2 s otherwise). OpenSim's tool has one weight per marker for the whole trial: each
    marker gets its mean per-frame weight over the frames where it is present.
    """
    osim = import_opensim()
    tool = osim.InverseKinematicsTool()
    tool.setName("spinemocap")
    tool.set_model_file(model_file)
    tool.setMarkerDataFileName(marker_file)
    tool.setStartTime(float(start_s))
    tool.setEndTime(float(end_s))
    tool.setOutputMotionFileName(output_motion_file)
    tool.setResultsDir(".")
    tool.set_report_errors(True)
    tool.set_report_marker_locations(False)
    tool.set_accuracy(float(accuracy))
    tool.set_constraint_weight(float("inf"))
    tasks = tool.getIKTaskSet()
    for name, weight in marker_weights.items():
        task = osim.IKMarkerTask()
        task.setName(name)
        task.setApply(weight > 0)
        task.setWeight(float(weight))
        tasks.cloneAndAppend(task)
    for name, weight in coordinate_weights.items():
        coordinate_task = osim.IKCoordinateTask()
        coordinate_task.setName(name)
        coordinate_task.setApply(True)
        coordinate_task.setWeight(float(weight))
        coordinate_task.setValueType(osim.IKCoordinateTask.DefaultValue)
        tasks.cloneAndAppend(coordinate_task)
    with atomic_path(path) as tmp:
        tool.printToXML(str(tmp))
    return path


def write_model(path: Path, model: object) -> Path:
    with atomic_path(path) as tmp:
        model.printToXML(str(tmp))  # type: ignore[attr-defined]
    return path


def plot_angles(path: Path, times_s: FloatArray, joint_labels: tuple[str, ...], angles_deg: FloatArray) -> Path:
    """Three panels (FE, LB, AR) of intervertebral angles over time, one line per joint."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    titles = ("flexion (+) / extension (−)", "lateral bending, right (+)", "axial rotation, right (+)")
    for m, (ax, title) in enumerate(zip(axes, titles, strict=True)):
        for j, label in enumerate(joint_labels):
            if np.isfinite(angles_deg[:, j, m]).any():  # unmeasured levels (NaN) are left out
                ax.plot(times_s, angles_deg[:, j, m], lw=1, label=label)
        ax.set_ylabel("deg")
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(fontsize=7, ncol=min(len(joint_labels), 6), loc="upper right")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return path


def plot_marker_errors(path: Path, labels: tuple[str, ...], rms_mm: FloatArray, max_mm: FloatArray) -> Path:
    """Per-marker RMS and maximum IK error (missing markers excluded)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(6, 0.3 * len(labels)), 3.5))
    x = np.arange(len(labels))
    ax.bar(x, np.nan_to_num(max_mm), color="tab:orange", alpha=0.5, label="max")
    ax.bar(x, np.nan_to_num(rms_mm), color="tab:blue", label="RMS")
    ax.set_xticks(x, labels, rotation=90, fontsize=7)
    ax.set_ylabel("IK marker error (mm)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)
    return path
