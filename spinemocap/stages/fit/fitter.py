"""The fit of one frame: template → MRF1 → MRF2 → sanity checks → labels (``docs/model_fitting.md``).

:func:`fit_tape` is the orchestration every MRF variant shares; a variant only chooses the two
optimisers (:class:`Optimisers`): particle max-product BP (``pbp``, the paper's) or
Levenberg–Marquardt with robust assignment (``fast``). :class:`TapeFitter` binds parameters and
optimisers into an :class:`~spinemocap.plugin.protocols.MrfVariant` and caches the stacked
projector of the rig.

``energies`` of the returned fit: ``template_cost``, ``template_margin`` (runner-up minus chosen
hypothesis: small = ambiguous frame), ``row_offset`` (layout row of the anchor row cluster),
``mrf1*`` and ``mrf2*`` terms; the outcome is typed: ``failure`` (:class:`~spinemocap.types.FitFailure`)
and ``template_source`` (``search``, ``warm``, ``plain``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spinemocap.geometry import Rig
from spinemocap.geometry.projector import Projector
from spinemocap.stages.fit.checks import check_fit
from spinemocap.stages.fit.labels import label_fit, missing_fit
from spinemocap.stages.fit.mrf1 import Mrf1Params, Mrf1Result
from spinemocap.stages.fit.mrf2 import Mrf2Params, Mrf2Result
from spinemocap.stages.fit.problem import FitProblem
from spinemocap.stages.fit.template import TemplateParams, initialise_template, supporting_cloud
from spinemocap.types import FitFailure, TapeFit

Mrf1Fn = Callable[..., Mrf1Result]
"""``(cloud_mm, init, layout, params: Mrf1Params) -> Mrf1Result``."""
Mrf2Fn = Callable[..., Mrf2Result]
"""``(problem, positions_mm, stretch, params: Mrf2Params, *, projector) -> Mrf2Result``."""

STAGES: tuple[str, ...] = ("template", "mrf1", "mrf2", "labels")


@dataclass(frozen=True, slots=True)
class VariantParams:
    """Parameters of a fit: ``template``, ``mrf1``, ``mrf2`` (see their classes),
    ``label_gate_fraction`` (blob gate of the final support count, fraction of the closest dot
    spacing) and ``supplement_cloud`` (MRF1's cloud is ``F`` plus, near template dots without a
    feasible point, the candidate points the LP left out: :func:`supporting_cloud`; default True,
    not in the paper, whose MRF1 sees ``F`` only). Options from a config arrive as nested tables
    with these names."""

    template: TemplateParams = field(default_factory=TemplateParams)
    mrf1: Mrf1Params = field(default_factory=Mrf1Params)
    mrf2: Mrf2Params = field(default_factory=Mrf2Params)
    label_gate_fraction: float = 0.35
    supplement_cloud: bool = True


@dataclass(frozen=True, slots=True)
class Optimisers:
    """The two optimisers of a variant: MRF1 (template alignment) and MRF2 (image refinement)."""

    mrf1: Mrf1Fn
    mrf2: Mrf2Fn


@dataclass(slots=True)
class StageClock:
    """Wall and CPU seconds of consecutive stages (keys: :data:`STAGES`)."""

    wall_s: dict[str, float] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)
    _wall: float = field(default_factory=time.perf_counter)
    _cpu: float = field(default_factory=time.process_time)

    def lap(self, name: str) -> None:
        wall, cpu = time.perf_counter(), time.process_time()
        self.wall_s[name], self.cpu_s[name] = wall - self._wall, cpu - self._cpu
        self._wall, self._cpu = wall, cpu


def fit_tape(problem: FitProblem, params: VariantParams, optimisers: Optimisers, *,
             previous: TapeFit | None = None, projector: Projector | None = None,
             clock: StageClock | None = None, diagnostics: dict[str, Any] | None = None) -> TapeFit:
    """Fit every dot of ``problem``'s layout, warm-started from ``previous`` when given.

    Parameters
    ----------
    problem : FitProblem
        The frame: layout, rig, selected edges, detections, grey images and masks.
    params : VariantParams
    optimisers : Optimisers
    previous : TapeFit, optional
        The previous frame's fit (temporal mode): a warm start of the template.
    projector : Projector, optional
        The rig stacked for projection (built from ``problem.rig`` when not given).
    clock : StageClock, optional
        Receives the stage times.
    diagnostics : dict, optional
        Receives what ran: ``template`` (the initialisation's source: search, plain or warm),
        ``cloud_points`` (MRF1's cloud), ``mrf1`` and ``mrf2`` (each optimiser's diagnostics:
        ``optimiser`` particle_bp or levenberg_marquardt, and for particle BP the proposals per
        node and iteration).

    Returns
    -------
    TapeFit
        Labelled dots in metres, or every dot missing with the reason in ``failure``.
    """
    layout = problem.layout
    projector = Projector.of(problem.rig) if projector is None else projector
    clock = StageClock() if clock is None else clock
    init = initialise_template(problem, params.template, previous=previous, projector=projector)
    clock.lap("template")
    if init is None:
        return missing_fit(layout.n_dots, FitFailure.NOTHING_TO_FIT)
    cloud = supporting_cloud(problem, init) if params.supplement_cloud else problem.feasible().positions_mm
    r1 = optimisers.mrf1(cloud, init, layout, params.mrf1)
    clock.lap("mrf1")
    r2 = optimisers.mrf2(problem, r1.positions_mm, r1.stretch, params.mrf2, projector=projector)
    clock.lap("mrf2")
    if diagnostics is not None:
        diagnostics.update({"template": init.source, "cloud_points": len(cloud),
                            "mrf1": dict(r1.diagnostics), "mrf2": dict(r2.diagnostics)})
    energies: dict[str, float] = {
        "template_cost": init.cost, "template_margin": init.margin if math.isfinite(init.margin) else 1e9,
        "row_offset": float(init.anchor_row), **r1.energies, **r2.energies,
    }
    towards = projector.centres_mm.mean(axis=0) - r2.positions_mm.mean(axis=0)
    failure = check_fit(r2.positions_mm, layout, problem.up, towards / np.linalg.norm(towards))
    if failure:
        fit = missing_fit(layout.n_dots, failure, energies, template_source=init.source)
    else:
        fit = label_fit(problem, projector, r2.positions_mm, r2.normals, energies,
                        gate_fraction=params.label_gate_fraction,
                        max_view_angle_deg=params.mrf2.weights.max_view_angle_deg, template_source=init.source)
    clock.lap("labels")
    return fit


class TapeFitter:
    """An MRF variant: :func:`fit_tape` with fixed parameters and optimisers.

    Stage times of the last call: ``last_timings_s`` (wall) and ``last_cpu_s`` (this process's
    CPU time), keys :data:`STAGES` (those that ran); what ran: ``last_diagnostics`` (see
    :func:`fit_tape`).
    """

    def __init__(self, name: str, params: VariantParams, optimisers: Optimisers) -> None:
        self.name = name
        self.params = params
        self.optimisers = optimisers
        self._projector: tuple[Rig, Projector] | None = None
        self.last_timings_s: dict[str, float] = {}
        self.last_cpu_s: dict[str, float] = {}
        self.last_diagnostics: dict[str, Any] = {}

    def projector(self, rig: Rig) -> Projector:
        """The stacked projector of ``rig``, built once per rig."""
        if self._projector is None or self._projector[0] is not rig:
            self._projector = (rig, Projector.of(rig))
        return self._projector[1]

    def fit(self, problem: FitProblem, *, previous: TapeFit | None = None) -> TapeFit:
        clock = StageClock()
        diagnostics: dict[str, Any] = {"variant": self.name}
        fit = fit_tape(problem, self.params, self.optimisers, previous=previous,
                       projector=self.projector(problem.rig), clock=clock, diagnostics=diagnostics)
        self.last_timings_s, self.last_cpu_s = dict(clock.wall_s), dict(clock.cpu_s)
        self.last_diagnostics = diagnostics
        return fit
