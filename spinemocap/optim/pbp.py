"""Max-product (min-sum) particle belief propagation, vectorised over edges and particle pairs.

Each node ``s`` carries ``P`` particles ``x_s^i`` (states of any dimension). With the unary ``U``
and pairwise ``Ψ`` energies of a model, messages on directed edges ``u → s`` are

    m_{u→s}(x) = min_i [ U_u(x_u^i) + Σ_{w ∈ N(u)∖s} m_{w→u}(x_u^i) + Ψ_us(x_u^i, x) ]

and the belief is ``b_s(x) = U_s(x) + Σ_u m_{u→s}(x)``. Messages are min-normalised and damped.
Because a message is a function of ``x``, it can be evaluated at any new state, so each outer
iteration

1. proposes new states per node: a **slice-sampling** move of every particle (hit-and-run along
   a random direction, shrinkage on the interval, target ``exp(−b_s/T)``), a Gaussian random walk
   around the current best state, and the model's own proposals (for MRF1 the neighbours' states
   — *mobility* — and the k nearest feasible points);
2. evaluates the belief of every candidate (current particles included) in one batched call;
3. keeps the best candidate of each node and fills the other slots greedily with the best
   candidates farther than ``diversity`` (in the model's scaled state metric) from those kept;
4. runs a few message-passing sweeps on the new particle sets.

The result is each node's lowest-belief particle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class ParticleModel(Protocol):
    """What particle BP needs from a model."""

    n_nodes: int
    edges: IntArray  # (E, 2)
    scale: FloatArray  # (k,) natural step of each state coordinate

    def unary(self, x: FloatArray) -> FloatArray:
        """``x (N, Q, k)`` → ``(N, Q)`` for every node."""
        ...

    def pairwise(self, edge_index: IntArray, xs: FloatArray, xt: FloatArray) -> FloatArray:
        """Edges ``(M,)``, source states ``(M, P, k)``, target states ``(M, Q, k)`` → ``(M, P, Q)``."""
        ...

    def proposals(self, best: FloatArray, rng: np.random.Generator) -> FloatArray:
        """Model-specific candidates ``(N, Q', k)`` given each node's best state ``(N, k)``."""
        ...


@dataclass(frozen=True, slots=True)
class PbpSchedule:
    """Particle BP settings.

    iterations : outer iterations; sweeps : message passes per iteration; slice_steps : shrinkage
    steps of each slice-sampling move; temperature : (first, last) sampling temperature;
    walk_sigma : (first, last) random-walk step in units of the model's ``scale``; walkers : random
    walk candidates per node; diversity : minimum scaled distance between kept particles;
    damping : message damping in [0, 1).
    """

    iterations: int = 12
    sweeps: int = 2
    slice_steps: int = 5
    temperature: tuple[float, float] = (2.0, 0.2)
    walk_sigma: tuple[float, float] = (2.0, 0.2)
    walkers: int = 10
    diversity: float = 0.05
    damping: float = 0.3


class ParticleBP:
    """Particle max-product BP on a model (see the module docstring)."""

    def __init__(self, model: ParticleModel, particles: FloatArray, schedule: PbpSchedule,
                 rng: np.random.Generator) -> None:
        self.model = model
        self.schedule = schedule
        self.rng = rng
        e = np.asarray(model.edges, dtype=np.int64)
        n_e = len(e)
        self.src = np.concatenate([e[:, 0], e[:, 1]])  # directed edge d: src → dst
        self.dst = np.concatenate([e[:, 1], e[:, 0]])
        self.edge_of = np.concatenate([np.arange(n_e), np.arange(n_e)])
        self.forward = np.concatenate([np.ones(n_e, bool), np.zeros(n_e, bool)])
        self.reverse = np.concatenate([np.arange(n_e, 2 * n_e), np.arange(n_e)])
        self.x = np.asarray(particles, dtype=float).copy()  # (N, P, k)
        self.u = model.unary(self.x)
        self.m = np.zeros((2 * n_e, self.x.shape[1]))
        self._psi = self._pairwise_directed(self.x, self.x)
        self.sweep(schedule.sweeps + 2)

    # --- messages -----------------------------------------------------------------------------
    def _pairwise_directed(self, x_src_nodes: FloatArray, y_dst_nodes: FloatArray) -> FloatArray:
        """Ψ for every directed edge between source particles and target states → (2E, P, Q)."""
        n_e = len(self.model.edges)
        xs = x_src_nodes[self.src]  # (2E, P, k)
        yt = y_dst_nodes[self.dst]  # (2E, Q, k)
        # Ψ_e is defined with (edge start, edge end) argument order
        fwd = self.model.pairwise(np.arange(n_e), xs[:n_e], yt[:n_e])
        bwd = self.model.pairwise(np.arange(n_e), yt[n_e:], xs[n_e:])  # (E, Q, P)
        return np.concatenate([fwd, np.swapaxes(bwd, 1, 2)], axis=0)

    def beliefs(self) -> FloatArray:
        b = self.u.copy()
        np.add.at(b, self.dst, self.m)
        return b

    def sweep(self, n: int) -> None:
        for _ in range(n):
            b = self.beliefs()
            h = b[self.src] - self.m[self.reverse]  # (2E, P)
            new = np.min(h[:, :, None] + self._psi, axis=1)
            new -= new.min(axis=1, keepdims=True)
            self.m = self.schedule.damping * self.m + (1 - self.schedule.damping) * new

    def evaluate(self, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Beliefs ``(N, Q)`` of states ``y (N, Q, k)`` and the incoming messages at them ``(2E, Q)``."""
        b = self.beliefs()
        h = b[self.src] - self.m[self.reverse]
        psi = self._pairwise_directed(self.x, y)  # (2E, P, Q)
        msg = np.min(h[:, :, None] + psi, axis=1)
        belief = self.model.unary(y)
        np.add.at(belief, self.dst, msg)
        return belief, msg

    # --- the outer iteration -------------------------------------------------------------------
    def best(self) -> tuple[FloatArray, FloatArray]:
        """Each node's lowest-belief particle ``(N, k)`` and that belief ``(N,)``."""
        b = self.beliefs()
        i = np.argmin(b, axis=1)
        return self.x[np.arange(len(b)), i], b[np.arange(len(b)), i]

    def _slice_move(self, temperature: float, width: FloatArray) -> FloatArray:
        """One hit-and-run slice-sampling move of every particle, vectorised (N, P, k)."""
        n, p, k = self.x.shape
        b0 = self.beliefs()
        level = b0 + temperature * self.rng.exponential(1.0, (n, p))
        direction = self.rng.normal(size=(n, p, k))
        direction /= np.linalg.norm(direction, axis=-1, keepdims=True)
        direction *= width
        lo = -self.rng.random((n, p))
        hi = lo + 1.0
        out = self.x.copy()
        done = np.zeros((n, p), dtype=bool)
        for _ in range(self.schedule.slice_steps):
            t = lo + (hi - lo) * self.rng.random((n, p))
            y = self.x + t[..., None] * direction
            belief, _ = self.evaluate(y)
            accept = (belief < level) & ~done
            out[accept] = y[accept]
            done |= accept
            lo = np.where(~done & (t < 0), t, lo)
            hi = np.where(~done & (t >= 0), t, hi)
            if done.all():
                break
        return out

    def iterate(self, fraction: float) -> None:
        """One outer iteration at ``fraction ∈ [0, 1]`` of the annealing schedule."""
        s = self.schedule
        temperature = s.temperature[0] * (s.temperature[1] / s.temperature[0]) ** fraction
        sigma = s.walk_sigma[0] * (s.walk_sigma[1] / s.walk_sigma[0]) ** fraction
        scale = np.asarray(self.model.scale, dtype=float)
        n, p, k = self.x.shape
        best, _ = self.best()
        moved = self._slice_move(temperature, sigma * scale * 2.0)
        walk = best[:, None, :] + self.rng.normal(size=(n, s.walkers, k)) * (sigma * scale)
        extra = self.model.proposals(best, self.rng)
        new = np.concatenate([moved, walk, extra], axis=1)  # (N, Q', k)
        belief_new, msg_new = self.evaluate(new)
        # the current particles: their messages from the current Ψ (undamped, like the new ones)
        b = self.beliefs()
        h = b[self.src] - self.m[self.reverse]
        msg_cur = np.min(h[:, :, None] + self._psi, axis=1)
        belief_cur = self.u.copy()
        np.add.at(belief_cur, self.dst, msg_cur)
        pool = np.concatenate([self.x, new], axis=1)  # (N, Q, k)
        belief = np.concatenate([belief_cur, belief_new], axis=1)
        msg = np.concatenate([msg_cur, msg_new], axis=1)
        keep = _select_diverse(pool, belief, p, scale, s.diversity * sigma)
        rows = np.arange(n)[:, None]
        self.x = pool[rows, keep]
        self.u = self.model.unary(self.x)
        self.m = msg[:, :][np.arange(len(msg))[:, None], keep[self.dst]]
        self.m -= self.m.min(axis=1, keepdims=True)
        self._psi = self._pairwise_directed(self.x, self.x)
        self.sweep(s.sweeps)

    def run(self) -> tuple[FloatArray, FloatArray]:
        n_it = self.schedule.iterations
        for it in range(n_it):
            self.iterate(it / max(n_it - 1, 1))
        return self.best()


def _select_diverse(pool: FloatArray, belief: FloatArray, p: int, scale: FloatArray, radius: float) -> IntArray:
    """Per node ``p`` pool indices: the best, then the best farther than ``radius`` from those kept."""
    n, q, _ = pool.shape
    scaled = pool / scale
    order = np.argsort(belief, axis=1)
    keep = np.zeros((n, p), dtype=np.int64)
    keep[:, 0] = order[:, 0]
    rows = np.arange(n)
    mind = np.sum((scaled - scaled[rows, order[:, 0]][:, None, :]) ** 2, axis=-1)  # (N, Q)
    r2 = radius * radius
    b = np.where(np.isfinite(belief), belief, np.inf)
    for j in range(1, p):
        eligible = mind > r2
        score = np.where(eligible, b, np.inf)
        pick = np.argmin(score, axis=1)
        none = ~np.isfinite(score[rows, pick])
        if none.any():  # not enough diverse candidates: take the best not yet kept
            taken = np.zeros((n, q), dtype=bool)
            taken[rows[:, None], keep[:, :j]] = True
            fallback = np.argmin(np.where(taken, np.inf, b), axis=1)
            pick = np.where(none, fallback, pick)
        keep[:, j] = pick
        d = np.sum((scaled - scaled[rows, pick][:, None, :]) ** 2, axis=-1)
        mind = np.minimum(mind, d)
        mind[rows, pick] = -1.0
    return keep
