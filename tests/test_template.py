"""Template initialisation: correct rows and sides from every cue, against simulated ground truth.

A labelling is correct when every placed dot is nearer its own true dot than any other (no row
shift, no left/right swap). Frames are simulated (:mod:`spinemocap.synth.fit_problems`) on a small rig.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from spinemocap.layout import kinesio_layout
from spinemocap.stages.fit.template import TemplateParams, initialise_template
from spinemocap.synth.fit_problems import BackPose, SimScenario, simulate_fit_problem
from spinemocap.synth.observe import arc_rig
from spinemocap.types import DotStatus, TapeFit

LAYOUT = kinesio_layout(9)
RIG = arc_rig(6, size_px=(816, 533), focal_px=1000.0)
END_ROWS = tuple(int(i) for i in np.flatnonzero(np.isin(LAYOUT.rows, (1, 2, 9))))


def poses(n: int, seed: int) -> list[BackPose]:
    rng = np.random.default_rng(seed)
    return [BackPose(twist_deg=rng.uniform(-20, 20), lateral_deg=rng.uniform(-15, 15),
                     bend_radius_m=rng.uniform(0.35, 1.2)) for _ in range(n)]


def labels_correct(positions_mm: np.ndarray, truth_m: np.ndarray) -> bool:
    d = np.linalg.norm(positions_mm[:, None] - truth_m[None] * 1000, axis=-1)
    return bool(np.all(np.argmin(d, axis=1) == np.arange(len(d))))


@pytest.mark.parametrize(("scenario", "what"), [
    (SimScenario(images=False), "clean"),
    (SimScenario(images=False, n_ghosts=4, miss_rate=0.1), "ghosts and misses"),
    (SimScenario(images=False, occluded_dots=END_ROWS), "rows 1, 2 and 9 hidden everywhere; the mask's ends"),
    (SimScenario(images=False, masks=False, occluded_dots_but_one=END_ROWS), "rows 1, 2, 9 seen once; blobs"),
])
def test_rows_and_sides_are_right(scenario: SimScenario, what: str) -> None:
    rng = np.random.default_rng(11)
    for pose in poses(6, 3):
        sim = simulate_fit_problem(LAYOUT, RIG, pose, scenario, rng)
        init = initialise_template(sim.problem)
        assert init is not None
        assert labels_correct(init.positions_mm, sim.truth_m), what
        seen = sim.views >= 2
        err = np.linalg.norm(init.positions_mm - sim.truth_m * 1000, axis=1)
        assert err[seen].mean() < 1.5, what  # the template, before any MRF
        assert err.max() < 6.0, what


def test_orientation_row_one_low_and_left_is_n_cross_up() -> None:
    sim = simulate_fit_problem(LAYOUT, RIG, BackPose(), SimScenario(images=False), np.random.default_rng(0))
    init = initialise_template(sim.problem)
    assert init is not None
    pos = init.positions_mm
    r01l, r01r, r09l = (LAYOUT.index(k) for k in ("R01L", "R01R", "R09L"))
    assert pos[r01l, 2] < pos[r09l, 2]  # row 1 lowest along +Z
    # the back faces −Y (the cameras): n = −Y, n × up = −X is the subject's left
    assert pos[r01l, 0] < pos[r01r, 0]
    np.testing.assert_allclose(init.normals.mean(axis=0), [0, -1, 0], atol=0.15)


def test_without_mask_and_blobs_the_two_row_ambiguity_is_reported() -> None:
    # rows 1, 2 and 9 hidden from every camera, no masks: rows 3..8 fit at rows 1..6 as well
    sim = simulate_fit_problem(LAYOUT, RIG, BackPose(), SimScenario(images=False, masks=False, occluded_dots=END_ROWS),
                               np.random.default_rng(2))
    init = initialise_template(sim.problem)
    assert init is not None
    assert init.margin < 1.0
    assert init.n_hypotheses >= 2


def test_warm_start_keeps_the_previous_labels() -> None:
    rng = np.random.default_rng(4)
    pose = BackPose(twist_deg=5)
    sim = simulate_fit_problem(LAYOUT, RIG, pose, SimScenario(images=False), rng)
    nxt = simulate_fit_problem(LAYOUT, RIG, dataclasses.replace(pose, twist_deg=7, base_m=(0.004, 0.0, 1.052)),
                               SimScenario(images=False, occluded_dots=END_ROWS), rng)
    previous = TapeFit(sim.truth_m, np.full(LAYOUT.n_dots, DotStatus.MEASURED, np.int8),
                       np.full(LAYOUT.n_dots, 4, np.int16), np.zeros(LAYOUT.n_dots))
    init = initialise_template(nxt.problem, previous=previous)
    assert init is not None and init.source == "warm"
    assert labels_correct(init.positions_mm, nxt.truth_m)
    cold = initialise_template(nxt.problem, TemplateParams(warm_start=False), previous=previous)
    assert cold is not None and cold.source == "search"
    assert labels_correct(cold.positions_mm, nxt.truth_m)  # the previous frame decides the ambiguity


def test_plain_initialisation_and_nothing_to_fit() -> None:
    sim = simulate_fit_problem(LAYOUT, RIG, BackPose(), SimScenario(images=False), np.random.default_rng(5))
    init = initialise_template(sim.problem, TemplateParams(search=False))
    assert init is not None and init.source == "plain"
    assert labels_correct(init.positions_mm, sim.truth_m)
    empty = dataclasses.replace(sim.problem, selection=dataclasses.replace(
        sim.problem.selection, selected=np.zeros_like(sim.problem.selection.selected)))
    assert initialise_template(empty) is None


def test_longer_tape() -> None:
    layout = kinesio_layout(25)
    rng = np.random.default_rng(6)
    for pose in poses(3, 7):
        sim = simulate_fit_problem(layout, arc_rig(6, size_px=(816, 533), focal_px=800.0, radius_m=2.8), pose,
                                   SimScenario(images=False), rng)
        init = initialise_template(sim.problem)
        assert init is not None and labels_correct(init.positions_mm, sim.truth_m)
