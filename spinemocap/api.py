"""The public face of spinemocap: what plugins and scripts may import.

Everything a plugin author or a script needs is importable from here, and only from here: the
project's internal modules may move, these names stay. Track and export from Python::

    from spinemocap import api

    track = api.track("SESSION", "session.track.npz", mrf="fast")    # labelled 3D dots
    api.export(track, c3d="out.c3d", trc="out.trc")                  # and opensim="opensim_out/"
    report = api.evaluate(track, "SESSION")                          # synthetic ground truth
    print(report.overall.mean_mm, report.overall.median_mm, report.overall.p95_mm)

Groups (see ``docs/architecture.md``):

* plugin records and hooks — :class:`TapeDetectorPlugin`, :class:`DotDetectorPlugin`,
  :class:`SolverPlugin`, :class:`MrfPlugin`, :class:`LayoutPlugin`, :class:`ExporterPlugin`,
  :class:`CalibrationReaderPlugin`, :class:`BodyModelPlugin`, :data:`hookimpl`, :class:`Registry`;
* protocols an implementation satisfies — :class:`TapeDetector`, :class:`DotDetector`,
  :class:`LpSolver`, :class:`MrfVariant`, :class:`Exporter`, :class:`CalibrationReader`;
* values between stages — :class:`Dots2D`, :class:`FrameDetections`, :class:`TapeFit`,
  :class:`Trajectories`, :class:`DotStatus`, :class:`FitFailure`, layouts (:class:`TapeLayout`,
  :func:`kinesio_layout`), cameras (:class:`Camera`, :class:`Rig`), programs
  (:class:`BinaryProgram`, :class:`LpResult`, :class:`LpStatus`);
* the fit, for MRF variants — :func:`fit_tape`, :class:`TapeFitter`, :class:`VariantParams`,
  :class:`Optimisers`, the four optimisers, :class:`FitProblem`, :func:`from_options`;
* files — :func:`atomic_path`, :func:`write_atomic`, :func:`write_text_atomic`,
  :func:`open_session`, :func:`read_calibration`, :func:`read_anipose_toml`,
  :func:`load_ground_truth`, :func:`read_track`, :func:`write_c3d`, :func:`write_trc`,
  :func:`export_opensim` / :class:`OpenSimOptions`;
* errors — :class:`SpinemocapError` and its kinds;
* whole jobs — :func:`track`, :func:`export`, :func:`evaluate`.

Names of the last three groups load on first use (they pull in OpenCV, the fit and the
exporters), so a plugin module that imports records and hooks from here stays light.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from spinemocap.errors import (
    CalibrationError,
    ConfigError,
    ExportError,
    InputError,
    LayoutError,
    PluginError,
    SessionError,
    SpinemocapError,
    TrackFileError,
)
from spinemocap.geometry import Camera, Rig
from spinemocap.io.atomic import atomic_path, write_atomic, write_text_atomic
from spinemocap.layout import TapeLayout, kinesio_layout
from spinemocap.optim.lp import BinaryProgram, LpResult, LpStatus
from spinemocap.plugin.hookspecs import hookimpl
from spinemocap.plugin.protocols import (
    CalibrationReader,
    DotDetector,
    Exporter,
    LpSolver,
    MrfVariant,
    TapeDetector,
)
from spinemocap.plugin.records import (
    BodyModelPlugin,
    CalibrationReaderPlugin,
    DotDetectorPlugin,
    ExporterPlugin,
    LayoutPlugin,
    MrfPlugin,
    PluginRecord,
    SolverPlugin,
    TapeDetectorPlugin,
)
from spinemocap.types import Dots2D, DotStatus, FitFailure, FrameDetections, TapeFit, Trajectories

if TYPE_CHECKING:
    from spinemocap.evaluation.tracks import Evaluation
    from spinemocap.io.track import Track
    from spinemocap.plugin.registry import Registry

_LAZY: dict[str, str] = {
    "Registry": "spinemocap.plugin.registry",
    "FitProblem": "spinemocap.stages.fit.problem",
    "fit_tape": "spinemocap.stages.fit.fitter",
    "TapeFitter": "spinemocap.stages.fit.fitter",
    "VariantParams": "spinemocap.stages.fit.fitter",
    "Optimisers": "spinemocap.stages.fit.fitter",
    "mrf1_continuous": "spinemocap.stages.fit.mrf1",
    "mrf1_particle_bp": "spinemocap.stages.fit.mrf1",
    "mrf2_continuous": "spinemocap.stages.fit.mrf2",
    "mrf2_particle_bp": "spinemocap.stages.fit.mrf2",
    "from_options": "spinemocap.options",
    "open_session": "spinemocap.io.session",
    "read_calibration": "spinemocap.io.calibration",
    "read_anipose_toml": "spinemocap.io.anipose_toml",
    "load_ground_truth": "spinemocap.io.ground_truth",
    "Track": "spinemocap.io.track",
    "read_track": "spinemocap.io.track",
    "write_c3d": "spinemocap.export.c3d",
    "write_trc": "spinemocap.export.trc",
    "OpenSimOptions": "spinemocap.export.opensim.export",
    "export_opensim": "spinemocap.export.opensim.export",
    "Evaluation": "spinemocap.evaluation.tracks",
    "Progress": "spinemocap.tracking",
    "BodyAxes": "spinemocap.compare.body_model",
    "rotvec_to_matrix_torch": "spinemocap.compare.body_model",
    "anny_model": "spinemocap.synth.anny_body",
}

__all__ = [
    "BinaryProgram", "BodyModelPlugin", "CalibrationError", "CalibrationReader", "CalibrationReaderPlugin", "Camera", "ConfigError",
    "DotDetector", "DotDetectorPlugin", "DotStatus", "Dots2D", "ExportError", "Exporter", "ExporterPlugin",
    "FitFailure", "FrameDetections", "InputError", "LayoutError", "LayoutPlugin", "LpResult", "LpSolver",
    "LpStatus", "MrfPlugin", "MrfVariant", "PluginError", "PluginRecord", "Rig", "SessionError", "SolverPlugin",
    "SpinemocapError", "TapeDetector", "TapeDetectorPlugin", "TapeFit", "TapeLayout", "TrackFileError",
    "Trajectories", "atomic_path", "evaluate", "export", "hookimpl", "kinesio_layout", "track", "write_atomic",
    "write_text_atomic", *_LAZY,
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'spinemocap.api' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)


def track(session: str | Path, output: str | Path | None = None, *, config: str | Path | None = None,
          registry: Registry | None = None, progress: Any = None, restart: bool = False,
          **options: Any) -> Track:
    """Track a session folder and write its track file; what ``spinemocap track`` does.

    Parameters
    ----------
    session : the session folder (``calibration.toml`` + ``videos/`` or ``images/``).
    output : the track file (default ``SESSION/track.npz``).
    config : a TOML config file; ``options`` override it.
    registry : the plugins (default: built-ins and installed entry points).
    progress : called with a :class:`Progress` as frames finish.
    restart : discard a partial run instead of resuming it.
    **options : any :class:`~spinemocap.config.TrackConfig` field, e.g. ``mrf="pbp"``,
        ``cameras=["cam0", "cam1"]``, ``frames={"start": 0, "stop": 100}``, ``temporal=False``,
        ``method="paper"`` (a method preset: docs/methods.md).
    """
    from spinemocap.config import read_config_file, resolve_config
    from spinemocap.tracking import run_track

    file_values = read_config_file(config) if config is not None else {}
    resolved = resolve_config(file_values, options, source=str(config) if config else "<options>")
    out = Path(session) / "track.npz" if output is None else Path(output)
    return run_track(session, out, resolved, progress=progress, restart=restart, registry=registry)


def export(track: Track | str | Path, *, c3d: str | Path | None = None, trc: str | Path | None = None,
           opensim: str | Path | None = None, registry: Registry | None = None,
           **exporters: str | Path) -> list[Path]:
    """Export a track (or a track file) with the exporter plugins; returns the files written.

    ``c3d``, ``trc`` and ``opensim`` (a folder) name the built-in exporters' outputs; any other
    exporter plugin is given by name, e.g. ``csv="dots.csv"``. Options are the exporters' defaults
    (``spinemocap export`` exposes them).
    """
    from spinemocap.io.track import Track as TrackFile
    from spinemocap.io.track import read_track
    from spinemocap.plugin.registry import Registry as Plugins

    loaded = track if isinstance(track, TrackFile) else read_track(track)
    registry = Plugins.load() if registry is None else registry
    targets = {name: path for name, path in {"c3d": c3d, "trc": trc, "opensim": opensim, **exporters}.items()
               if path is not None}
    if not targets:
        raise ExportError("nothing to export: give c3d=, trc=, opensim= or an exporter plugin's name")
    written: list[Path] = []
    for name, path in targets.items():
        exporter = registry.exporters.get(name).factory()
        written.extend(exporter.export(loaded.trajectories, Path(path), layout=loaded.layout))
    return written


def evaluate(track: Track | str | Path, ground_truth: str | Path) -> Evaluation:
    """Errors (mm) of a track against a synthetic session's ground truth (the session or its
    ``ground_truth/`` folder): ``.overall`` has ``mean_mm``, ``median_mm``, ``p95_mm``."""
    from spinemocap.evaluation.tracks import evaluate_track
    from spinemocap.io.track import Track as TrackFile
    from spinemocap.io.track import read_track

    loaded = track if isinstance(track, TrackFile) else read_track(track)
    return evaluate_track(loaded, ground_truth)
