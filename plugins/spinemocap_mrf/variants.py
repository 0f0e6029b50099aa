"""The built-in MRF variants: ``pbp`` (the paper's particle BP) and ``fast`` (continuous).

Both run the same stages on the same energies (``spinemocap.stages``): template initialisation
with the row-offset search (:mod:`~spinemocap.stages.fit.template`), MRF1, MRF2, then support/status
labelling and sanity checks. They differ in the optimiser:

* ``pbp`` — MRF1 and MRF2 by max-product particle belief propagation (slice sampling, mobility
  and k-nearest-point proposals); robust to a start that is off by a dot, slow (≈ 0.1–0.5 s);
* ``fast`` — MRF1 and MRF2 by Levenberg–Marquardt with robust nearest-point / nearest-blob
  assignment; needs a correct start (which the row-offset search provides), a few ms per stage,
  and warm-starts from the previous frame in temporal mode (rigid ICP of the previous fit).

``energies`` of the returned fit: ``template_cost``, ``template_margin`` (runner-up minus chosen
hypothesis: small = ambiguous frame), ``template_source`` (0 search, 1 warm, 2 plain),
``row_offset`` (layout row of the anchor row cluster), ``mrf1*``, ``mrf2``, ``fit_ok`` (1/0) and
``fit_failure`` (:mod:`spinemocap.stages.fit.checks` codes).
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
from spinemocap.stages.fit.checks import NOTHING_TO_FIT, check_fit
from spinemocap.stages.fit.labels import label_fit, missing_fit
from spinemocap.stages.fit.mrf1 import Mrf1Params, Mrf1Result, mrf1_continuous, mrf1_particle_bp
from spinemocap.stages.fit.mrf2 import Mrf2Params, Mrf2Result, mrf2_continuous, mrf2_particle_bp
from spinemocap.stages.fit.problem import FitProblem
from spinemocap.stages.fit.template import TemplateParams, initialise_template, supporting_cloud
from spinemocap.types import TapeFit
from spinemocap_mrf.options import from_options

_SOURCES = {"search": 0.0, "warm": 1.0, "plain": 2.0}


@dataclass(frozen=True, slots=True)
class VariantParams:
    """Parameters of a variant: ``template``, ``mrf1``, ``mrf2`` (see their classes) and
    ``label_gate_fraction`` (blob gate of the final support count, fraction of the closest dot
    spacing). Options from a config arrive as nested tables with these names."""

    template: TemplateParams = field(default_factory=TemplateParams)
    mrf1: Mrf1Params = field(default_factory=Mrf1Params)
    mrf2: Mrf2Params = field(default_factory=Mrf2Params)
    label_gate_fraction: float = 0.35


Mrf1Fn = Callable[..., Mrf1Result]
Mrf2Fn = Callable[..., Mrf2Result]


class TapeFitter:
    """Template → MRF1 → MRF2 → labels with the given optimisers."""

    name = "base"

    def __init__(self, params: VariantParams, mrf1: Mrf1Fn, mrf2: Mrf2Fn) -> None:
        self.params = params
        self._mrf1 = mrf1
        self._mrf2 = mrf2
        self._projector: tuple[Rig, Projector] | None = None
        self.last_timings_s: dict[str, float] = {}
        self.last_cpu_s: dict[str, float] = {}

    def projector(self, rig: Rig) -> Projector:
        if self._projector is None or self._projector[0] is not rig:
            self._projector = (rig, Projector.of(rig))
        return self._projector[1]

    def fit(self, problem: FitProblem, *, previous: TapeFit | None = None) -> TapeFit:
        """Fit every dot of ``problem``'s layout, warm-started from ``previous`` when given.

        Stage times of the last call: ``last_timings_s`` (wall) and ``last_cpu_s`` (this process's
        CPU time), keys ``template``, ``mrf1``, ``mrf2``, ``labels``.
        """
        p = self.params
        layout = problem.layout
        projector = self.projector(problem.rig)
        clock = _Clock()
        init = initialise_template(problem, p.template, previous=previous, projector=projector)
        clock.lap("template")
        if init is None:
            self._timings(clock)
            return missing_fit(layout.n_dots, {"fit_ok": 0.0, "fit_failure": float(NOTHING_TO_FIT)})
        cloud = supporting_cloud(problem, init)
        r1 = self._mrf1(cloud, init, layout, p.mrf1)
        clock.lap("mrf1")
        r2 = self._mrf2(problem, r1.positions_mm, r1.stretch, p.mrf2, projector=projector)
        clock.lap("mrf2")
        energies: dict[str, float] = {
            "template_cost": init.cost, "template_margin": init.margin if math.isfinite(init.margin) else 1e9,
            "template_source": _SOURCES.get(init.source, -1.0), "row_offset": float(init.anchor_row),
            **r1.energies, **r2.energies,
        }
        towards = projector.centres_mm.mean(axis=0) - r2.positions_mm.mean(axis=0)
        failure = check_fit(r2.positions_mm, layout, problem.up, towards / np.linalg.norm(towards))
        energies["fit_ok"] = float(failure == 0)
        energies["fit_failure"] = float(failure)
        if failure:
            fit = missing_fit(layout.n_dots, energies)
        else:
            fit = label_fit(problem, projector, r2.positions_mm, r2.normals, energies,
                            gate_fraction=p.label_gate_fraction, max_view_angle_deg=p.mrf2.weights.max_view_angle_deg)
        clock.lap("labels")
        self._timings(clock)
        return fit

    def _timings(self, clock: _Clock) -> None:
        self.last_timings_s = dict(clock.wall)
        self.last_cpu_s = dict(clock.cpu)


class _Clock:
    """Wall and CPU time of consecutive laps."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._w, self._c = time.perf_counter(), time.process_time()

    def lap(self, name: str) -> None:
        w, c = time.perf_counter(), time.process_time()
        self.wall[name], self.cpu[name] = w - self._w, c - self._c
        self._w, self._c = w, c


class PbpFitter(TapeFitter):
    """``pbp``: MRF1 and MRF2 by particle max-product belief propagation (the paper's optimiser)."""

    name = "pbp"

    def __init__(self, params: VariantParams) -> None:
        super().__init__(params, mrf1_particle_bp, mrf2_particle_bp)


class FastFitter(TapeFitter):
    """``fast``: MRF1 and MRF2 by Levenberg–Marquardt with robust assignment, warm-startable."""

    name = "fast"

    def __init__(self, params: VariantParams) -> None:
        super().__init__(params, mrf1_continuous, mrf2_continuous)


def make_pbp(**options: Any) -> PbpFitter:
    """``pbp`` factory; options: nested tables ``template``, ``mrf1``, ``mrf2`` (see :class:`VariantParams`)."""
    return PbpFitter(from_options(VariantParams, options))


def make_fast(**options: Any) -> FastFitter:
    """``fast`` factory; options as for :func:`make_pbp`."""
    return FastFitter(from_options(VariantParams, options))
