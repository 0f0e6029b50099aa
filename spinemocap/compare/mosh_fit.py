"""The MoSh-style experiment with a real parametric body model (``spinemocap compare mosh``).

As in the paper (after Loper et al., MoSh, 2014): a body model (a ``body_model`` plugin,
:mod:`spinemocap.compare.body_model`; default ``anny``) is fitted to sparse markers
(:mod:`spinemocap.compare.markers`), the tape dots are registered on one frame's fitted surface
and carried through the fitted bodies, and their distance to the true (or tracked) dots is the
body fit's error on the tape.

**Fit** (:func:`fit_body`), all frames at once, in torch (float64, CPU):

* unknowns: one shape ``s (S,)`` shared by all frames; per frame the fitted joints' rotations
  ``θ_t (P, 3)``, a global rotation ``ω_t`` and translation ``τ_t``; the world markers are
  ``R(ω_t) (R₀_t M(s, θ_t) + t₀_t − c_t) + c_t + τ_t`` with ``M`` the model's markers,
  ``(R₀_t, t₀_t)`` the Kabsch fit of the neutral body's markers to the frame's markers (the
  start) and ``c_t`` the frame's marker centroid;
* objective (a negative log posterior over ``T·M`` observed marker coordinates):
  ``Σ_tm ‖m̂_tm − m_tm‖² / σ_m² + Σ_t Σ ((θ_t − μ_θ) / σ_θ)² + ((s − s₀) / σ_s)²``, with the
  model's Gaussian pose and shape priors (``σ_m`` default 5 mm), divided by ``T·M``;
* from the neutral body (``s₀``, ``θ = 0``): Adam (``adam_iterations``, learning rate 0.05 for
  rotations and shape, 0.0125 m for translations), then L-BFGS with a strong-Wolfe line search
  (``lbfgs_iterations``).

**Tape** (:func:`mosh_experiment`): the reference dots of frame ``reference_frame`` (the true
dots of a synthetic capture, or a track's) are registered on that frame's fitted surface
(closest point, face, barycentric, offset; :mod:`spinemocap.compare.mesh_registration`) and
propagated; errors are their distances to the compared dots on every frame (mean, median, p95 over
all dot-frames), next to the fit's marker RMS per frame.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spinemocap.compare.body_model import BodyModel, rotvec_to_matrix_torch
from spinemocap.compare.markers import (
    MIN_MARKERS,
    MarkerPlacement,
    MarkerTrajectories,
    place_markers,
)
from spinemocap.compare.mesh_registration import propagate, register_points
from spinemocap.compare.mosh import kabsch
from spinemocap.errors import InputError
from spinemocap.evaluation.tracks import ErrorStats

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True, eq=False)
class BodyFit:
    """A fitted body sequence: ``vertices_m (T, V, 3)`` (world), ``marker_rms_mm (T,)``."""

    model: str
    frames: NDArray[np.int64]
    shape: FloatArray
    pose: FloatArray
    vertices_m: FloatArray
    faces: NDArray[np.int64]
    marker_names: tuple[str, ...]
    fitted_markers_m: FloatArray
    marker_rms_mm: FloatArray
    seconds: float
    objective: float


def _start(placement: MarkerPlacement, neutral_markers: FloatArray, observed: FloatArray
           ) -> tuple[FloatArray, FloatArray]:
    """Kabsch start per frame from the visible markers: rotations (T, 3, 3), translations (T, 3)."""
    rots, trans = [], []
    for obs in observed:
        ok = np.all(np.isfinite(obs), axis=1)
        if ok.sum() < 3:
            raise InputError(f"a frame has {int(ok.sum())} markers; the fit needs at least 3 on every frame")
        r, t = kabsch(neutral_markers[ok], obs[ok][None])
        rots.append(r[0])
        trans.append(t[0])
    return np.stack(rots), np.stack(trans)


def fit_body(model: BodyModel, placement: MarkerPlacement, observed_m: FloatArray, *,
             frames: NDArray[np.int64] | None = None, adam_iterations: int = 150, lbfgs_iterations: int = 30,
             marker_sigma_mm: float = 5.0, learning_rate: float = 0.05) -> BodyFit:
    """Fit ``model`` to markers ``observed_m (T, M, 3)`` (module docstring)."""
    import torch

    t0 = time.perf_counter()
    obs = np.asarray(observed_m, dtype=float)
    n_t = len(obs)
    valid = np.all(np.isfinite(obs), axis=-1)  # (T, M)
    pose_mean, pose_std = model.pose_prior()
    dtype = torch.float64
    s0 = torch.as_tensor(model.neutral_shape(), dtype=dtype)
    s_std = torch.as_tensor(model.shape_std(), dtype=dtype)
    mu = torch.as_tensor(pose_mean, dtype=dtype)
    sd = torch.as_tensor(pose_std, dtype=dtype)
    with torch.no_grad():
        neutral = placement.positions(model.vertices(s0, mu[None]))[0].numpy()
    r0, t0_ = _start(placement, neutral, obs)
    centre = np.stack([o[v].mean(axis=0) for o, v in zip(obs, valid, strict=True)])
    target = torch.as_tensor(np.where(valid[..., None], obs, 0.0), dtype=dtype)
    weight = torch.as_tensor(valid, dtype=dtype)[..., None]
    r0_t, t0_t, c_t = (torch.as_tensor(x, dtype=dtype) for x in (r0, t0_, centre))
    shape = s0.clone().requires_grad_(True)
    pose = mu.expand(n_t, -1, -1).clone().requires_grad_(True)
    omega = torch.zeros((n_t, 3), dtype=dtype, requires_grad=True)
    tau = torch.zeros((n_t, 3), dtype=dtype, requires_grad=True)
    sigma = marker_sigma_mm / 1000.0
    n_obs = float(valid.sum())

    def world_markers() -> Any:
        local = placement.positions(model.vertices(shape, pose))  # (T, M, 3)
        placed = local @ r0_t.transpose(1, 2) + t0_t[:, None] - c_t[:, None]
        return placed @ rotvec_to_matrix_torch(omega).transpose(1, 2) + c_t[:, None] + tau[:, None]

    def objective() -> Any:
        residual = (world_markers() - target) * weight
        data = (residual**2).sum() / sigma**2
        prior = (((pose - mu) / sd) ** 2).sum() + (((shape - s0) / s_std) ** 2).sum()
        return (data + prior) / n_obs

    adam = torch.optim.Adam([{"params": [shape, pose, omega], "lr": learning_rate},
                             {"params": [tau], "lr": learning_rate / 4}])
    for _ in range(adam_iterations):
        adam.zero_grad()
        loss = objective()
        loss.backward()
        adam.step()
    if lbfgs_iterations > 0:
        lbfgs = torch.optim.LBFGS([shape, pose, omega, tau], lr=1.0, max_iter=lbfgs_iterations,
                                  line_search_fn="strong_wolfe")

        def closure() -> Any:
            lbfgs.zero_grad()
            value = objective()
            value.backward()
            return value

        lbfgs.step(closure)
    with torch.no_grad():
        final = float(objective())
        local = model.vertices(shape, pose)
        r_omega = rotvec_to_matrix_torch(omega)
        rot = r_omega @ r0_t  # (T, 3, 3)
        shift = torch.einsum("tij,tj->ti", r_omega, t0_t - c_t) + c_t + tau  # (T, 3)
        vertices = (local @ rot.transpose(1, 2) + shift[:, None]).numpy()
    fitted = placement.positions(vertices)
    residual = np.where(valid, np.linalg.norm(fitted - obs, axis=-1), np.nan)
    rms = np.sqrt(np.nanmean(residual**2, axis=1)) * 1000.0
    rows = np.arange(n_t, dtype=np.int64) if frames is None else np.asarray(frames, dtype=np.int64)
    return BodyFit(model.name, rows, shape.detach().numpy().copy(), pose.detach().numpy().copy(), vertices,
                   np.asarray(model.faces, dtype=np.int64), placement.names, fitted, rms,
                   time.perf_counter() - t0, final)


@dataclass(frozen=True, slots=True, eq=False)
class MoshFitResult:
    """The tape carried by a body fitted to markers, beside the tape tracking's own error.

    errors_mm : (T, D) distance of the body-carried dots to the compared dots
    tape : the tape tracking's error against the same truth, or None
    """

    fit: BodyFit
    errors_mm: FloatArray
    reference_frame: int
    compared_with: str
    markers_source: str
    tape: ErrorStats | None
    settings: dict[str, Any]

    @property
    def frames(self) -> NDArray[np.int64]:
        return self.fit.frames

    @property
    def overall(self) -> ErrorStats:
        return ErrorStats.of(self.errors_mm)

    @property
    def overall_excluding_reference(self) -> ErrorStats:
        return ErrorStats.of(self.errors_mm[self.fit.frames != self.reference_frame])

    def per_frame_mean_mm(self) -> FloatArray:
        return np.asarray(np.nanmean(self.errors_mm, axis=1))

    def to_dict(self) -> dict[str, Any]:
        o, x = self.overall, self.overall_excluding_reference
        tape = None if self.tape is None else {"mean_mm": self.tape.mean_mm, "median_mm": self.tape.median_mm,
                                                "p95_mm": self.tape.p95_mm, "n": self.tape.n}
        return {"body_model": self.fit.model, "frames": [int(f) for f in self.fit.frames],
                "markers": list(self.fit.marker_names), "markers_source": self.markers_source,
                "compared_with": self.compared_with, "reference_frame": self.reference_frame,
                "mean_mm": o.mean_mm, "median_mm": o.median_mm, "p95_mm": o.p95_mm, "max_mm": o.max_mm,
                "excluding_reference": {"mean_mm": x.mean_mm, "median_mm": x.median_mm, "p95_mm": x.p95_mm},
                "marker_rms_mm": float(np.mean(self.fit.marker_rms_mm)),
                "marker_rms_per_frame_mm": [float(v) for v in self.fit.marker_rms_mm],
                "shape": {"values": [float(v) for v in self.fit.shape]}, "fit_seconds": self.fit.seconds,
                "tape_tracking": tape, **self.settings}


def mosh_experiment(model: BodyModel, markers: MarkerTrajectories, compared_dots_m: FloatArray, *,
                    reference_frame: int | None = None, reference_dots_m: FloatArray | None = None,
                    compared_with: str = "true dots", tape: ErrorStats | None = None,
                    adam_iterations: int = 150, lbfgs_iterations: int = 30,
                    marker_sigma_mm: float = 5.0) -> MoshFitResult:
    """Fit ``model`` to ``markers`` and measure the body-carried dots (module docstring).

    compared_dots_m : (T, D, 3) on ``markers.frames`` (NaN: not compared)
    reference_dots_m : (D, 3) dots registered on the reference frame (default: the compared
        dots of that frame, which must all be present)
    """
    if len(markers.names) < MIN_MARKERS:
        raise InputError(f"{len(markers.names)} markers; the fit needs at least {MIN_MARKERS}")
    frames = markers.frames
    ref = int(frames[0]) if reference_frame is None else int(reference_frame)
    if ref not in frames:
        raise InputError(f"reference frame {ref} is not among the marker frames {frames[0]}…{frames[-1]}")
    row = int(np.flatnonzero(frames == ref)[0])
    compared = np.asarray(compared_dots_m, dtype=float)
    dots_ref = compared[row] if reference_dots_m is None else np.asarray(reference_dots_m, dtype=float)
    if not np.all(np.isfinite(dots_ref)):
        raise InputError(f"frame {ref} lacks some dots to register on the fitted body; choose --reference-frame")
    placement = place_markers(model, markers.names)
    fit = fit_body(model, placement, markers.positions_m, frames=frames, adam_iterations=adam_iterations,
                   lbfgs_iterations=lbfgs_iterations, marker_sigma_mm=marker_sigma_mm)
    registration = register_points(dots_ref, fit.vertices_m[row], fit.faces, reference_row=row)
    carried = propagate(registration, fit.vertices_m, fit.faces)
    errors = np.linalg.norm(carried - compared, axis=-1) * 1000.0
    settings = {"adam_iterations": adam_iterations, "lbfgs_iterations": lbfgs_iterations,
                "marker_sigma_mm": marker_sigma_mm}
    return MoshFitResult(fit, errors, ref, compared_with, markers.source, tape, settings)


def format_mosh(result: MoshFitResult) -> list[str]:
    """Lines for the terminal."""
    o, x = result.overall, result.overall_excluding_reference
    f = result.fit
    lines = [f"MoSh-style fit: body model {f.model}, {len(f.marker_names)} markers ({result.markers_source}), "
             f"{len(f.frames)} frames, {f.seconds:.1f} s",
             f"  marker RMS of the fit: mean {np.mean(f.marker_rms_mm):.2f} mm (max frame {np.max(f.marker_rms_mm):.2f})",
             f"  tape dots carried by the body (registered on frame {result.reference_frame}) vs the "
             f"{result.compared_with}: mean {o.mean_mm:.2f}  median {o.median_mm:.2f}  p95 {o.p95_mm:.2f}  "
             f"max {o.max_mm:.2f} mm (n {o.n})",
             f"    excluding the reference frame: mean {x.mean_mm:.2f}  median {x.median_mm:.2f}  p95 {x.p95_mm:.2f} mm"]
    if result.tape is not None:
        t = result.tape
        lines.append(f"  tape tracking vs the same truth: mean {t.mean_mm:.2f}  median {t.median_mm:.2f}  "
                     f"p95 {t.p95_mm:.2f} mm (n {t.n})")
    return lines
