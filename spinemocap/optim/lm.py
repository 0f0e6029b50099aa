"""A small damped Newton (Levenberg–Marquardt) minimiser and the scatter helpers its callers share.

The continuous variants minimise sums of terms that each return their energy, gradient and a
positive semi-definite Hessian approximation (Gauss–Newton for squared residuals, the IRLS
majoriser for distances, the PSD part of the image Hessian). The problems are tiny (a few hundred
variables), so the Hessian is dense and each step is one Cholesky-friendly solve.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

Evaluate = Callable[[FloatArray, bool], tuple[float, FloatArray | None, FloatArray | None]]
"""``evaluate(x, derivatives)`` → energy, and gradient ``(N,)`` and Hessian ``(N, N)`` if asked."""


@dataclass(frozen=True, slots=True)
class LmResult:
    x: FloatArray
    energy: float
    iterations: int
    evaluations: int


def minimise(x0: FloatArray, evaluate: Evaluate, *, iterations: int = 30, tolerance: float = 1e-6,
             damping: float = 1e-3, step_tolerance: float = 5e-3) -> LmResult:
    """Levenberg–Marquardt on ``evaluate``; stops when the relative decrease or the step is tiny."""
    x = np.asarray(x0, dtype=float).copy()
    energy, grad, hess = evaluate(x, True)
    assert grad is not None and hess is not None
    mu = damping
    n_eval = 1
    it = 0
    while it < iterations:
        it += 1
        diag = np.diag(hess).copy()
        scale = np.maximum(diag, 1e-9 * max(float(diag.max(initial=0.0)), 1e-12) + 1e-12)
        improved = False
        for _ in range(5):
            a = hess + mu * np.diag(scale)
            try:
                step = -np.linalg.solve(a, grad)
            except np.linalg.LinAlgError:
                mu *= 10
                continue
            trial = x + step
            e_trial, _, _ = evaluate(trial, False)
            n_eval += 1
            if np.isfinite(e_trial) and e_trial < energy:
                improved = True
                break
            mu *= 4.0
        if not improved:
            break
        decrease = energy - e_trial
        x = trial
        mu = max(mu / 3.0, 1e-9)
        if decrease <= tolerance * max(abs(energy), 1.0) or float(np.max(np.abs(step))) < step_tolerance:
            energy = e_trial
            break
        energy, grad, hess = evaluate(x, True)
        assert grad is not None and hess is not None
        n_eval += 1
    return LmResult(x, float(energy), it, n_eval)


def block_indices(nodes: IntArray, width: int) -> IntArray:
    """Variable indices ``(M, width)`` of node blocks for variables laid out as ``(D, width)``."""
    return nodes[:, None] * width + np.arange(width)[None, :]


def scatter_gradient(n: int, index: IntArray, values: FloatArray) -> FloatArray:
    """Sum ``values (M, K)`` into a length-``n`` vector at ``index (M, K)``."""
    return np.bincount(index.ravel(), weights=values.ravel(), minlength=n).astype(float)


def scatter_hessian(n: int, index: IntArray, blocks: FloatArray) -> FloatArray:
    """Sum ``blocks (M, K, K)`` into an ``(n, n)`` matrix at ``index (M, K)`` rows and columns."""
    rows = np.broadcast_to(index[:, :, None], blocks.shape)
    cols = np.broadcast_to(index[:, None, :], blocks.shape)
    flat = np.bincount((rows * n + cols).ravel(), weights=blocks.ravel(), minlength=n * n)
    return np.asarray(flat, dtype=float).reshape(n, n)


def psd_2x2(h: FloatArray) -> FloatArray:
    """The positive semi-definite part of symmetric ``(..., 2, 2)`` matrices (eigenvalues clipped at 0)."""
    a, b, d = h[..., 0, 0], 0.5 * (h[..., 0, 1] + h[..., 1, 0]), h[..., 1, 1]
    mean = 0.5 * (a + d)
    rad = np.sqrt(np.maximum(0.25 * (a - d) ** 2 + b * b, 0.0))
    l1, l2 = mean + rad, mean - rad
    # eigenvector of l1: (b, l1 − a) or (l1 − d, b)
    v1 = np.stack([b, l1 - a], -1)
    alt = np.stack([l1 - d, b], -1)
    n1 = np.linalg.norm(v1, axis=-1, keepdims=True)
    use_alt = n1[..., 0] < 1e-12
    v1 = np.where(use_alt[..., None], alt, v1)
    n1 = np.linalg.norm(v1, axis=-1, keepdims=True)
    v1 = np.where(n1 > 1e-12, v1 / np.maximum(n1, 1e-12), np.array([1.0, 0.0]))
    v2 = np.stack([-v1[..., 1], v1[..., 0]], -1)
    p1, p2 = np.maximum(l1, 0.0), np.maximum(l2, 0.0)
    return (p1[..., None, None] * v1[..., :, None] * v1[..., None, :]
            + p2[..., None, None] * v2[..., :, None] * v2[..., None, :])
