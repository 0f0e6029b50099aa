"""MRF1, MRF2 and the two built-in variants against simulated ground truth.

Errors are 3D distances to the true dot centres (mm). Small rig and few frames to stay fast; the
benchmark (``benchmarks/bench_mrf.py``) measures the same on rendered captures.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from spinemocap.errors import ConfigError
from spinemocap.geometry.projector import Projector
from spinemocap.layout import kinesio_layout
from spinemocap.optim.pbp import PbpSchedule
from spinemocap.plugin.registry import Registry
from spinemocap.stages.fit.checks import check_fit
from spinemocap.stages.fit.mrf1 import Mrf1Params, mrf1_continuous, mrf1_particle_bp
from spinemocap.stages.fit.mrf2 import mrf2_continuous
from spinemocap.stages.fit.template import initialise_template
from spinemocap.synth.fit_problems import BackPose, SimScenario, simulate_fit_problem
from spinemocap.synth.observe import arc_rig
from spinemocap.types import DotStatus, FitFailure

LAYOUT = kinesio_layout(9)
RIG = arc_rig(6, size_px=(816, 533), focal_px=1000.0)
QUICK_PBP = Mrf1Params(particles=20, schedule=PbpSchedule(iterations=8, slice_steps=3))


def sims(scenario: SimScenario, n: int, seed: int):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        pose = BackPose(twist_deg=rng.uniform(-20, 20), lateral_deg=rng.uniform(-15, 15),
                        bend_radius_m=rng.uniform(0.4, 1.2))
        out.append(simulate_fit_problem(LAYOUT, RIG, pose, scenario, rng))
    return out


def errors_mm(positions_mm: np.ndarray, truth_m: np.ndarray) -> np.ndarray:
    return np.linalg.norm(positions_mm - truth_m * 1000, axis=1)


def labels_correct(positions_mm: np.ndarray, truth_m: np.ndarray) -> bool:
    d = np.linalg.norm(positions_mm[:, None] - truth_m[None] * 1000, axis=-1)
    return bool(np.all(np.argmin(d, axis=1) == np.arange(len(d))))


def test_mrf1_both_optimisers_fit_the_feasible_points() -> None:
    for sim in sims(SimScenario(images=False, masks=False, n_ghosts=2), 3, 1):
        init = initialise_template(sim.problem)
        assert init is not None
        cloud = sim.problem.feasible().positions_mm
        seen = sim.views >= 2
        for result in (mrf1_continuous(cloud, init, LAYOUT), mrf1_particle_bp(cloud, init, LAYOUT, QUICK_PBP)):
            e = errors_mm(result.positions_mm, sim.truth_m)
            assert e[seen].mean() < 0.5
            assert labels_correct(result.positions_mm, sim.truth_m)
            assert set(result.energies) == {"mrf1", "mrf1_unary", "mrf1_pairwise"}


def test_particle_bp_recovers_a_start_one_row_off() -> None:
    # the whole template moved one row (22 mm) along the tape and turned 3°: particle BP's mobility
    # proposals let it slide back; the continuous optimiser locks onto the neighbouring dots.
    recovered = 0
    cases = sims(SimScenario(images=False, masks=False), 4, 2)
    for sim in cases:
        init = initialise_template(sim.problem)
        assert init is not None
        a = np.deg2rad(3.0)
        n = init.normals.mean(axis=0) / np.linalg.norm(init.normals.mean(axis=0))
        k = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
        rot = np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k
        c = init.positions_mm.mean(axis=0)
        moved = (init.positions_mm - c) @ rot.T + c + 22.0 * init.tangents
        off = dataclasses.replace(init, positions_mm=moved)
        cloud = sim.problem.feasible().positions_mm
        recovered += labels_correct(mrf1_particle_bp(cloud, off, LAYOUT, QUICK_PBP).positions_mm, sim.truth_m)
    assert recovered >= len(cases) - 1


def test_mrf2_places_dots_seen_once_or_never() -> None:
    hidden = tuple(int(i) for i in np.flatnonzero(np.isin(LAYOUT.rows, (1, 5))))
    proj = Projector.of(RIG)
    once_1, once_2 = [], []
    for sim in sims(SimScenario(occluded_dots_but_one=hidden, n_balls=4), 3, 3):
        init = initialise_template(sim.problem, projector=proj)
        assert init is not None
        r1 = mrf1_continuous(sim.problem.feasible().positions_mm, init, LAYOUT)
        r2 = mrf2_continuous(sim.problem, r1.positions_mm, r1.stretch, projector=proj)
        e1, e2 = errors_mm(r1.positions_mm, sim.truth_m), errors_mm(r2.positions_mm, sim.truth_m)
        once = sim.views == 1
        assert once.any()
        # on this coarse rig (≈ 2.5 mm per pixel at the tape) the one view adds little to the
        # neighbours' interpolation; MRF2 must keep those dots close and not spoil the measured ones
        assert e2[once].mean() < 1.0
        assert e2[sim.views >= 2].mean() < 0.6
        once_1.append(e1[once].mean())
        once_2.append(e2[once].mean())
    # over the three frames (one frame's 3–4 such dots move by ±0.1 mm with the association rounds)
    assert np.mean(once_2) < np.mean(once_1) + 0.3


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry.load(load_entry_points=False)


@pytest.mark.parametrize("name", ["fast", "pbp"])
def test_variant_estimates_every_dot_with_the_right_label_and_status(registry: Registry, name: str) -> None:
    options = {"mrf1": {"particles": 20, "schedule": {"iterations": 8}}} if name == "pbp" else {}
    variant = registry.mrf_variants.get(name).factory(**options)
    hidden = tuple(int(i) for i in np.flatnonzero(LAYOUT.rows == 9))
    for sim in sims(SimScenario(occluded_dots_but_one=hidden, n_balls=5, n_ghosts=1), 2, 4):
        fit = variant.fit(sim.problem)
        assert np.all(fit.status != DotStatus.MISSING)
        assert labels_correct(fit.positions_m * 1000, sim.truth_m)
        e = errors_mm(fit.positions_m * 1000, sim.truth_m)
        assert e.mean() < 1.0 and e.max() < 3.0
        assert fit.ok and fit.failure == FitFailure.NONE and fit.template_source == "search"
        for key in ("template_cost", "template_margin", "mrf1", "mrf2"):
            assert key in fit.energies
        # status follows the supporting cameras
        np.testing.assert_array_equal(fit.status == DotStatus.MEASURED, fit.n_cams >= 2)
        np.testing.assert_array_equal(fit.status == DotStatus.INFERRED_ONE_VIEW, fit.n_cams == 1)
        assert np.all(np.isfinite(fit.residual_px[fit.n_cams > 0]))
        assert np.nanmax(fit.residual_px) < 2.0


def test_fast_warm_start_over_a_sequence(registry: Registry) -> None:
    fast = registry.mrf_variants.get("fast").factory()
    rng = np.random.default_rng(8)
    previous = None
    hidden = tuple(int(i) for i in np.flatnonzero(np.isin(LAYOUT.rows, (1, 2, 9))))
    for t in range(4):
        pose = BackPose(twist_deg=2.0 * t, base_m=(0.003 * t, 0.0, 1.05 + 0.002 * t))
        # rows 1, 2 and 9 hidden everywhere and no masks: only the previous frame tells the rows
        scenario = SimScenario(masks=False, images=False, occluded_dots=hidden if t else ())
        sim = simulate_fit_problem(LAYOUT, RIG, pose, scenario, rng)
        fit = fast.fit(sim.problem, previous=previous)
        assert labels_correct(fit.positions_m * 1000, sim.truth_m), t
        assert fit.template_source == ("warm" if t else "search")
        previous = fit


def test_a_frame_without_feasible_points_fails_and_says_so(registry: Registry) -> None:
    sim = sims(SimScenario(images=False), 1, 9)[0]
    p = sim.problem
    empty = dataclasses.replace(p, selection=dataclasses.replace(p.selection, selected=np.zeros_like(p.selection.selected)))
    fit = registry.mrf_variants.get("fast").factory().fit(empty)
    assert np.all(fit.status == DotStatus.MISSING) and np.all(np.isnan(fit.positions_m))
    assert not fit.ok and fit.failure == FitFailure.NOTHING_TO_FIT and fit.energies == {}


def test_checks_catch_folds_flips_and_tears() -> None:
    sim = sims(SimScenario(images=False), 1, 10)[0]
    truth = sim.truth_m * 1000
    up = np.array([0.0, 0.0, 1.0])
    towards = np.array([0.0, -1.0, 0.0])
    assert check_fit(truth, LAYOUT, up, towards) == FitFailure.NONE
    upside_down = truth.copy()
    upside_down[:, 2] = 2 * truth[:, 2].mean() - truth[:, 2]
    assert check_fit(upside_down, LAYOUT, up, towards) == FitFailure.FLIPPED
    mirrored = truth.copy()
    mirrored[:, 0] = -truth[:, 0]  # left and right swapped
    assert check_fit(mirrored, LAYOUT, up, towards) == FitFailure.FLIPPED
    folded = truth.copy()
    top = LAYOUT.rows >= 6
    folded[top, 2] = 2 * truth[LAYOUT.rows == 5, 2].mean() - truth[top, 2]  # the top half folded down
    assert check_fit(folded, LAYOUT, up, towards) in (FitFailure.FOLDED, FitFailure.TORN)
    torn = truth.copy()
    torn[0] += np.array([0.0, 0.0, -40.0])
    assert check_fit(torn, LAYOUT, up, towards) == FitFailure.TORN


def test_options_are_checked(registry: Registry) -> None:
    factory = registry.mrf_variants.get("fast").factory
    fitter = factory(mrf1={"rounds": 2, "weights": {"theta1": 0.3}}, template={"stretch_range": [0.8, 1.2]})
    assert fitter.params.mrf1.rounds == 2 and fitter.params.mrf1.weights.theta1 == 0.3
    assert fitter.params.template.stretch_range == (0.8, 1.2)
    with pytest.raises(ConfigError, match="choose from"):
        factory(mrf3={})
    with pytest.raises(ConfigError, match="mrf1"):
        factory(mrf1={"particles": 1})


def test_a_lone_end_row_dropped_by_the_edge_selection_is_recovered(registry: Registry) -> None:
    # row 8 hidden from every camera; row 9's points exist but the LP selected none of their edges
    hidden = tuple(int(i) for i in np.flatnonzero(LAYOUT.rows == 8))
    lone = tuple(int(i) for i in np.flatnonzero(LAYOUT.rows == 9))
    fast = registry.mrf_variants.get("fast").factory()
    for sim in sims(SimScenario(occluded_dots=hidden, unselected_dots=lone), 3, 12):
        fit = fast.fit(sim.problem)
        assert labels_correct(fit.positions_m * 1000, sim.truth_m)
        e = errors_mm(fit.positions_m * 1000, sim.truth_m)
        assert e[list(lone)].max() < 1.5  # a coarse rig: ≈ 2.5 mm per pixel at the tape
        assert np.all(fit.status[list(lone)] == DotStatus.MEASURED)


def test_mrf2_particle_bp_with_the_papers_proposals() -> None:
    """MRF2's particle BP with the paper's particle set (slice sampling ∪ mobility ∪ k nearest points
    of F, no blob rays, no random walk): the proposals are what they say, and the fit is good."""
    from spinemocap.stages.fit.image_cost import build_image_cost
    from spinemocap.stages.fit.mrf2 import Mrf2Params, _Mrf2Model, _setup, mrf2_particle_bp

    proj = Projector.of(RIG)
    sim = sims(SimScenario(n_balls=2), 1, 4)[0]
    problem = sim.problem
    init = initialise_template(problem, projector=proj)
    assert init is not None
    r1 = mrf1_continuous(problem.feasible().positions_mm, init, LAYOUT)
    schedule = PbpSchedule(iterations=4, sweeps=2, slice_steps=3, temperature=(0.5, 0.05),
                           walk_sigma=(1.0, 0.05), walkers=0)
    params = Mrf2Params(particles=8, schedule=schedule, blob_rays=False, mobility=True, k_nearest=3)
    # the model's proposals: a neighbour moved by its expected edge vector lands on the node's own
    # position when the fit is exact; the k nearest points are points of F
    truth = sim.truth_m * 1000.0
    stretch = np.ones(LAYOUT.n_dots)
    s = _setup(problem, proj, truth, stretch, params.weights)
    image = build_image_cost(problem, proj, truth, s.visible)
    cloud = problem.feasible().positions_mm
    model = _Mrf2Model(problem, proj, image, s, truth, params.weights, blob_rays=False, mobility=True,
                       cloud_mm=cloud, k_nearest=3)
    out = model.proposals(truth, np.random.default_rng(0))
    assert out.shape[1] == model.mob_width + 3 and model.proposal_counts()["blob_rays"] == 0
    moved = out[model.mob_node, 2 * model.mob_slot]
    assert np.median(np.linalg.norm(moved - truth[model.mob_node], axis=1)) < 3.0  # layout vs bent back
    np.testing.assert_array_equal(out[model.mob_node, 2 * model.mob_slot + 1], truth[model.mob_src])
    near = out[:, model.mob_width:]
    assert np.all(np.min(np.linalg.norm(near[:, :, None] - cloud[None, None], axis=-1), axis=-1) < 1e-9)
    r2 = mrf2_particle_bp(problem, r1.positions_mm, r1.stretch, params, projector=proj)
    assert r2.diagnostics["optimiser"] == "particle_bp"
    assert r2.diagnostics["proposals"] == {"slice": 8, "walk": 0, "blob_rays": 0, "mobility": model.mob_width,
                                           "k_nearest": 3}
    assert labels_correct(r2.positions_mm, sim.truth_m)
    assert errors_mm(r2.positions_mm, sim.truth_m)[sim.views >= 2].mean() < 1.0
