"""The built-in exporter objects: thin adapters from the Exporter protocol to ``spinemocap.export``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from spinemocap.api import ExportError, Trajectories


def _merge(defaults: dict[str, Any], options: dict[str, Any], allowed: frozenset[str] | set[str], name: str) -> dict[str, Any]:
    unknown = set(options) - allowed
    if unknown:
        raise ExportError(f"{name} exporter: unknown option(s) {', '.join(sorted(unknown))}; "
                          f"known: {', '.join(sorted(allowed))}")
    return {**defaults, **options}


class C3dExporter:
    """C3D via ezc3d. Options: ``layout``, ``units`` ("mm"/"m"), ``status_channels``, ``subject``, ``prefixes``."""

    options = frozenset({"layout", "units", "status_channels", "subject", "prefixes"})

    def __init__(self, **defaults: Any) -> None:
        self.defaults = _merge({}, defaults, self.options, "c3d")

    def export(self, trajectories: Trajectories, out: Path, **options: Any) -> list[Path]:
        from spinemocap.api import write_c3d

        return [write_c3d(trajectories, out, **_merge(self.defaults, options, self.options, "c3d"))]


class TrcExporter:
    """TRC for OpenSim. Options: ``units`` ("mm"/"m"), ``opensim_axes``, ``subject`` (label prefix);
    ``layout`` is accepted and unused."""

    options = frozenset({"layout", "units", "opensim_axes", "subject"})

    def __init__(self, **defaults: Any) -> None:
        self.defaults = _merge({}, defaults, self.options, "trc")

    def export(self, trajectories: Trajectories, out: Path, **options: Any) -> list[Path]:
        from spinemocap.api import write_trc

        merged = _merge(self.defaults, options, self.options, "trc")
        merged.pop("layout", None)
        return [write_trc(trajectories, out, **merged)]


class OpenSimExporter:
    """Spine model + inverse kinematics into the folder ``out``.

    Options: ``layout`` (required), ``progress`` (callback), and every field of
    :class:`spinemocap.export.opensim.export.OpenSimOptions` (``model_path``, ``levels``,
    ``reference``, ``spine_dof``, ``regularisation_scale``, ``marker_noise_mm``, ``skin_depth_m``,
    ``status_weights``, ``accuracy``, ``plots``).
    """

    def __init__(self, **defaults: Any) -> None:
        self.defaults = defaults

    def export(self, trajectories: Trajectories, out: Path, **options: Any) -> list[Path]:
        from dataclasses import fields

        from spinemocap.api import OpenSimOptions, export_opensim

        allowed = {f.name for f in fields(OpenSimOptions)} | {"layout", "progress"}
        merged = _merge(_merge({}, self.defaults, allowed, "opensim"), options, allowed, "opensim")
        layout = merged.pop("layout", None)
        progress = merged.pop("progress", None)
        if layout is None:
            raise ExportError("opensim exporter needs layout= (which row each dot is in)")
        result = export_opensim(trajectories, out, layout, OpenSimOptions(**merged), progress=progress)
        return list(result.files)
