"""Exporters of labelled dot trajectories: C3D, TRC, and an OpenSim spine model with inverse kinematics.

Public API::

    from spinemocap.export import write_c3d, write_trc, export_opensim, OpenSimOptions

``write_c3d`` and ``write_trc`` need only NumPy and ezc3d; everything OpenSim imports ``opensim``
lazily (an optional dependency). See ``docs/export.md``.
"""

from __future__ import annotations

from typing import Any

from spinemocap.export.c3d import write_c3d
from spinemocap.export.trc import write_trc

__all__ = ["OpenSimExport", "OpenSimOptions", "export_opensim", "write_c3d", "write_trc"]


def __getattr__(name: str) -> Any:
    if name in ("OpenSimExport", "OpenSimOptions", "export_opensim"):
        from spinemocap.export.opensim import export as opensim_export

        return getattr(opensim_export, name)
    raise AttributeError(name)
