"""Registers the built-in exporters: ``c3d``, ``trc``, ``opensim`` (needs opensim), ``csv`` and ``csv-wide``.

Implementations are imported lazily inside the factories (``opensim`` is optional); the records
list the modules they need, so a missing one makes that exporter unavailable with the reason.
"""

from __future__ import annotations

from typing import Any

from spinemocap.api import ExporterPlugin, hookimpl


def _c3d(**options: Any) -> Any:
    from spinemocap_exporters.exporters import C3dExporter

    return C3dExporter(**options)


def _trc(**options: Any) -> Any:
    from spinemocap_exporters.exporters import TrcExporter

    return TrcExporter(**options)


def _opensim(**options: Any) -> Any:
    from spinemocap_exporters.exporters import OpenSimExporter

    return OpenSimExporter(**options)


def _csv_wide(**options: Any) -> Any:
    from spinemocap_exporters.wide_csv_exporter import WideCsvExporter

    return WideCsvExporter(**options)


def _csv(**options: Any) -> Any:
    from spinemocap_exporters.csv_exporter import CsvExporter

    return CsvExporter(**options)


@hookimpl
def spinemocap_exporters() -> list[ExporterPlugin]:
    return [
        ExporterPlugin(
            name="c3d", factory=_c3d, requires=("ezc3d",), suffix=".c3d",
            description="C3D (ezc3d): one POINT per dot in mm, residual −1/0/>0, status as analog channels",
        ),
        ExporterPlugin(
            name="trc", factory=_trc, suffix=".trc",
            description="TRC for OpenSim: Y-up, mm or m, NaN for missing markers",
        ),
        ExporterPlugin(
            name="opensim", factory=_opensim, requires=("opensim",), suffix="",
            description="OpenSim spine model (generated or --model) + inverse kinematics → folder",
        ),
        ExporterPlugin(
            name="csv", factory=_csv, suffix=".csv",
            description="tidy CSV: one row per frame and dot (the plugin-authoring example)",
        ),
        ExporterPlugin(
            name="csv-wide", factory=_csv_wide, suffix=".csv",
            description="Anipose-style wide CSV: one row per frame, label_x/_y/_z/_error/_ncams columns (mm)",
        ),
    ]
