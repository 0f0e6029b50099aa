"""The plugin contract: every hook of the ``spinemocap`` project.

Each hook takes no arguments and returns an iterable of typed records (:mod:`spinemocap.plugin.records`);
a plugin may implement any subset. Implementations may take fewer arguments than the spec, so
specs can grow without breaking plugins. Markers are created once here::

    from spinemocap.plugin.hookspecs import hookimpl
    from spinemocap.plugin.records import LayoutPlugin

    @hookimpl
    def spinemocap_layouts():
        return [LayoutPlugin(name="my-tape", factory=make_my_tape, description="...")]

Register a third-party plugin module through the entry-point group ``spinemocap``::

    [project.entry-points.spinemocap]
    my_tape = "spinemocap_my_tape.plugin"
"""

# Hook specifications have no bodies; pluggy never calls them.
# mypy: disable-error-code="empty-body"
from __future__ import annotations

from collections.abc import Iterable

import pluggy

from spinemocap.plugin.records import (
    RECORD_TYPES,
    BodyModelPlugin,
    CalibrationReaderPlugin,
    DotDetectorPlugin,
    ExporterPlugin,
    LayoutPlugin,
    MrfPlugin,
    SolverPlugin,
    TapeDetectorPlugin,
)

PROJECT = "spinemocap"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def spinemocap_tape_detectors() -> Iterable[TapeDetectorPlugin]:
    """Tape detectors: image → boolean tape mask.

    Example::

        @hookimpl
        def spinemocap_tape_detectors():
            return [TapeDetectorPlugin("hsv", factory=HsvTapeDetector, description="HSV threshold")]
    """


@hookspec
def spinemocap_dot_detectors() -> Iterable[DotDetectorPlugin]:
    """Dot (hole) detectors: image + mask → sub-pixel blob centres, sizes and scores.

    Example::

        @hookimpl
        def spinemocap_dot_detectors():
            return [DotDetectorPlugin("log", factory=LogDotDetector, requires=("skimage",))]
    """


@hookspec
def spinemocap_solvers() -> Iterable[SolverPlugin]:
    """LP/MIP solver backends for the edge-selection program (:class:`spinemocap.optim.lp.BinaryProgram`).

    Example::

        @hookimpl
        def spinemocap_solvers():
            return [SolverPlugin("cplex", factory=CplexSolver, requires=("cplex",))]
    """


@hookspec
def spinemocap_mrf_variants() -> Iterable[MrfPlugin]:
    """Tape-model fitting variants (MRF1 template alignment + MRF2 refinement).

    Example::

        @hookimpl
        def spinemocap_mrf_variants():
            return [MrfPlugin("icp", factory=IcpFit, description="rigid ICP, then refine")]
    """


@hookspec
def spinemocap_layouts() -> Iterable[LayoutPlugin]:
    """Tape layouts by name; ``factory(rows=None)`` returns a :class:`spinemocap.layout.TapeLayout`.

    Example::

        @hookimpl
        def spinemocap_layouts():
            return [LayoutPlugin("kinesio-7cm", factory=lambda rows=None: make_7cm(rows or 9))]
    """


@hookspec
def spinemocap_exporters() -> Iterable[ExporterPlugin]:
    """Exporters of :class:`spinemocap.types.Trajectories` (C3D, TRC, OpenSim, …).

    Example::

        @hookimpl
        def spinemocap_exporters():
            return [ExporterPlugin("csv", factory=CsvExporter, suffix=".csv")]
    """


@hookspec
def spinemocap_calibration_readers() -> Iterable[CalibrationReaderPlugin]:
    """Calibration file readers producing a :class:`spinemocap.geometry.Rig`.

    Example::

        @hookimpl
        def spinemocap_calibration_readers():
            return [CalibrationReaderPlugin("qualisys", factory=QtmReader, suffixes=(".qca",))]
    """


@hookspec
def spinemocap_body_models() -> Iterable[BodyModelPlugin]:
    """Parametric body models for the MoSh-style fit (``spinemocap compare mosh --body-model NAME``).

    Example::

        @hookimpl
        def spinemocap_body_models():
            return [BodyModelPlugin("my-model", factory=MyModel, requires=("torch",), needs_model_path=True)]
    """


HOOK_NAMES: tuple[str, ...] = tuple(record.hook for record in RECORD_TYPES)
"""One hook per plugin kind, in the order of :data:`~spinemocap.plugin.records.RECORD_TYPES`."""
