"""Shared fitting code: the problem value, the energies (PBP and LM forms agree), projection, curves.

Ground truth: closed forms (a circular arc's length and frame), finite differences (gradients and
Jacobians), :class:`spinemocap.geometry.Rig` (projection) and :func:`spinemocap.synth.observe.tape_on_back`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from spinemocap.errors import InputError
from spinemocap.geometry.projector import Projector
from spinemocap.layout import kinesio_layout
from spinemocap.optim.lm import minimise, psd_2x2
from spinemocap.stages.fit.curve import fit_curve
from spinemocap.stages.fit.image_cost import build_image_cost
from spinemocap.stages.fit.mrf1 import _assign, _Mrf1Objective
from spinemocap.stages.fit.mrf2 import _Mrf2Objective, _setup, associate_blobs
from spinemocap.stages.fit.problem import (
    edge_geometry,
    edge_normals,
    handedness_vectors,
    mrf1_energy,
    mrf1_pairwise,
    mrf1_pairwise_outer,
    up_vector,
)
from spinemocap.stages.fit.weights import Mrf1Weights, Mrf2Weights
from spinemocap.synth.fit_problems import (
    BackPose,
    SimScenario,
    simulate_fit_problem,
    surface_points,
)
from spinemocap.synth.observe import arc_rig, tape_on_back

LAYOUT = kinesio_layout(9)
RIG = arc_rig(6, size_px=(816, 533), focal_px=1000.0)


@pytest.fixture(scope="module")
def sim():
    return simulate_fit_problem(LAYOUT, RIG, BackPose(twist_deg=8, lateral_deg=-5), SimScenario(n_balls=6),
                                np.random.default_rng(0))


def test_up_vector() -> None:
    np.testing.assert_array_equal(up_vector("z"), [0, 0, 1])
    np.testing.assert_array_equal(up_vector("-y"), [0, -1, 0])
    with pytest.raises(InputError):
        up_vector("w")


def test_problem_checks_cameras_and_shapes(sim) -> None:
    p = sim.problem
    assert p.masks is not None and len(p.masks) == len(RIG)
    with pytest.raises(InputError, match="masks"):
        dataclasses.replace(p, masks=p.masks[:2])
    bad = list(p.images_gray or ())
    bad[0] = np.zeros((3, 3), np.float32)
    with pytest.raises(InputError, match="shape"):
        dataclasses.replace(p, images_gray=tuple(bad))
    none = dataclasses.replace(p, images_gray=None, masks=None)
    assert none.images_gray == (None,) * len(RIG)
    assert len(p.feasible()) == int(np.sum(sim.views >= 2)) + 0  # no ghosts in this scenario


def test_simulated_surface_is_the_simulators() -> None:
    pose = BackPose(twist_deg=12, lateral_deg=7, bend_radius_m=0.5)
    tape = tape_on_back(LAYOUT, base_m=np.array(pose.base_m), bend_radius_m=0.5, twist_deg=12, lateral_deg=7)
    got = surface_points(LAYOUT, LAYOUT.xy_mm[:, 0], LAYOUT.xy_mm[:, 1], pose)
    np.testing.assert_allclose(got, tape.positions_m, atol=1e-12)


def test_outer_pairwise_is_the_pairwise_energy() -> None:
    rng = np.random.default_rng(1)
    w = Mrf1Weights(theta3=2.0)
    m, p, q = 5, 4, 6
    xs = rng.normal(1000, 20, (m, p, 3))
    xt = xs[:, :1] + rng.normal(0, 12, (m, q, 3))  # some pairs closer than d_min
    ds, dt = rng.uniform(0.9, 1.1, (m, p)), rng.uniform(0.9, 1.1, (m, q))
    length, target = rng.uniform(15, 30, m), rng.uniform(15, 30, m)
    normal = rng.normal(size=(m, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    handed = rng.normal(size=(m, 3))
    ref = mrf1_pairwise(xs[:, :, None] - xt[:, None], ds[:, :, None], dt[:, None], length[:, None, None],
                        target[:, None, None], normal[:, None, None], w, 10.0, handed[:, None, None])
    np.testing.assert_allclose(mrf1_pairwise_outer(xs, ds, xt, dt, length, target, normal, w, 10.0,
                                                   handed=handed), ref, rtol=1e-9, atol=1e-7)
    np.testing.assert_allclose(mrf1_pairwise_outer(xs, ds, xt, dt, length, target, normal, w, 10.0,
                                                   handed=handed, dtype=np.float32), ref, rtol=2e-3, atol=5e-2)


def test_only_the_handedness_term_tells_a_mirrored_tape(sim) -> None:
    truth = sim.truth_m * 1000
    mirrored = truth.copy()
    for r in range(1, LAYOUT.n_rows + 1):  # swap left and right within every row
        idx = np.flatnonzero(LAYOUT.rows == r)
        idx = idx[np.argsort(LAYOUT.xy_mm[idx, 0])]
        mirrored[idx] = truth[idx[::-1]]
    geo = edge_geometry(LAYOUT)
    normals = np.tile([0.0, -1.0, 0.0], (LAYOUT.n_dots, 1))
    crosses = np.tile([1.0, 0.0, 0.0], (LAYOUT.n_dots, 1))
    cloud = sim.problem.feasible().positions_mm
    d = np.ones(LAYOUT.n_dots)
    w = Mrf1Weights()
    e_true = mrf1_energy(truth, d, cloud, normals, geo, w, 10.0, crosses)["mrf1"]
    e_mirror = mrf1_energy(mirrored, d, cloud, normals, geo, w, 10.0, crosses)["mrf1"]
    assert e_mirror > e_true + 13 * 100  # ≥ 13 transverse edges × (≥ 10 mm)² each
    no_hand = dataclasses.replace(w, theta_hand=0.0)
    assert mrf1_energy(mirrored, d, cloud, normals, geo, no_hand, 10.0, crosses)["mrf1"] == pytest.approx(
        mrf1_energy(truth, d, cloud, normals, geo, no_hand, 10.0, crosses)["mrf1"], rel=1e-6, abs=1e-6)


def test_projector_matches_the_rig_and_its_jacobian() -> None:
    rig = arc_rig(4, distortion=np.array([-0.12, 0.03, 0.001, -0.002, 0.004]))
    proj = Projector.of(rig)
    pts = np.random.default_rng(2).normal([0, 0, 1250], [80, 40, 80], (9, 3))
    np.testing.assert_allclose(proj.project(pts), rig.project(pts / 1000.0), atol=1e-9)
    px, jac = proj.project_jacobian(pts)
    np.testing.assert_allclose(px, proj.project(pts), atol=1e-9)
    eps = 1e-4
    num = np.stack([(proj.project(pts + eps * e) - proj.project(pts - eps * e)) / (2 * eps) for e in np.eye(3)], -1)
    np.testing.assert_allclose(jac, num, atol=1e-6)


def test_psd_part_of_2x2() -> None:
    h = np.random.default_rng(3).normal(size=(50, 2, 2))
    h = h + np.swapaxes(h, 1, 2)
    vals, vecs = np.linalg.eigh(h)
    want = np.einsum("nik,nk,njk->nij", vecs, np.maximum(vals, 0), vecs)
    np.testing.assert_allclose(psd_2x2(h), want, atol=1e-12)


def test_curve_of_an_arc_has_its_length_and_frame() -> None:
    # dots on a vertical arc of radius 400 mm bulging towards −y (the cameras), x across
    radius = 400.0
    phi = np.linspace(-0.25, 0.25, 12)
    xs = np.array([-7.5, 7.5])
    pts = np.array([[x, radius * (1 - np.cos(p)), radius * np.sin(p)] for p in phi for x in xs])
    normals = np.tile([0.0, -1.0, 0.0], (len(pts), 1))
    curve = fit_curve(pts, normals, np.array([0.0, 0.0, 1.0]))
    s_lo, s_hi = curve.data_s_mm
    assert s_hi - s_lo == pytest.approx(radius * 0.5, rel=2e-3)
    t, b, n = curve.frame(np.array([0.5 * (s_lo + s_hi)]))
    np.testing.assert_allclose(b[0], [1, 0, 0], atol=1e-3)  # across = layout +x
    np.testing.assert_allclose(n[0], [0, -1, 0], atol=1e-3)  # outward, towards the cameras
    np.testing.assert_allclose(t[0], [0, 0, 1], atol=1e-3)  # cranial along up
    coords = curve.coordinates(pts)
    np.testing.assert_allclose(np.abs(coords[:, 1]), 7.5, atol=0.05)
    np.testing.assert_allclose(coords[:, 2], 0.0, atol=0.15)  # a cubic through an arc


def _check_gradient(objective, z: np.ndarray, rng: np.random.Generator) -> None:
    _, grad, _ = objective(z, True)
    for _ in range(6):
        v = rng.normal(size=z.shape)
        h = 1e-5
        num = (objective(z + h * v, False)[0] - objective(z - h * v, False)[0]) / (2 * h)
        assert num == pytest.approx(float(grad @ v), rel=2e-3, abs=2e-4)


def test_mrf1_objective_gradient_and_energy(sim) -> None:
    rng = np.random.default_rng(4)
    geo = edge_geometry(LAYOUT)
    w = Mrf1Weights()
    cloud = sim.problem.feasible().positions_mm
    truth = sim.truth_m * 1000
    pos = truth + rng.normal(0, 0.7, truth.shape)
    normals = np.tile([0.0, -1.0, 0.0], (LAYOUT.n_dots, 1))
    d = rng.uniform(0.95, 1.05, LAYOUT.n_dots)
    assign = _assign(pos, cloud, w.truncation_mm)
    crosses = np.tile([1.0, 0.0, 0.0], (LAYOUT.n_dots, 1))
    crosses[::3] *= -1  # some handedness terms active
    obj = _Mrf1Objective(cloud, assign, edge_normals(normals, geo.edges), geo, w, 10.0, 1e-3,
                         handedness_vectors(geo, crosses))
    z = np.concatenate([pos, d[:, None]], axis=1).ravel()
    _check_gradient(obj, z, rng)
    # with the assignment it implies, the LM objective is the MRF1 energy (smoothing ε → 0)
    e_obj, _, _ = obj(z, False)
    assert e_obj == pytest.approx(mrf1_energy(pos, d, cloud, normals, geo, w, 10.0, crosses)["mrf1"], rel=1e-3)


def test_mrf2_objective_gradient(sim) -> None:
    rng = np.random.default_rng(5)
    p = sim.problem
    proj = Projector.of(RIG)
    pos = sim.truth_m * 1000 + rng.normal(0, 0.3, (LAYOUT.n_dots, 3))
    w = Mrf2Weights()
    s = _setup(p, proj, pos, np.ones(LAYOUT.n_dots), w)
    image = build_image_cost(p, proj, pos, s.visible)
    blobs = associate_blobs(p, proj.project(pos), s.visible, s.gate_px)
    obj = _Mrf2Objective(p, proj, image, s, blobs, w)
    # the image part is piecewise bilinear: compare the geometry + blob parts exactly, the rest loosely
    z = pos.ravel()
    _, grad, hess = obj(z, True)
    assert hess is not None and np.all(np.linalg.eigvalsh(hess) > -1e-8)  # PSD approximation
    v = rng.normal(size=z.shape)
    h = 1e-3
    num = (obj(z + h * v, False)[0] - obj(z - h * v, False)[0]) / (2 * h)
    assert num == pytest.approx(float(grad @ v), rel=0.05, abs=0.05)


def test_lm_minimises_a_quadratic() -> None:
    a = np.array([[3.0, 1.0], [1.0, 2.0]])
    b = np.array([1.0, -2.0])

    def f(x: np.ndarray, derivatives: bool):
        e = 0.5 * x @ a @ x - b @ x
        return (e, a @ x - b, a) if derivatives else (e, None, None)

    res = minimise(np.zeros(2), f, iterations=20)
    np.testing.assert_allclose(res.x, np.linalg.solve(a, b), atol=1e-4)
